"""Baseline policies with the learned policy's interface: `choose(obs, env) -> frontier index`.

Random draws come from a generator seeded per episode from (policy seed, episode seed), so a
method's choices on a given (map, seed) are reproducible and independent of what ran before.
"""

import numpy as np

from pipeline.mapping.frontiers import EXPLORATION


class RandomFrontier:
    name = "random"

    def __init__(self, seed: int = 0):
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, env) -> None:
        self.rng = np.random.default_rng([self.seed, env.seed])

    def choose(self, obs, env) -> int:
        allowed = np.flatnonzero(obs.graph.action_mask.numpy())
        return int(allowed[self.rng.integers(len(allowed))])


class NearestFrontier:
    """The nearest exploration frontier (Euclidean path length from the estimated pose), or the
    nearest frontier of any type when there is no exploration frontier."""
    name = "nearest"

    def choose(self, obs, env) -> int:
        fr = obs.frontiers
        d = np.linalg.norm(fr.xy - obs.pose[:2], axis=1)
        d = np.where(fr.kind == EXPLORATION, d, d + 1e6) if (fr.kind == EXPLORATION).any() else d
        return int(np.argmin(d))
