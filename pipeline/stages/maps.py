"""maps: the seeded evaluation environments, as `maps.json` and a `preview.png` grid."""

import json
from pathlib import Path

from tqdm import tqdm

from pipeline.analysis.map_preview import map_grid
from pipeline.cache import Stage
from pipeline.config import Config
from pipeline.sim.world import generate_map, maps_document, maps_from_document

MAPS_FILE = "maps.json"


def run(cfg: Config, inputs: dict, out: Path) -> None:
    p = cfg.maps
    maps = [generate_map(p, k) for k in tqdm(range(p.count), desc="maps", unit="map")]
    (out / MAPS_FILE).write_text(dumps(maps_document(maps)))
    fig = map_grid(maps)
    fig.savefig(out / "preview.png")


def dumps(doc: dict) -> str:
    """The maps document as JSON with one map per line: diffable and byte-stable."""
    body = ",\n".join(json.dumps(m, sort_keys=True) for m in doc["maps"])
    return f'{{"format": {json.dumps(doc["format"])}, "maps": [\n{body}\n]}}\n'


def load(folder: Path):
    """The MapSpecs of a maps artifact folder."""
    return maps_from_document(json.loads((Path(folder) / MAPS_FILE).read_text()))


STAGE = Stage(name="maps", area="data", sections=("maps",), inputs=(),
              code=("stages/maps.py", "sim/world.py", "analysis/map_preview.py", "analysis/style.py"), run=run)
