"""evaluate: the learned policy and the baselines over the evaluation grid.

Writes `episodes.csv` (one row per episode, failures included with why) and `decisions.csv` (one
row per decision of each robot, with the deciding robot's pose error and marginal covariance).
Episodes run through one executor interface (evaluate.executor: a local process pool, or Dask).
"""

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import pandas as pd

from pipeline.agents.training import net_params, reward_params
from pipeline.cache import Stage
from pipeline.config import Config, with_seed
from pipeline.evaluation import cells, grid, run_task
from pipeline.methods import is_learned
from pipeline.parallel import make_executor
from pipeline.stages import maps as maps_stage

EXECUTION_KEYS = ("evaluate.executor", "evaluate.workers", "evaluate.scheduler")
# Where shipped policies lie: their bytes enter the shipped stage's key, the folder's name not.
NOT_READ = ("evaluate.shipped_dir", "evaluate.shipped_config")


def map_set_configs(cfg: Config) -> dict:
    """The maps stage under the config of each extra map set: {label: ("maps", config)}."""
    out = {}
    for ms in cfg.evaluate.map_sets:
        m = dataclasses.replace(cfg.maps, size=ms.size, landmarks=ms.landmarks)
        out[f"maps:{ms.name}"] = ("maps", dataclasses.replace(cfg, maps=m))
    return out


def policy_configs(cfg: Config, stage: str = "select") -> dict:
    """`stage` (select or train) of every training seed: {"<stage>:<seed>": (stage, config)};
    with evaluate.policies=shipped the shipped stage stands for both; none when no learned method
    is in the grid."""
    if not needs_policy(cfg):
        return {}
    stage = policy_stage(cfg, stage)
    return {f"{stage}:{s}": (stage, with_seed(cfg, s)) for s in cfg.train.seeds}


def policy_stage(cfg: Config, stage: str = "select") -> str:
    """The stage that holds a seed's policy (select) or training log (train): the shipped
    bundle when evaluate.policies=shipped."""
    return "shipped" if cfg.evaluate.policies == "shipped" else stage


def evaluate_variants(cfg: Config) -> dict:
    return {**map_set_configs(cfg), **policy_configs(cfg)}


def policies(cfg: Config, inputs: dict) -> dict[int, bytes] | None:
    """{training seed: the selected policy's weights} from the stage's inputs."""
    if not needs_policy(cfg):
        return None
    src = policy_stage(cfg)
    return {s: (Path(inputs[f"{src}:{s}"]) / "policy.pt").read_bytes() for s in cfg.train.seeds}


def provenance(cfg: Config, inputs: dict, weights: dict[int, bytes] | None) -> list[dict]:
    """Which weights each training seed's learned rows used: the artifact and the SHA-256."""
    src = policy_stage(cfg)
    return [{"train_seed": s, "source": src,
             "artifact": f"{src}/{Path(inputs[f'{src}:{s}']).name}",
             "sha256": hashlib.sha256(w).hexdigest()} for s, w in (weights or {}).items()]


def needs_policy(cfg: Config) -> bool:
    """Whether a learned method is anywhere in the grid (else no training is needed)."""
    return any(is_learned(c[0]) for c in cells(cfg))


def run(cfg: Config, inputs: dict, out: Path) -> None:
    sets = {"main": maps_stage.load(inputs["maps"])}
    for ms in cfg.evaluate.map_sets:
        sets[ms.name] = maps_stage.load(inputs[f"maps:{ms.name}"])
    weights = policies(cfg, inputs)
    tasks = grid(cfg, sets, weights, reward_params(cfg), net_params(cfg))
    ev = cfg.evaluate
    executor = make_executor(ev.executor, ev.workers, ev.scheduler)
    results = executor.map(run_task, tasks, progress="evaluate")
    episodes = pd.DataFrame([row for row, _ in results])
    decisions = pd.DataFrame([r for _, recs in results for r in recs])
    episodes.to_csv(out / "episodes.csv", index=False)
    decisions.to_csv(out / "decisions.csv", index=False)
    used = provenance(cfg, inputs, weights)
    (out / "policies.json").write_text(json.dumps(used, indent=1) + "\n")
    failed = int(episodes["failed"].sum())
    print(f"evaluate: {len(episodes)} episodes, {len(decisions)} decisions, {failed} failed",
          file=sys.stderr)
    if failed:
        for why in episodes.loc[episodes["failed"], "why"].unique()[:5]:
            print(f"  {why}", file=sys.stderr)
        if ev.strict:
            raise RuntimeError(f"{failed} evaluation episodes failed (evaluate.strict=true)")


STAGE = Stage(name="evaluate", area="results",
              sections=("evaluate", "planners", "sim", "train.reward", "train.net"),
              inputs=("maps",),
              code=("stages/evaluate.py", "evaluation.py", "methods.py", "parallel.py", "agents",
                    "sim", "mapping", "noise.py", "geometry.py"),
              run=run, variants=evaluate_variants, exclude=EXECUTION_KEYS + NOT_READ)
