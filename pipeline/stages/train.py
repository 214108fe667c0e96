"""train: the GCN-DQN policy, centrally trained on maps disjoint from the evaluation set.

Writes `policy.pt` (final weights), `snapshots/policy_<episode>.pt` (every
train.snapshot_every episodes), `train_log.csv` (one row per episode: global decision count,
episode, return per robot and mean, length, epsilon, loss, final eta and sigma, distance, why it
ended) and `heldout.json` (the curve's first-against-last 10 % gain, and greedy vs
random-frontier returns on held-out training-distribution maps, each with a bootstrap 95 %
interval of the difference).

One artifact per training seed: the stage runs on a config with one seed in `train.seeds`
(`config.with_seed`); `make train` and the stages that read policies run every seed of the list.
Data collection runs in rounds on the executor of `train.executor` / `train.workers`
(`pipeline.agents.training.run_rounds`); the held-out evidence runs there too.

Resumable: at the first round boundary after every train.checkpoint_every episodes the whole
trainer state goes to `results/train/.work-<key>/checkpoint.pt`; a run started again with the same
key continues from there and ends with the same weights as an uninterrupted run.
"""

import json
import os
import shutil
import warnings
from pathlib import Path

import pandas as pd
import torch
from tqdm import tqdm

from pipeline.agents.training import Trainer, learning_evidence, run_rounds, weights_bytes
from pipeline.analysis.learning import curve_evidence
from pipeline.cache import Stage
from pipeline.config import Config
from pipeline.parallel import make_executor

CHECKPOINT = "checkpoint.pt"
# The code a training run executes: the learner, the planners a demonstrator or the held-out
# evidence's random baseline is built from (and their registry), the simulator, the mapping. The
# evaluation's own stages and tables stay out, so changing them does not retrain.
LEARNER_CODE = ("agents/training.py", "agents/gcn_dqn.py", "agents/baselines.py", "agents/em.py",
                "methods.py", "sim", "mapping", "noise.py", "geometry.py", "analysis/learning.py")


def _save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".part")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def one_seed(cfg: Config) -> int:
    if len(cfg.train.seeds) != 1:
        raise ValueError(f"a training run has one seed; got train.seeds = {cfg.train.seeds} "
                         "(use config.with_seed)")
    return cfg.train.seeds[0]


def executor_of(cfg: Config):
    t = cfg.train
    return make_executor(t.executor, t.workers, t.scheduler, section="train")


def train(cfg: Config, work: Path, stop_after_rounds: int | None = None,
          progress: bool = True, executor=None) -> Trainer:
    """Train (resuming from `work` if a checkpoint is there) until the decision budget is spent,
    or until `stop_after_rounds` rounds have run in this call (tests simulate a kill)."""
    torch.set_num_threads(cfg.train.threads)
    trainer = Trainer(cfg, one_seed(cfg))
    ckpt = work / CHECKPOINT
    if ckpt.is_file():
        with warnings.catch_warnings():  # the replay's CSR adjacencies: torch's beta note
            warnings.simplefilter("ignore", UserWarning)
            trainer.load_state_dict(torch.load(ckpt, weights_only=False))
    bar = tqdm(total=cfg.train.decisions, initial=min(trainer.decisions, cfg.train.decisions),
               desc=f"train seed {trainer.seed}", unit="dec", disable=not progress,
               smoothing=0.05)
    snaps = work / "snapshots"
    snaps.mkdir(parents=True, exist_ok=True)
    t = cfg.train
    state = {"shown": min(trainer.decisions, t.decisions), "saved": trainer.episode}

    def on_round(tr: Trainer) -> None:
        now = min(tr.decisions, t.decisions)
        bar.update(now - state["shown"])
        state["shown"] = now
        row = tr.log[-1]
        bar.set_postfix(ep=row["episode"], ret=f"{row['return_mean']:.0f}",
                        eps=f"{row['epsilon']:.2f}", eta=f"{row['eta']:.2f}")
        first = tr.episode - t.episodes_per_round
        if tr.episode // t.snapshot_every > first // t.snapshot_every:
            _save(tr.dqn.q.state_dict(), snaps / f"policy_{tr.episode:05d}.pt")
        if tr.episode - state["saved"] >= t.checkpoint_every or tr.done:
            _save(tr.state_dict(), ckpt)
            state["saved"] = tr.episode

    own = executor is None
    executor = executor_of(cfg) if own else executor
    try:
        with executor:
            run_rounds(trainer, executor, t.overlap, on_round, stop_after_rounds)
    finally:
        bar.close()
    return trainer


def run(cfg: Config, inputs: dict, out: Path, work: Path) -> None:
    executor = executor_of(cfg)
    with executor:
        trainer = train(cfg, work, executor=executor)
        evidence_ = evidence(cfg, trainer, executor)
    torch.save(trainer.dqn.q.state_dict(), out / "policy.pt")
    pd.DataFrame(trainer.log).to_csv(out / "train_log.csv", index=False)
    (out / "heldout.json").write_text(json.dumps(evidence_, indent=2) + "\n")
    # the snapshots are linked, not moved: the work folder keeps them until the finished
    # artifact is in place, so a kill in any phase resumes with every snapshot
    (out / "snapshots").mkdir()
    for p in sorted((work / "snapshots").glob("*.pt")):
        try:
            os.link(p, out / "snapshots" / p.name)
        except OSError:
            shutil.copyfile(p, out / "snapshots" / p.name)


def evidence(cfg: Config, trainer: Trainer, executor=None) -> dict:
    """The learning evidence of the final weights: the curve's early-against-late gain and the
    held-out comparison with random frontier (`learning_evidence`)."""
    return {**curve_evidence(trainer.log),
            **learning_evidence(cfg, weights_bytes(trainer.dqn.q), trainer.seed, executor),
            "seed": trainer.seed, "updates": trainer.dqn.updates}


# Training maps are generated from train.map_base_seed with the maps section's generator: the
# evaluation maps' count and seed are not read.
NOT_READ = ("maps.count", "maps.base_seed")
# How the work is executed: never changes the weights.
EXECUTION = ("train.executor", "train.workers", "train.scheduler")

# The demonstrators' constants (train.dqn.demonstrator: nearest_revisit's threshold and radius,
# EM's weights): the actors' guide and the margin loss's labels follow them.
SECTIONS = ("maps", "sim", "train", "planners.nearest_revisit", "planners.em", "planners.nearest_em")

STAGE = Stage(name="train", area="results", sections=SECTIONS, inputs=(),
              code=("stages/train.py", *LEARNER_CODE),
              run=run, resumable=True, exclude=NOT_READ + EXECUTION)
