"""Centralised training of the shared GCN-DQN policy (library code: no file I/O).

One network acts for every robot; all robots' transitions go into one replay buffer, and the
rewards read the team's SLAM solution against ground truth (the global map is available during
training). Each episode is a fresh training map (seeds disjoint from the evaluation maps) with the
random team start that map comes with.

`Trainer.state_dict()` holds everything needed to resume between episodes (weights, target,
optimiser, replay buffer, generator states, counters, the log), so a run stopped and resumed at
an episode boundary ends with the same weights as an uninterrupted run.
"""

import dataclasses

import numpy as np
import torch
from scipy.stats import bootstrap

from pipeline.agents.baselines import NearestFrontier, RandomFrontier
from pipeline.agents.gcn_dqn import (DQN, DQNParams, NetParams, NStep, ReplayBuffer, Transition,
                                     greedy_actions, prepare)
from pipeline.config import Config, params_from
from pipeline.sim.episode import TeamEnv
from pipeline.sim.reward import RewardParams
from pipeline.sim.rollout import run_episode
from pipeline.sim.world import generate_map


def reward_params(cfg: Config) -> RewardParams:
    e = cfg.sim.episode
    return params_from(RewardParams, cfg.train.reward, sigma_max=e.sigma_max, eta_min=e.eta_min)


def net_params(cfg: Config) -> NetParams:
    return params_from(NetParams, cfg.train.net)


def dqn_params(cfg: Config) -> DQNParams:
    d = cfg.train.dqn
    return params_from(DQNParams, d, eps_decay_decisions=int(d.eps_fraction * cfg.train.decisions),
                       lr_decay_decisions=cfg.train.decisions)


def training_world(cfg: Config, k: int, base_seed: int | None = None):
    maps = dataclasses.replace(cfg.maps, base_seed=cfg.train.map_base_seed
                               if base_seed is None else base_seed)
    return generate_map(maps, k)


def transition_discount(p: DQNParams, steps: int) -> float:
    """The discount of one decision's transition: gamma, or gamma^steps when gamma is per
    simulation step."""
    return p.gamma ** steps if p.discount == "step" else p.gamma


class GreedyPolicy:
    """The learned policy acting greedily (evaluation and decentralised execution)."""
    name = "learned"

    def __init__(self, q: torch.nn.Module):
        self.q = q

    @torch.no_grad()
    def choose(self, obs) -> int:
        g = prepare(obs.graph, self.q.p)
        a, _ = greedy_actions(self.q(g), g)
        return int(a[0])


class _EpsilonGreedy:
    def __init__(self, trainer: "Trainer"):
        self.t = trainer
        self.guide = NearestFrontier()

    def choose(self, obs) -> int:
        eps = self.t.dqn.epsilon(self.t.decisions)
        guide = self.guide.choose(obs) if self.t.p.explore_guide > 0 else None
        return self.t.dqn.act(self.t.prepared(obs.graph), eps, self.t.rng, guide)


class Trainer:
    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.rp = reward_params(cfg)
        self.p = dqn_params(cfg)
        self.reward_scale = cfg.train.dqn.reward_scale
        self.dqn = DQN(net_params(cfg), self.p, seed=cfg.train.seed)
        self.buffer = ReplayBuffer(self.p.buffer_size)
        self.nstep = NStep(self.p.n_step)   # empty between episodes
        self.rng = np.random.default_rng([cfg.train.seed, 1])  # exploration and minibatches
        self.episode = 0
        self.decisions = 0
        self.log: list[dict] = []
        self._losses: list[float] = []
        self._prepared: dict[int, tuple] = {}   # id(graph) -> (graph, prepared), one episode

    def prepared(self, graph):
        """The network's view of a graph of this episode, computed once: a robot's decision
        graph is the next state of its previous transition and the state of its next one."""
        hit = self._prepared.get(id(graph))
        if hit is None or hit[0] is not graph:
            hit = self._prepared[id(graph)] = (graph, prepare(graph, self.dqn.q.p))
        return hit[1]

    @property
    def done(self) -> bool:
        return self.decisions >= self.cfg.train.decisions

    def _on_transition(self, tr) -> None:
        nxt = None if tr.next_state is None else self.prepared(tr.next_state)
        one = Transition(self.prepared(tr.state), tr.action, tr.reward * self.reward_scale, nxt,
                         tr.terminated, transition_discount(self.p, tr.steps))
        for t in self.nstep.push(tr.robot, one):
            self.buffer.add(t)
        self.decisions += 1
        if len(self.buffer) >= max(self.p.learning_starts, self.p.batch_size) and \
                self.decisions % self.p.train_every == 0:
            self._losses.append(self.dqn.update(self.buffer.sample(self.p.batch_size, self.rng),
                                                lr=self.dqn.lr(self.decisions)))

    def run_episode(self) -> dict:
        """One training episode; returns its log row."""
        k = self.episode
        env = TeamEnv(training_world(self.cfg, k), self.cfg.sim)
        self._losses = []
        eps = self.dqn.epsilon(self.decisions)
        s = run_episode(env, _EpsilonGreedy(self), seed=k, rp=self.rp,
                        on_transition=self._on_transition)
        for t in self.nstep.flush():        # truncated episodes leave tails behind
            self.buffer.add(t)
        self._prepared.clear()
        row = {
            "episode": k, "decisions_total": self.decisions, "updates": self.dqn.updates,
            "steps": s.steps, "decisions": s.decisions, "epsilon": round(eps, 6),
            "lr": self.dqn.lr(self.decisions),
            "loss": float(np.mean(self._losses)) if self._losses else float("nan"),
            "return_mean": float(s.returns.mean()),
            **{f"return_{r}": float(v) for r, v in enumerate(s.returns)},
            "eta": s.eta, "sigma": float(s.sigma.max()), "rmse_pose": s.rmse_pose,
            "distance": float(s.distance.sum()), "why": s.why,
        }
        self.log.append(row)
        self.episode += 1
        return row

    def state_dict(self) -> dict:
        return {"dqn": self.dqn.state_dict(), "buffer": self.buffer.state_dict(),
                "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                "episode": self.episode, "decisions": self.decisions, "log": list(self.log)}

    def load_state_dict(self, d: dict) -> None:
        self.dqn.load_state_dict(d["dqn"])
        self.buffer.load_state_dict(d["buffer"])
        self.rng.bit_generator.state = d["rng"]
        torch.set_rng_state(d["torch_rng"])
        self.episode, self.decisions, self.log = d["episode"], d["decisions"], list(d["log"])


def heldout_returns(cfg: Config, policy, n_maps: int, n_seeds: int = 1,
                    base_seed: int | None = None, seed_offset: int = 10_000) -> np.ndarray:
    """Mean return per episode of `policy` on training-distribution maps drawn from `base_seed`
    (default: the held-out maps): (n_maps, n_seeds), the same episode seeds for every policy
    (paired)."""
    rp = reward_params(cfg)
    base = cfg.train.heldout_base_seed if base_seed is None else base_seed
    out = np.zeros((n_maps, n_seeds))
    for k in range(n_maps):
        world = training_world(cfg, k, base)
        for s in range(n_seeds):
            env = TeamEnv(world, cfg.sim)
            out[k, s] = run_episode(env, policy, seed=seed_offset + 100 * k + s,
                                    rp=rp).returns.mean()
    return out


def learning_evidence(cfg: Config, q: torch.nn.Module) -> dict:
    """The greedy policy of `q` against random frontier on the held-out maps, paired by
    (map, seed), with a bootstrap 95 % interval of the mean difference that resamples maps."""
    n, seeds = cfg.train.heldout_maps, cfg.train.heldout_seeds
    greedy = heldout_returns(cfg, GreedyPolicy(q), n, seeds)
    rand = heldout_returns(cfg, RandomFrontier(seed=cfg.train.seed), n, seeds)
    diff = (greedy - rand).mean(axis=1)
    lo = hi = float(diff.mean())
    if n >= 2 and np.ptp(diff) > 0:
        ci = bootstrap((diff,), np.mean, confidence_level=0.95, n_resamples=10_000,
                       rng=np.random.default_rng(0)).confidence_interval
        lo, hi = float(ci.low), float(ci.high)
    return {
        "heldout_maps": n, "heldout_seeds": seeds,
        "heldout_greedy_mean": float(greedy.mean()), "heldout_random_mean": float(rand.mean()),
        "heldout_diff_mean": float(diff.mean()), "heldout_diff_ci95": [lo, hi],
        "heldout_greedy": greedy.tolist(), "heldout_random": rand.tolist(),
    }
