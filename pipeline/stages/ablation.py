"""`python -m pipeline ablation --config NAME --against OTHER [...]`: learned variants on the
same episodes.

Each config's tables stage runs as needed (cached). The base cell's episodes of NAME (every
method) and the learned rows of each OTHER config's base cell, renamed "learned[OTHER]", are paired
by map and episode seed (the configs must share maps and evaluate.base_seed, which is checked).
Prints one markdown table: each learned variant's headline metrics with 95 % intervals and its
paired differences against each baseline of NAME.
"""

import sys

import pandas as pd

from pipeline.analysis.aggregate import base_cell, variant_table
from pipeline.cache import Pipeline, stage_config
from pipeline.config import Config, ConfigError, load_config
from pipeline.methods import NO_COMMUNICATION, is_learned
from pipeline.stages import maps as maps_stage
from pipeline.stages.tables import markdown


def episodes_of(cfg: Config, pipe: Pipeline, publish: bool = True) -> pd.DataFrame:
    folder = pipe.ensure("tables", cfg, log=lambda s: print(s, file=sys.stderr), publish=publish)
    return base_cell(pd.read_csv(folder / "episodes.csv"), cfg.sim.team_size)


def communicating_learner(method: str) -> bool:
    return is_learned(method) and method not in NO_COMMUNICATION


def main(cfg: Config, pipe: Pipeline, against: list[str], overrides: list[str],
         publish: bool = True) -> int:
    if not against:
        raise ConfigError("ablation: name the configs to compare with, --against NAME ...")
    others = [load_config(name, overrides) for name in against]
    for other in others:   # before any work
        for what, a, b in (("maps", stage_config(maps_stage.STAGE, cfg),
                            stage_config(maps_stage.STAGE, other)),
                           ("evaluate.base_seed", cfg.evaluate.base_seed,
                            other.evaluate.base_seed),
                           ("evaluate.seeds", cfg.evaluate.seeds, other.evaluate.seeds)):
            if a != b:
                raise ConfigError(f"ablation: {other.name} differs from {cfg.name} in {what}; "
                                  f"the variants must run on the same episodes")
    ours = episodes_of(cfg, pipe, publish)
    frames, variants = [ours], [m for m in cfg.evaluate.methods if communicating_learner(m)]
    for other in others:
        theirs = episodes_of(other, pipe, publish)
        theirs = theirs[theirs["method"].map(communicating_learner)]
        theirs = theirs.assign(method=theirs["method"] + f"[{other.name}]")
        variants += sorted(theirs["method"].unique())
        frames.append(theirs)
    episodes = pd.concat(frames, ignore_index=True)
    baselines = [m for m in cfg.evaluate.methods if not is_learned(m) and m != "random"]
    table = variant_table(episodes, variants, baselines, cfg.tables.seed, cfg.tables.bootstrap)
    print(f"ablation: base cell of {cfg.name} ({ours['map'].nunique()} maps x "
          f"{cfg.evaluate.seeds} episode seeds; learned rows averaged over training seeds "
          f"per episode)")
    print(markdown(table), end="")
    return 0
