"""Baseline policies with the learned policy's interface: `choose(obs) -> frontier index`
(`pipeline.sim.observation`).

Every policy chooses among the frontiers the action mask allows (`obs.frontiers.allowed`).
Random draws come from a generator seeded per episode from (policy seed, episode seed), so a
method's choices on a given (map, seed) are reproducible and independent of what ran before.
"""

import numpy as np

from pipeline.mapping.frontiers import EXPLORATION, REVISIT


class RandomFrontier:
    name = "random"

    def __init__(self, seed: int = 0):
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng([self.seed, seed])

    def choose(self, obs) -> int:
        allowed = np.flatnonzero(obs.frontiers.allowed)
        return int(allowed[self.rng.integers(len(allowed))])


def preferred_exploration(allowed: np.ndarray, kind: np.ndarray, score: np.ndarray) -> int:
    """The allowed frontier of lowest `score`, exploration frontiers first: the allowed frontier
    of any type when no exploration frontier is allowed (`allowed`, `kind`: per frontier)."""
    ok = allowed & (kind == EXPLORATION)
    if not ok.any():
        ok = allowed
    return int(np.argmin(np.where(ok, score, np.inf)))


def nearest_in_graph(graph) -> int:
    """`NearestFrontier`'s choice read from an exploration graph alone (its frontier vertices'
    distance feature, kinds and action mask): the demonstrator the learner's margin loss uses."""
    return preferred_exploration(graph.action_mask, graph.frontier_kind,
                                 graph.x[graph.frontier_mask, 0])


def revisit_when_uncertain(allowed: np.ndarray, kind: np.ndarray, distance: np.ndarray,
                           current_trace: float, trace: float, radius: float = 0.0) -> int:
    """The nearest allowed revisiting frontier when the robot's pose covariance trace exceeds
    `trace` and one is allowed (within `radius` m of the robot; 0: at any distance);
    `preferred_exploration` by `distance` otherwise."""
    revisit = allowed & (kind == REVISIT)
    if radius > 0:
        revisit &= distance <= radius
    if current_trace > trace and revisit.any():
        return int(np.argmin(np.where(revisit, distance, np.inf)))
    return preferred_exploration(allowed, kind, distance)


def nearest_exploration(frontiers, xy: np.ndarray) -> int:
    """Index of the nearest allowed exploration frontier (Euclidean, from `xy`)."""
    return preferred_exploration(frontiers.allowed, frontiers.kind,
                                 np.linalg.norm(frontiers.xy - xy[:2], axis=1))


class NearestFrontier:
    """The nearest allowed exploration frontier (Euclidean path length from the estimated pose),
    or the nearest allowed frontier of any type when there is no exploration frontier."""
    name = "nearest"

    def choose(self, obs) -> int:
        return nearest_exploration(obs.frontiers, obs.pose)

    def from_graph(self, graph) -> int:
        """The same choice read from an exploration graph alone (a demonstrator's labels of
        stored states for the learner's margin loss)."""
        return nearest_in_graph(graph)


class NearestRevisit:
    """Nearest frontier that closes loops when lost: the nearest allowed revisiting frontier
    (a spot that observes a known landmark again) while the trace of the robot's pose covariance
    exceeds `trace` (m^2 + rad^2, the exploration graph's current-pose feature) and one lies
    within `radius` m (0: at any distance), the nearest exploration frontier otherwise. A
    demonstrator for the learner (train.dqn.demonstrator) and a baseline of its own."""
    name = "nearest_revisit"

    def __init__(self, trace: float = 0.6, radius: float = 0.0):
        self.trace, self.radius = trace, radius

    def choose(self, obs) -> int:
        return self.from_graph(obs.graph)

    def from_graph(self, graph) -> int:
        """Its choice from an exploration graph alone (frontier distances, kinds, the action mask
        and the current pose's covariance trace): what it labels stored states with."""
        return revisit_when_uncertain(graph.action_mask, graph.frontier_kind,
                                      graph.x[graph.frontier_mask, 0], float(graph.x[0, 1]),
                                      self.trace, self.radius)


class NearestPeriodic:
    """Nearest frontier that closes a loop on a schedule rather than when lost: at every
    `every`-th decision of the team from decision `start` (counted over all robots, as the
    lookahead planner of `pipeline.headroom` counts its lookahead decisions) the deciding robot
    takes the nearest allowed revisiting frontier (Euclidean from its estimated pose), nearest
    frontier's choice at every other decision and when none is allowed. The belief lookahead's
    gain over nearest frontier read as a rule: its departures are mostly that revisit
    (docs/training.md, "What the lookahead knows")."""
    name = "nearest_periodic"

    def __init__(self, every: int = 12, start: int = 3):
        self.every, self.start, self.k = every, start, 0

    def reset(self, seed: int) -> None:
        self.k = 0

    def choose(self, obs) -> int:
        k, self.k = self.k, self.k + 1
        fr = obs.frontiers
        d = np.linalg.norm(fr.xy - obs.pose[:2], axis=1)
        if k >= self.start and (k - self.start) % self.every == 0:
            revisit = fr.allowed & (fr.kind == REVISIT)
            if revisit.any():
                return int(np.argmin(np.where(revisit, d, np.inf)))
        return preferred_exploration(fr.allowed, fr.kind, d)


def task_penalty(xy: np.ndarray, teammate_goals: np.ndarray, radius: float) -> np.ndarray:
    """Task-allocation penalty in [0, 1] of candidate goals (K, 2): 1 on a teammate's goal,
    falling linearly to 0 at `radius` from it (the nearest teammate goal counts)."""
    if len(teammate_goals) == 0:
        return np.zeros(len(xy))
    d = np.linalg.norm(xy[:, None] - teammate_goals[None], axis=-1).min(axis=1)
    return np.clip(1.0 - d / radius, 0.0, 1.0)


class CostUtility:
    """Distance cost plus a task-allocation utility (predecessor's CE: w_d = 1, w_t = 10):
    minimise w_d * distance + w_t * penalty(near a teammate's goal) over exploration frontiers."""
    name = "cost_utility"

    def __init__(self, w_distance: float = 1.0, w_task: float = 10.0, task_radius: float = 15.0):
        self.w_d, self.w_t, self.radius = w_distance, w_task, task_radius

    def choose(self, obs) -> int:
        fr = obs.frontiers
        d = np.linalg.norm(fr.xy - obs.pose[:2], axis=1)
        score = self.w_d * d + self.w_t * task_penalty(fr.xy, obs.teammate_goals, self.radius)
        return preferred_exploration(fr.allowed, fr.kind, score)
