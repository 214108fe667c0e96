"""maps: the seeded evaluation environments, as `maps.json` and a `preview.png` grid."""

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.analysis.map_preview import map_grid
from pipeline.cache import Stage
from pipeline.config import Config
from pipeline.sim.world import generate_map, maps_document, maps_from_document

MAPS_FILE = "maps.json"


def run(cfg: Config, inputs: dict, out: Path) -> None:
    p = cfg.maps
    with tqdm(range(p.count), desc="maps", unit="map") as bar:   # closed on a failure too
        maps = [generate_map(p, k) for k in bar]
    (out / MAPS_FILE).write_text(dumps(maps_document(maps)))
    fig = map_grid(maps)
    fig.savefig(out / "preview.png")


def dumps(doc: dict) -> str:
    """The maps document as JSON with one map per line: diffable and byte-stable."""
    body = ",\n".join(json.dumps(m, sort_keys=True) for m in doc["maps"])
    return f'{{"format": {json.dumps(doc["format"])}, "maps": [\n{body}\n]}}\n'


class MapsFileError(ValueError):
    """A maps file that cannot be used: the message names the file and what is wrong."""


def load(folder: Path):
    """The MapSpecs of a maps artifact folder, checked: every start inside the area and out of
    the boundary band, clear of every landmark's obstacle, the team pairwise within the start
    distance of the config that made them (its manifest)."""
    path = Path(folder) / MAPS_FILE
    try:
        maps = maps_from_document(json.loads(path.read_text()))
        made_by = json.loads((Path(folder) / "manifest.json").read_text())["config"]["maps"]
    except (OSError, ValueError, KeyError, TypeError, IndexError) as err:
        raise MapsFileError(f"{path}: unreadable ({type(err).__name__}: {err})") from None
    for m in maps:
        why = check_map(m, float(made_by["start_max_distance"]))
        if why:
            raise MapsFileError(f"{path}: map {m.index}: {why}")
    return maps


def check_map(m, start_max_distance: float) -> str:
    """What is wrong with map `m` for an episode ('' when nothing)."""
    xy = m.starts[:, :2]
    if not m.inside(xy, m.boundary_band).all():
        return "a robot start lies outside the area or in its boundary band"
    if len(m.landmarks) and (m.obstacle_clearance(xy) <= 0).any():
        return "a robot start lies on a landmark"
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    if (d > start_max_distance + 1e-9).any():
        return f"robot starts are more than maps.start_max_distance = {start_max_distance} m apart"
    return ""


STAGE = Stage(name="maps", area="data", sections=("maps",), inputs=(),
              code=("stages/maps.py", "sim/world.py", "analysis/map_preview.py", "analysis/style.py"), run=run)
