"""train: the GCN-DQN policy, centrally trained on maps disjoint from the evaluation set.

Writes `policy.pt` (final weights), `snapshots/policy_<episode>.pt` (every
train.snapshot_every episodes), `train_log.csv` (one row per episode: global decision count,
episode, return per robot and mean, length, epsilon, loss, final eta and sigma, distance, why it
ended) and `heldout.json` (the curve's first-against-last 10 % gain, and greedy vs
random-frontier returns on held-out training-distribution maps, each with a bootstrap 95 %
interval of the difference).

Resumable: every train.checkpoint_every episodes the whole trainer state goes to
`results/train/.work-<key>/checkpoint.pt`; a run started again with the same key continues from
there and ends with the same weights as an uninterrupted run.
"""

import json
import os
import shutil
import warnings
from pathlib import Path

import pandas as pd
import torch
from tqdm import tqdm

from pipeline.agents.training import Trainer, learning_evidence
from pipeline.analysis.learning import curve_evidence
from pipeline.cache import Stage
from pipeline.config import Config

CHECKPOINT = "checkpoint.pt"
# The code a training run executes (the policy classes the evaluation alone uses stay out, so
# changing a planner does not retrain).
LEARNER_CODE = ("agents/training.py", "agents/gcn_dqn.py", "agents/baselines.py", "sim",
                "mapping", "noise.py", "analysis/learning.py")


def _save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".part")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train(cfg: Config, work: Path, stop_after_episodes: int | None = None,
          progress: bool = True) -> Trainer:
    """Train (resuming from `work` if a checkpoint is there) until the decision budget is spent,
    or until `stop_after_episodes` episodes have run in this call (tests simulate a kill)."""
    torch.set_num_threads(cfg.train.threads)
    trainer = Trainer(cfg)
    ckpt = work / CHECKPOINT
    if ckpt.is_file():
        with warnings.catch_warnings():  # the replay's CSR adjacencies: torch's beta note
            warnings.simplefilter("ignore", UserWarning)
            trainer.load_state_dict(torch.load(ckpt, weights_only=False))
    bar = tqdm(total=cfg.train.decisions, initial=min(trainer.decisions, cfg.train.decisions),
               desc="train", unit="dec", disable=not progress, smoothing=0.05)
    ran = 0
    snaps = work / "snapshots"
    snaps.mkdir(parents=True, exist_ok=True)
    while not trainer.done:
        before = trainer.decisions
        row = trainer.run_episode()
        bar.update(min(trainer.decisions, cfg.train.decisions) - min(before, cfg.train.decisions))
        bar.set_postfix(ep=row["episode"], ret=f"{row['return_mean']:.0f}",
                        eps=f"{row['epsilon']:.2f}", eta=f"{row['eta']:.2f}")
        ran += 1
        if trainer.episode % cfg.train.snapshot_every == 0:
            _save(trainer.dqn.q.state_dict(), snaps / f"policy_{trainer.episode:05d}.pt")
        if trainer.episode % cfg.train.checkpoint_every == 0 or trainer.done:
            _save(trainer.state_dict(), ckpt)
        if stop_after_episodes is not None and ran >= stop_after_episodes:
            break
    bar.close()
    return trainer


def run(cfg: Config, inputs: dict, out: Path, work: Path) -> None:
    trainer = train(cfg, work)
    torch.save(trainer.dqn.q.state_dict(), out / "policy.pt")
    pd.DataFrame(trainer.log).to_csv(out / "train_log.csv", index=False)
    (out / "heldout.json").write_text(json.dumps(evidence(cfg, trainer), indent=2) + "\n")
    # the snapshots are linked, not moved: the work folder keeps them until the finished
    # artifact is in place, so a kill in any phase resumes with every snapshot
    (out / "snapshots").mkdir()
    for p in sorted((work / "snapshots").glob("*.pt")):
        try:
            os.link(p, out / "snapshots" / p.name)
        except OSError:
            shutil.copyfile(p, out / "snapshots" / p.name)


def evidence(cfg: Config, trainer: Trainer) -> dict:
    """The learning evidence of the final weights: the curve's early-against-late gain and the
    held-out comparison with random frontier (`learning_evidence`)."""
    return {**curve_evidence(trainer.log), **learning_evidence(cfg, trainer.dqn.q),
            "updates": trainer.dqn.updates}


# Training maps are generated from train.map_base_seed with the maps section's generator: the
# evaluation maps' count and seed are not read.
NOT_READ = ("maps.count", "maps.base_seed")

STAGE = Stage(name="train", area="results", sections=("maps", "sim", "train"), inputs=(),
              code=("stages/train.py", *LEARNER_CODE),
              run=run, resumable=True, exclude=NOT_READ)
