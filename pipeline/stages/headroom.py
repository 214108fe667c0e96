"""headroom: how much one step of policy improvement over nearest frontier is worth in this world
(`python -m pipeline headroom --config NAME [headroom.k=v ...]`, `make headroom`).

Runs the lookahead planner of `pipeline.headroom` on the base cell's nearest-frontier episodes
(the first `headroom.maps` maps of the main set, `headroom.seeds` episode seeds each, seeded as
the evaluation's) and writes `rows.csv` (the nearest and lookahead episodes, every rollout) and
`table.md` (`pipeline.analysis.headroom`; the command prints it). No other stage reads it, and
`make all` does not run it.
"""

import dataclasses
import functools
import sys
from pathlib import Path

import pandas as pd

from pipeline.agents.training import net_params, reward_params
from pipeline.analysis.headroom import headroom_table, probability_better
from pipeline.cache import Stage
from pipeline.config import Config, params_from
from pipeline.evaluation import grid
from pipeline.headroom import LookaheadParams, lookahead_or_failure
from pipeline.parallel import LocalExecutor
from pipeline.stages import maps as maps_stage
from pipeline.stages.tables import markdown


def tasks(cfg: Config, worlds: list) -> list:
    """The nearest-frontier episodes of the base cell the lookahead planner runs on."""
    h = cfg.headroom
    ev = dataclasses.replace(cfg.evaluate, methods=["nearest"], sweeps=[], map_sets=[],
                             seeds=h.seeds)
    one = dataclasses.replace(cfg, evaluate=ev)
    return grid(one, {"main": worlds[:h.maps]}, None, reward_params(one), net_params(one))


def params(cfg: Config) -> LookaheadParams:
    return params_from(LookaheadParams, cfg.headroom)


def table_text(cfg: Config, rows: pd.DataFrame) -> str:
    h = cfg.headroom
    la, ro = rows[rows["kind"] == "lookahead"], rows[rows["kind"] == "rollout"]
    looked = len(ro[["map", "seed", "decision"]].drop_duplicates()) if len(ro) else 0
    better = probability_better(rows)
    failed = rows[rows["kind"] == "failed"]
    failures = "".join(f"failed: map {r.map}, seed {r.seed}: {r.why}\n"
                       for r in failed.itertuples())
    return (f"{cfg.name}: nearest frontier with rollout lookahead every {h.every} decisions "
            f"from decision {h.start}, {h.candidates} candidates x {h.draws} draws, score "
            f"{h.score}, rollouts from the {h.state}; {len(la)} episodes, "
            f"{int(la['departures'].sum())} departures from nearest frontier in {looked} "
            f"lookahead decisions\n\n"
            + markdown(headroom_table(rows, cfg.tables.seed, cfg.tables.bootstrap))
            + "\nprobability that lookahead beats nearest frontier, per episode: "
            + ", ".join(f"{k} {v:.2f}" for k, v in better.items()) + "\n" + failures)


def run(cfg: Config, inputs: dict, out: Path) -> None:
    todo = tasks(cfg, maps_stage.load(inputs["maps"]))
    with LocalExecutor(cfg.headroom.workers) as ex:
        results = ex.map(functools.partial(lookahead_or_failure, p=params(cfg)), todo,
                         progress="headroom")
    rows = pd.DataFrame([r for rs in results for r in rs])
    rows.to_csv(out / "rows.csv", index=False)
    (out / "table.md").write_text(table_text(cfg, rows))
    failed = int((rows["kind"] == "failed").sum())
    print(f"headroom: {len(todo)} episodes ({failed} failed), "
          f"{int((rows['kind'] == 'rollout').sum())} rollouts", file=sys.stderr)


STAGE = Stage(name="headroom", area="results",
              sections=("headroom", "sim", "evaluate.base_seed", "train.reward", "tables"),
              inputs=("maps",),
              code=("stages/headroom.py", "headroom.py", "belief.py", "analysis/headroom.py",
                    "analysis/aggregate.py", "evaluation.py", "agents", "sim", "mapping",
                    "noise.py", "geometry.py", "parallel.py"),
              run=run, exclude=("headroom.workers",))
