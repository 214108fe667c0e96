"""train: the GCN-DQN policy, centrally trained on maps disjoint from the evaluation set.

Writes `policy.pt` (final weights), `snapshots/policy_<episode>.pt` (every
train.snapshot_every episodes), `train_log.csv` (one row per episode: global decision count,
episode, return per robot and mean, length, epsilon, loss, final eta and sigma, distance, why it
ended) and `heldout.json` (greedy vs random-frontier returns on held-out training-distribution
maps, with a bootstrap 95 % interval of the difference).

Resumable: every train.checkpoint_every episodes the whole trainer state goes to
`results/train/.work-<key>/checkpoint.pt`; a run started again with the same key continues from
there and ends with the same weights as an uninterrupted run.
"""

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from scipy.stats import bootstrap
from tqdm import tqdm

from pipeline.agents.baselines import RandomFrontier
from pipeline.agents.training import GreedyPolicy, Trainer, heldout_returns
from pipeline.cache import Stage
from pipeline.config import Config

CHECKPOINT = "checkpoint.pt"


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
    (out / "snapshots").mkdir()
    for p in sorted((work / "snapshots").glob("*.pt")):
        os.replace(p, out / "snapshots" / p.name)
    pd.DataFrame(trainer.log).to_csv(out / "train_log.csv", index=False)
    (out / "heldout.json").write_text(json.dumps(evidence(cfg, trainer), indent=2) + "\n")


def evidence(cfg: Config, trainer: Trainer) -> dict:
    """The learning evidence: early vs late training returns, and greedy vs random on held-out
    training-distribution maps (paired by map; bootstrap 95 % interval of the mean difference)."""
    log = pd.DataFrame(trainer.log)
    k = max(1, len(log) // 10)
    n, seeds = cfg.train.heldout_maps, cfg.train.heldout_seeds
    greedy = heldout_returns(cfg, GreedyPolicy(trainer.dqn.q), n, seeds)
    rand = heldout_returns(cfg, RandomFrontier(seed=cfg.train.seed), n, seeds)
    # paired by (map, seed); the interval resamples maps (their mean differences)
    diff = (greedy - rand).mean(axis=1)
    if n >= 2 and np.ptp(diff) > 0:
        ci = bootstrap((diff,), np.mean, confidence_level=0.95, n_resamples=10_000,
                       rng=np.random.default_rng(0)).confidence_interval
        lo, hi = float(ci.low), float(ci.high)
    else:
        lo = hi = float(diff.mean())
    return {
        "episodes": len(log), "decisions": trainer.decisions, "updates": trainer.dqn.updates,
        "return_first_10pct": float(log["return_mean"].iloc[:k].mean()),
        "return_last_10pct": float(log["return_mean"].iloc[-k:].mean()),
        "heldout_maps": n, "heldout_seeds": seeds,
        "heldout_greedy_mean": float(greedy.mean()), "heldout_random_mean": float(rand.mean()),
        "heldout_diff_mean": float(diff.mean()), "heldout_diff_ci95": [lo, hi],
        "heldout_greedy": greedy.tolist(), "heldout_random": rand.tolist(),
    }


STAGE = Stage(name="train", area="results", sections=("maps", "sim", "train"), inputs=(),
              code=("stages/train.py", "agents", "sim", "mapping"), run=run, resumable=True)
