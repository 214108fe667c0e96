"""select: the policy that evaluation uses, chosen among the training snapshots by validation.

DQN's greedy policy can drift after its best point (the paper-config run peaked mid-training,
then traded more exploration for more sigma_max failures). Every kept snapshot and the final
weights are run on `select.validation_maps` validation maps (their own seeds, disjoint from the
training, held-out and evaluation maps), and the one with the highest mean return is kept. The
learning evidence is then measured for that policy on the held-out maps, which took no part in
the choice.

Writes policy.pt (the chosen weights), selection.csv (every candidate's validation return) and
heldout.json (first/last 10 % of training returns; greedy vs random-frontier returns on the
held-out maps, paired by map and seed, with a bootstrap 95 % interval of the mean difference).
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from scipy.stats import bootstrap
from tqdm import tqdm

from pipeline.agents.baselines import RandomFrontier
from pipeline.agents.gcn_dqn import QNetwork
from pipeline.agents.training import (GreedyPolicy, heldout_returns, net_params, reward_params,
                                      training_world)
from pipeline.cache import Stage
from pipeline.config import Config
from pipeline.sim.episode import TeamEnv
from pipeline.sim.rollout import run_episode


def validation_returns(cfg: Config, policy) -> np.ndarray:
    """(maps, seeds) mean returns of `policy` on the validation maps."""
    s, rp = cfg.select, reward_params(cfg)
    out = np.zeros((s.validation_maps, s.validation_seeds))
    for k in range(s.validation_maps):
        world = training_world(cfg, k, s.validation_base_seed)
        for j in range(s.validation_seeds):
            env = TeamEnv(world, cfg.sim)
            out[k, j] = run_episode(env, policy, seed=20_000 + 100 * k + j, rp=rp).returns.mean()
    return out


def candidates(train_dir: Path) -> list[tuple[str, Path]]:
    snaps = sorted((train_dir / "snapshots").glob("policy_*.pt"))
    return [(p.stem, p) for p in snaps] + [("final", train_dir / "policy.pt")]


def _q(cfg: Config, path: Path) -> QNetwork:
    q = QNetwork(net_params(cfg))
    q.load_state_dict(torch.load(path, weights_only=True))
    q.eval()
    return q


def run(cfg: Config, inputs: dict, out: Path) -> None:
    torch.set_num_threads(1)
    train_dir = Path(inputs["train"])
    rows = []
    for name, path in tqdm(candidates(train_dir), desc="select", unit="policy"):
        r = validation_returns(cfg, GreedyPolicy(_q(cfg, path)))
        rows.append({"candidate": name, "validation_return": float(r.mean())})
    table = pd.DataFrame(rows)
    table.to_csv(out / "selection.csv", index=False)
    best = table.iloc[int(np.argmax(table["validation_return"].to_numpy()))]
    chosen = dict(candidates(train_dir))[best["candidate"]]
    shutil.copyfile(chosen, out / "policy.pt")
    log = pd.read_csv(train_dir / "train_log.csv")
    evidence = learning_evidence(cfg, log, _q(cfg, chosen))
    evidence["selected"] = str(best["candidate"])
    evidence["selected_validation_return"] = float(best["validation_return"])
    (out / "heldout.json").write_text(json.dumps(evidence, indent=2) + "\n")


def learning_evidence(cfg: Config, log: pd.DataFrame, q) -> dict:
    k = max(1, len(log) // 10)
    n, seeds = cfg.train.heldout_maps, cfg.train.heldout_seeds
    greedy = heldout_returns(cfg, GreedyPolicy(q), n, seeds)
    rand = heldout_returns(cfg, RandomFrontier(seed=cfg.train.seed), n, seeds)
    diff = (greedy - rand).mean(axis=1)   # paired by (map, seed); maps are resampled
    lo = hi = float(diff.mean())
    if n >= 2 and np.ptp(diff) > 0:
        ci = bootstrap((diff,), np.mean, confidence_level=0.95, n_resamples=10_000,
                       rng=np.random.default_rng(0)).confidence_interval
        lo, hi = float(ci.low), float(ci.high)
    return {
        "episodes": len(log), "decisions": int(log["decisions_total"].iloc[-1]),
        "return_first_10pct": float(log["return_mean"].iloc[:k].mean()),
        "return_last_10pct": float(log["return_mean"].iloc[-k:].mean()),
        "heldout_maps": n, "heldout_seeds": seeds,
        "heldout_greedy_mean": float(greedy.mean()), "heldout_random_mean": float(rand.mean()),
        "heldout_diff_mean": float(diff.mean()), "heldout_diff_ci95": [lo, hi],
        "heldout_greedy": greedy.tolist(), "heldout_random": rand.tolist(),
    }


STAGE = Stage(name="select", area="results", sections=("maps", "sim", "train", "select"),
              inputs=("train",), code=("stages/select.py", "agents", "sim", "mapping"), run=run)
