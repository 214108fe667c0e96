"""Centralised training of the shared GCN-DQN policy, in rounds (library code: no file I/O).

One network acts for every robot; all robots' transitions go into one replay buffer, and the
rewards read the team's SLAM solution against ground truth (the global map is available during
training). Episode e runs on training map e (seeds disjoint from the evaluation maps) with the
random team start that map comes with, episode seed e.

Training runs in rounds (`run_rounds`). The learner publishes its weights; the round's
`train.episodes_per_round` episodes are collected by epsilon-greedy actors, each a pure function
of (config, weights, episode index, epsilon) with its own exploration stream
SeedSequence([seed, 2, e]) (`collect_episode`), in parallel on an executor; their transitions
enter the replay buffer in episode order; the learner makes the round's updates (one per
`train_every` decisions, each at its decision count's learning rate). With `train.overlap` the
next round is collected, with the weights published before these updates, while the learner
prepares the round's transitions and updates (the round's episodes are counted in first,
`Trainer.accept`, so the next round's tasks are known before the replay work). The weights
depend on the config alone, never on the number of workers or their timing.

`Trainer.state_dict()` holds everything needed to resume at a round boundary (weights, target,
optimiser, replay buffer, generator state, counters, the log, the weights the next round uses),
so a run killed mid-round resumes at the round's start and ends with the same weights.
"""

import dataclasses
import io

import numpy as np
import torch
from scipy.stats import bootstrap

from pipeline import methods
from pipeline.agents.baselines import NearestFrontier, RandomFrontier, nearest_in_graph
from pipeline.agents.gcn_dqn import (DQN, DQNParams, NetParams, NStep, PrioritizedReplay,
                                     QNetwork, ReplayBuffer, Transition, epsilon_greedy,
                                     greedy_action, greedy_actions, loops_mask,
                                     masked_frontier_q, prepare)
from pipeline.config import Config, params_from
from pipeline.sim.episode import TeamEnv
from pipeline.sim.reward import RewardParams
from pipeline.sim.rollout import run_episode
from pipeline.sim.world import generate_map


def reward_params(cfg: Config) -> RewardParams:
    e = cfg.sim.episode
    return params_from(RewardParams, cfg.train.reward, sigma_max=e.sigma_max, eta_min=e.eta_min)


def learner_reward_params(cfg: Config) -> RewardParams:
    """The reward the training episodes pay the learner: the paper's, with r_incre times
    train.dqn.incre_scale and train.dqn's shaping terms (the greedy episodes of the held-out and
    validation evidence, and the evaluation, pay the paper's, `reward_params`)."""
    rp, d = reward_params(cfg), cfg.train.dqn
    return dataclasses.replace(rp, r_incre=rp.r_incre * d.incre_scale,
                               sigma_shaping=d.sigma_shaping, belief_shaping=d.belief_shaping)


def net_params(cfg: Config) -> NetParams:
    return params_from(NetParams, cfg.train.net, landmark_radius=cfg.sim.sonar.max_range)


def dqn_params(cfg: Config) -> DQNParams:
    d = cfg.train.dqn
    return params_from(DQNParams, d, eps_decay_decisions=int(d.eps_fraction * cfg.train.decisions),
                       lr_decay_decisions=cfg.train.decisions)


def demonstrator_policy(cfg: Config):
    """The planner train.dqn.demonstrator names, with its `planners` constants, whose choices
    guide exploration and, read from a stored graph (its `from_graph`), label the margin loss."""
    name = cfg.train.dqn.demonstrator
    return methods.build(name, params=methods.planner_params(name, cfg.planners))


def training_world(cfg: Config, k: int, base_seed: int | None = None):
    maps = dataclasses.replace(cfg.maps, base_seed=cfg.train.map_base_seed
                               if base_seed is None else base_seed)
    return generate_map(maps, k)


def curriculum_config(cfg: Config) -> Config:
    """The config of a curriculum round: training maps of train.curriculum_size m with
    train.curriculum_landmarks landmarks (map k still seeded by [map_base_seed, k])."""
    t = cfg.train
    return dataclasses.replace(cfg, maps=dataclasses.replace(
        cfg.maps, size=t.curriculum_size, landmarks=t.curriculum_landmarks))


def transition_discount(p: DQNParams, steps: int) -> float:
    """The discount of one decision's transition: gamma, or gamma^steps when gamma is per
    simulation step."""
    return p.gamma ** steps if p.discount == "step" else p.gamma


class GreedyPolicy:
    """The learned policy acting greedily (evaluation and decentralised execution)."""
    name = "learned"

    def __init__(self, q: torch.nn.Module):
        self.q = q
        self.p = q.p

    def vertex_q(self, g) -> torch.Tensor:
        """The Q-value of every vertex of prepared graph `g`."""
        return self.q(g)

    @torch.no_grad()
    def choose(self, obs) -> int:
        g = prepare(obs.graph, self.p)
        return greedy_action(self.vertex_q(g), g)


class EnsemblePolicy(GreedyPolicy):
    """The training seeds' networks acting as one, greedily: each frontier's Q is the mean of the
    networks' Q-values (summed in the seeds' order), the masked argmax as `GreedyPolicy`'s."""
    name = "learned_ensemble"

    def __init__(self, qs: list[torch.nn.Module]):
        if not qs:
            raise ValueError("an ensemble needs at least one network")
        if any(q.p != qs[0].p for q in qs):
            raise ValueError("the ensemble's networks must share their NetParams")
        self.qs = list(qs)
        self.p = qs[0].p

    def vertex_q(self, g) -> torch.Tensor:
        total = self.qs[0](g)
        for q in self.qs[1:]:
            total = total + q(g)
        return total / len(self.qs)


class CautiousPolicy(GreedyPolicy):
    """The learned policy that departs from nearest frontier's choice only where it is sure: it
    takes its greedy frontier when that frontier's Q exceeds the nearest exploration frontier's
    by more than `advantage` (the network's units: the return x train.dqn.reward_scale), nearest
    frontier's otherwise. 0 is `GreedyPolicy` (but for exact ties, which go to nearest); a large
    advantage is nearest frontier."""
    name = "learned_cautious"

    def __init__(self, q: torch.nn.Module, advantage: float = 0.025):
        super().__init__(q)
        self.advantage = advantage

    @torch.no_grad()
    def choose(self, obs) -> int:
        g = prepare(obs.graph, self.p)
        q = self.vertex_q(g)
        a, best = greedy_actions(q, g)
        qf, _ = masked_frontier_q(q, g)
        n = NearestFrontier().from_graph(obs.graph)
        return int(a[0]) if float(best[0] - qf[n]) > self.advantage else n


class LoopsPolicy(GreedyPolicy):
    """The learned policy choosing between nearest frontier's goal and the loops: its greedy
    frontier among nearest frontier's choice and every allowed revisiting and rendezvous
    frontier. It never departs to another exploration frontier, which the lookahead found worth
    nothing against nearest's choice (docs/training.md, "How much better than nearest frontier
    can a team choose?"); the network decides only whether and where to close a loop.

    With `advantage` (the network's units, as `CautiousPolicy`'s) the best loop is taken only
    where its Q exceeds nearest's choice's by more than it: above 0 the team loops less, below 0
    more, with the network still ranking the loops. 0 is the plain greedy choice above."""
    name = "learned_loops"

    def __init__(self, q: torch.nn.Module, advantage: float = 0.0):
        super().__init__(q)
        self.advantage = advantage

    @torch.no_grad()
    def choose(self, obs) -> int:
        g = prepare(obs.graph, self.p)
        qf, _ = masked_frontier_q(self.vertex_q(g), g)
        keep = torch.as_tensor(loops_mask(obs.graph))
        if self.advantage != 0.0:
            n = nearest_in_graph(obs.graph)
            keep[n] = False             # the best loop, against nearest's choice
            if not bool(keep.any()):
                return n
        best = int(torch.argmax(torch.where(keep, qf, torch.full_like(qf, -torch.inf))))
        if self.advantage == 0.0:
            return best
        return best if float(qf[best] - qf[n]) > self.advantage else n


class EpsilonGreedy:
    """The actor's policy: epsilon-greedy over the allowed frontiers of the Q-network's graph, an
    exploratory decision following the guide (a planner; nearest frontier unless given) with
    probability explore_guide. With `labels` (a dict) the guide's choice at every decision is
    kept there by id of the decision's graph: the margin loss's labels for a demonstrator that
    cannot read its choice from a stored graph (EM needs the virtual map)."""

    def __init__(self, q: torch.nn.Module, epsilon: float, explore_guide: float,
                 rng: np.random.Generator, guide=None, labels: dict | None = None):
        self.q, self.eps, self.explore_guide, self.rng = q, epsilon, explore_guide, rng
        self.guide = NearestFrontier() if guide is None else guide
        self.labels = labels

    @torch.no_grad()
    def choose(self, obs) -> int:
        guide = self.guide.choose(obs) \
            if self.explore_guide > 0 or self.labels is not None else None
        if self.labels is not None:
            self.labels[id(obs.graph)] = int(guide)
        return epsilon_greedy(self.q, prepare(obs.graph, self.q.p), self.eps, self.rng,
                              self.explore_guide, guide)


def labels_at_collection(cfg: Config, demonstrator) -> bool:
    """Whether the actors record the demonstrator's choices for the margin loss: when it is on
    and the demonstrator (`demonstrator_policy`) cannot read them from a stored graph (no
    `from_graph`)."""
    return cfg.train.dqn.margin_weight > 0 and not hasattr(demonstrator, "from_graph")


def weights_bytes(q: torch.nn.Module) -> bytes:
    buf = io.BytesIO()
    torch.save(q.state_dict(), buf)
    return buf.getvalue()


def load_q(net: NetParams, weights: bytes) -> QNetwork:
    q = QNetwork(net)
    q.load_state_dict(torch.load(io.BytesIO(weights), weights_only=True))
    q.eval()
    return q


@dataclasses.dataclass(frozen=True)
class ActorTask:
    cfg: Config
    seed: int           # the training seed
    episode: int        # global episode index: training map, episode seed, exploration stream
    epsilon: float
    weights: bytes      # the published Q-network


@dataclasses.dataclass
class EpisodeData:
    episode: int
    epsilon: float
    transitions: list   # RobotTransition, in the order they completed (numpy graphs)
    summary: dict       # the log row's episode fields
    # The demonstrator's choice in each transition's state, recorded by the actor
    # (`labels_at_collection`); None: the learner reads it from the stored graph.
    guides: list[int] | None = None


def episode_error(err: Exception) -> str:
    """One line naming an episode's failure: 'error: <type>: <message>' (gtsam's messages span
    several lines)."""
    return f"error: {type(err).__name__}: {' '.join(str(err).split())}"


def failed_summary(err: Exception, n_robots: int) -> dict:
    """The log row of a training episode the simulator could not finish (e.g. gtsam's
    IndeterminateSystemException): no decisions, no returns, why it failed. Its transitions are
    dropped: they are cut where the simulator stopped, not by a terminal or the step limit."""
    nan = float("nan")
    return {"steps": 0, "decisions": 0, "return_mean": nan,
            **{f"return_{r}": nan for r in range(n_robots)}, "eta": nan, "sigma": nan,
            "rmse_pose": nan, "distance": nan, "why": episode_error(err)}


def collect_episode(task: ActorTask) -> EpisodeData:
    """One training episode of an epsilon-greedy actor with the published weights."""
    torch.set_num_threads(1)
    cfg, e = task.cfg, task.episode
    rng = np.random.default_rng([task.seed, 2, e])
    demonstrator = demonstrator_policy(cfg)
    labels = {} if labels_at_collection(cfg, demonstrator) else None
    policy = EpsilonGreedy(load_q(net_params(cfg), task.weights), task.epsilon,
                           cfg.train.dqn.explore_guide, rng, demonstrator, labels)
    transitions: list = []
    try:
        s = run_episode(TeamEnv(training_world(cfg, e), cfg.sim), policy, seed=e,
                        rp=learner_reward_params(cfg), on_transition=transitions.append)
    except Exception as err:  # recorded, never raised: see `failed_summary`
        return EpisodeData(e, task.epsilon, [], failed_summary(err, cfg.sim.team_size))
    summary = {"steps": s.steps, "decisions": s.decisions,
               "return_mean": float(s.returns.mean()),
               **{f"return_{r}": float(v) for r, v in enumerate(s.returns)},
               "eta": s.eta, "sigma": float(s.sigma.max()), "rmse_pose": s.rmse_pose,
               "distance": float(s.distance.sum()), "why": s.why}
    guides = None if labels is None else [labels[id(tr.state)] for tr in transitions]
    return EpisodeData(e, task.epsilon, transitions, summary, guides)


def cut_transitions(res: EpisodeData, truncation: str) -> set[int]:
    """The transitions the learner ends at the step limit: with `truncation` "terminal" and the
    episode cut by episode.max_steps, each robot's last one (nothing is bootstrapped after the
    limit, as nothing is paid after it); none otherwise."""
    if truncation != "terminal" or res.summary["why"] != "max_steps":
        return set()
    return set({tr.robot: i for i, tr in enumerate(res.transitions)}.values())


class Trainer:
    def __init__(self, cfg: Config, seed: int):
        self.cfg, self.seed = cfg, seed
        self.p = dqn_params(cfg)
        self.demonstrator = demonstrator_policy(cfg)   # labels stored states (margin loss)
        self.reward_scale = cfg.train.dqn.reward_scale
        self.dqn = DQN(net_params(cfg), self.p, seed=seed)
        self.buffer = PrioritizedReplay(self.p.buffer_size, self.p.per_alpha) \
            if self.p.prioritized else ReplayBuffer(self.p.buffer_size)
        self.rng = np.random.default_rng([seed, 1])  # minibatches
        self.episode = 0          # episodes absorbed
        self.decisions = 0        # decisions absorbed
        self.learned_to = 0       # decisions whose updates are done
        self._unstored: list[EpisodeData] = []   # accepted, not yet in the replay (`store`)
        self.log: list[dict] = []
        self.published = weights_bytes(self.dqn.q)   # the weights the next round collects with

    @property
    def done(self) -> bool:
        return self.decisions >= self.cfg.train.decisions

    def round_tasks(self) -> list[ActorTask]:
        """The next round's episodes, collected with the published weights (on the
        curriculum's maps while it lasts, `curriculum_config`)."""
        eps = self.dqn.epsilon(self.decisions)
        k = self.cfg.train.episodes_per_round
        cfg = curriculum_config(self.cfg) \
            if self.decisions < self.cfg.train.curriculum_decisions else self.cfg
        return [ActorTask(cfg, self.seed, self.episode + i, eps, self.published)
                for i in range(k)]

    def absorb(self, results: list[EpisodeData]) -> None:
        """`accept` the round's episodes, then `store` their transitions."""
        self.accept(results)
        self.store()

    def accept(self, results: list[EpisodeData]) -> None:
        """Count the round's episodes in (their log rows, the decision and episode counts the
        next round's tasks read), their transitions queued for `store`: so the next round can be
        handed out before the replay work. A failed episode adds its log row only; a round in
        which every episode failed is a fault of the code, not of an episode, and stops training
        with the first error."""
        if results and all(r.summary["why"].startswith("error:") for r in results):
            raise RuntimeError(f"every episode of the round from episode {results[0].episode} "
                               f"failed; the first: {results[0].summary['why']}")
        for res in results:
            if res.episode != self.episode:
                raise RuntimeError(f"episode {res.episode} arrived where {self.episode} was due")
            self.decisions += len(res.transitions)
            self.log.append({"episode": res.episode, "decisions_total": self.decisions,
                             "epsilon": round(res.epsilon, 6), **res.summary})
            self.episode += 1
            self._unstored.append(res)

    def store(self) -> None:
        """The accepted episodes' transitions into the replay buffer, in episode order (n-step
        targets per robot; each graph prepared once: a decision's graph is the next state of
        the robot's previous transition and the state of its next one)."""
        for res in self._unstored:
            nstep, prepared = NStep(self.p.n_step), {}

            def view(graph):
                hit = prepared.get(id(graph))
                if hit is None:
                    hit = prepared[id(graph)] = (graph, prepare(graph, self.dqn.q.p))
                return hit[1]
            cut = cut_transitions(res, self.p.truncation)
            for i, tr in enumerate(res.transitions):
                nxt = None if tr.next_state is None or i in cut else view(tr.next_state)
                one = Transition(view(tr.state), tr.action, tr.reward * self.reward_scale, nxt,
                                 tr.terminated or i in cut,
                                 transition_discount(self.p, tr.steps), self.margin_label(res, i))
                for t in nstep.push(tr.robot, one):
                    self.buffer.add(t)
            for t in nstep.flush():        # truncated episodes leave tails behind
                self.buffer.add(t)
        self._unstored = []

    def margin_label(self, res: EpisodeData, i: int) -> int:
        """The demonstrator's choice in transition i's state for the margin loss: the actor's
        record where it kept one, else read from the stored graph; -1 with the loss off."""
        if self.p.margin_weight == 0:
            return -1
        if res.guides is not None:
            return res.guides[i]
        return self.demonstrator.from_graph(res.transitions[i].state)

    def publish(self) -> None:
        self.published = weights_bytes(self.dqn.q)

    def learn(self) -> None:
        """The updates of the decisions absorbed since the last call: one per train_every
        decisions once learning_starts are in, each at that decision count's learning rate."""
        self.store()
        p, losses, first_row = self.p, [], len(self.log)
        while first_row > 0 and self.log[first_row - 1]["decisions_total"] > self.learned_to:
            first_row -= 1
        for d in range(self.learned_to + 1, self.decisions + 1):
            if d % p.train_every == 0 and d >= max(p.learning_starts, p.batch_size) and \
                    len(self.buffer) >= p.batch_size:
                if p.prioritized:
                    batch, idx, w = self.buffer.sample_weighted(p.batch_size, self.rng,
                                                                self.dqn.per_beta(d))
                else:
                    batch, w = self.buffer.sample(p.batch_size, self.rng), None
                loss, td = self.dqn.update(batch, lr=self.dqn.lr(d), weights=w,
                                           margin_weight=self.dqn.margin_weight(d))
                if p.prioritized:
                    self.buffer.update_priorities(idx, td)
                losses.append(loss)
        self.learned_to = self.decisions
        for row in self.log[first_row:]:
            row.update(updates=self.dqn.updates, lr=self.dqn.lr(self.decisions),
                       loss=float(np.mean(losses)) if losses else float("nan"))

    def state_dict(self) -> dict:
        if self._unstored:
            raise RuntimeError("accepted episodes are not in the replay yet: store() first")
        return {"dqn": self.dqn.state_dict(), "buffer": self.buffer.state_dict(),
                "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                "episode": self.episode, "decisions": self.decisions,
                "learned_to": self.learned_to, "log": [dict(r) for r in self.log],
                "published": self.published}

    def load_state_dict(self, d: dict) -> None:
        self.dqn.load_state_dict(d["dqn"])
        self.buffer.load_state_dict(d["buffer"])
        self.rng.bit_generator.state = d["rng"]
        torch.set_rng_state(d["torch_rng"])
        self.episode, self.decisions, self.learned_to = d["episode"], d["decisions"], \
            d["learned_to"]
        self.log, self.published = [dict(r) for r in d["log"]], d["published"]


def run_rounds(trainer: Trainer, executor, overlap: bool, on_round=None,
               stop_after_rounds: int | None = None) -> Trainer:
    """Train in rounds on `executor` until the decision budget is spent (module docstring).
    `on_round(trainer)` runs after each round's updates (checkpoints, snapshots, progress);
    `stop_after_rounds` ends early (tests simulate a kill)."""
    rounds = 0
    pending = None if trainer.done else executor.submit(collect_episode, trainer.round_tasks())
    while pending is not None:
        trainer.accept(pending.result())
        pending = None
        if overlap:
            trainer.publish()          # before the updates: the next round lags one round
            if not trainer.done:       # and is collected while this one's replay work runs
                pending = executor.submit(collect_episode, trainer.round_tasks())
        trainer.learn()                # stores the accepted transitions, then updates
        if not overlap:
            trainer.publish()
            if not trainer.done:
                pending = executor.submit(collect_episode, trainer.round_tasks())
        rounds += 1
        if on_round is not None:
            on_round(trainer)
        if stop_after_rounds is not None and rounds >= stop_after_rounds:
            break
    return trainer


@dataclasses.dataclass(frozen=True)
class HeldoutTask:
    cfg: Config
    weights: bytes | None    # the greedy policy's weights; None: random frontier
    random_seed: int
    base_seed: int           # of the training-distribution maps
    map_index: int
    episode_seed: int


def heldout_summary(task: HeldoutTask):
    """The summary of one episode of the greedy policy of `task.weights` (None: random frontier)
    on a training-distribution map, paid the paper's reward; None when the simulator could not
    finish it."""
    torch.set_num_threads(1)
    cfg = task.cfg
    policy = RandomFrontier(seed=task.random_seed) if task.weights is None else \
        GreedyPolicy(load_q(net_params(cfg), task.weights))
    env = TeamEnv(training_world(cfg, task.map_index, task.base_seed), cfg.sim)
    try:
        return run_episode(env, policy, seed=task.episode_seed, rp=reward_params(cfg))
    except Exception:   # recorded by the callers as a failed episode (NaN)
        return None


def heldout_episode(task: HeldoutTask) -> float:
    """Mean return over the robots of one episode (an executor task); NaN when the simulator
    failed (the comparisons below leave such an episode's pair out)."""
    s = heldout_summary(task)
    return float("nan") if s is None else float(s.returns.mean())


def heldout_returns(cfg: Config, weights: bytes | None, n_maps: int, n_seeds: int = 1,
                    base_seed: int | None = None, seed_offset: int = 10_000,
                    random_seed: int = 0, executor=None) -> np.ndarray:
    """Mean return per episode of the greedy policy of `weights` (None: random frontier seeded
    with `random_seed`) on training-distribution maps drawn from `base_seed` (default: the
    held-out maps): (n_maps, n_seeds), the same episode seeds for every policy (paired)."""
    base = cfg.train.heldout_base_seed if base_seed is None else base_seed
    tasks = [HeldoutTask(cfg, weights, random_seed, base, k, seed_offset + 100 * k + s)
             for k in range(n_maps) for s in range(n_seeds)]
    run = executor.map if executor is not None else (lambda f, xs: [f(x) for x in xs])
    return np.array(run(heldout_episode, tasks)).reshape(n_maps, n_seeds)


def learning_evidence(cfg: Config, weights: bytes, seed: int, executor=None) -> dict:
    """The greedy policy of `weights` against random frontier on the held-out maps, paired by
    (map, seed), with a bootstrap 95 % interval of the mean difference that resamples maps."""
    n, seeds = cfg.train.heldout_maps, cfg.train.heldout_seeds
    greedy = heldout_returns(cfg, weights, n, seeds, executor=executor)
    rand = heldout_returns(cfg, None, n, seeds, random_seed=seed, executor=executor)
    pairs = greedy - rand                     # NaN where either episode failed
    kept = ~np.isnan(pairs).all(axis=1)
    diff = np.nanmean(pairs[kept], axis=1)
    n = len(diff)
    lo = hi = float(diff.mean())
    if n >= 2 and np.ptp(diff) > 0:
        ci = bootstrap((diff,), np.mean, confidence_level=0.95, n_resamples=10_000,
                       rng=np.random.default_rng(0)).confidence_interval
        lo, hi = float(ci.low), float(ci.high)
    return {
        "heldout_maps": n, "heldout_seeds": seeds,
        "heldout_failed": int(np.isnan(pairs).sum()),
        "heldout_greedy_mean": float(np.nanmean(greedy)),
        "heldout_random_mean": float(np.nanmean(rand)),
        "heldout_diff_mean": float(diff.mean()), "heldout_diff_ci95": [lo, hi],
        "heldout_greedy": greedy.tolist(), "heldout_random": rand.tolist(),
    }
