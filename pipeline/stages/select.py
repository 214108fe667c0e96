"""select: the policy that evaluation uses, chosen among the training snapshots by validation.

DQN's greedy policy can drift after its best point (the paper-config run peaked mid-training,
then traded more exploration for more sigma_max failures). Every kept snapshot and the final
weights are run on `select.validation_maps` validation maps (their own seeds, disjoint from the
training, held-out and evaluation maps), and `select.criterion` picks one
(`pipeline.agents.selection`: the highest mean return, or the lowest pose RMSE among those within
`select.return_tolerance` of it). The learning evidence is then measured for that policy on the
held-out maps, which took no part in the choice.

Writes policy.pt (the chosen weights), selection.csv (every candidate's validation return, failed
episodes, pose and landmark RMSE) and
heldout.json (first/last 10 % of training returns; greedy vs random-frontier returns on the
held-out maps, paired by map and seed, with a bootstrap 95 % interval of the mean difference).
"""

import json
import shutil
from pathlib import Path

import pandas as pd
import torch
from tqdm import tqdm

from pipeline.agents.selection import choose, validation_row
from pipeline.agents.training import learning_evidence
from pipeline.analysis.learning import curve_evidence
from pipeline.cache import Stage
from pipeline.config import Config
from pipeline.stages.train import (EXECUTION, LEARNER_CODE, NOT_READ, SECTIONS, executor_of,
                                   one_seed)


def candidates(train_dir: Path) -> list[tuple[str, Path]]:
    snaps = sorted((train_dir / "snapshots").glob("policy_*.pt"))
    return [(p.stem, p) for p in snaps] + [("final", train_dir / "policy.pt")]


def run(cfg: Config, inputs: dict, out: Path) -> None:
    torch.set_num_threads(1)
    train_dir = Path(inputs["train"])
    seed = one_seed(cfg)
    rows = []
    executor = executor_of(cfg)
    with executor:
        for name, path in tqdm(candidates(train_dir), desc=f"select seed {seed}",
                               unit="policy"):
            rows.append(validation_row(cfg, name, path.read_bytes(), executor))
        table = pd.DataFrame(rows)
        table.to_csv(out / "selection.csv", index=False)
        best = table.iloc[choose(table, cfg.select.criterion, cfg.select.return_tolerance)]
        chosen = dict(candidates(train_dir))[best["candidate"]]
        shutil.copyfile(chosen, out / "policy.pt")
        log = pd.read_csv(train_dir / "train_log.csv").to_dict("records")
        evidence = {**curve_evidence(log),
                    **learning_evidence(cfg, chosen.read_bytes(), seed, executor)}
    evidence["seed"] = seed
    evidence["selected"] = str(best["candidate"])
    evidence["selected_validation_return"] = float(best["validation_return"])
    evidence["criterion"] = cfg.select.criterion
    (out / "heldout.json").write_text(json.dumps(evidence, indent=2) + "\n")


STAGE = Stage(name="select", area="results", sections=(*SECTIONS, "select"), inputs=("train",),
              code=("stages/select.py", "agents/selection.py", *LEARNER_CODE), run=run,
              exclude=NOT_READ + EXECUTION)
