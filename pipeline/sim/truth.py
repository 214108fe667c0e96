"""The true world of one episode: where the robots really are, how far they have driven, and what
their sensors measure. Nothing here reads an estimate except the steering command it is given.

Each robot has its own generator per sensor (odometry, sonar, rendezvous), drawn in a fixed
pattern every step (`pipeline.sim.robot`), so the noise robot r meets at step t does not depend on
what the team did before: methods compared on one (map, seed) see the same noise.
"""

import math

import numpy as np

from pipeline.geometry import between1
from pipeline.noise import NoiseModel
from pipeline.sim import apf
from pipeline.sim.robot import move, odometry, rendezvous, sonar
from pipeline.sim.world import MapSpec


class TrueWorld:
    """Ground-truth poses (n, max_steps + 1, 3), distances driven (n,) and the sensors' draws."""

    def __init__(self, world: MapSpec, n: int, noise: NoiseModel, planner: apf.ApfParams,
                 sonar_range: float, max_steps: int, streams: list[np.random.SeedSequence]):
        """`streams`: 3 n seed sequences, per robot for odometry, sonar and rendezvous."""
        self.world, self.n, self.noise, self.planner = world, n, noise, planner
        self.sonar_range = sonar_range
        self.renoise(streams)
        self.t = 0
        self.truth = np.zeros((n, max_steps + 1, 3))
        self.truth[:, 0] = world.starts[:n]
        self.distance = np.zeros(n)

    def renoise(self, streams: list[np.random.SeedSequence]) -> None:
        """Draw the sensors' noise from here on from `streams`, 3 n seed sequences (per robot for
        odometry, sonar and rendezvous): at the start, the episode's own; later, another future
        of noise in the same world and state (`TeamEnv.renoise`)."""
        n = self.n
        self.rng_odom = [np.random.default_rng(s) for s in streams[0:n]]
        self.rng_sonar = [np.random.default_rng(s) for s in streams[n:2 * n]]
        self.rng_rdv = [np.random.default_rng(s) for s in streams[2 * n:3 * n]]

    @property
    def poses(self) -> np.ndarray:
        """(n, 3) the robots' true poses now."""
        return self.truth[:, self.t]

    def drive(self, estimates: np.ndarray, goals: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """One team step, robot by robot: each steers from its estimated pose toward its goal as
        it believes the goal lies, the command executed by the true robot among the true
        obstacles (and the teammates already moved this step). Returns each robot's
        (odometry measurement, commanded distance)."""
        w, t = self.world, self.t
        pos = self.truth[:, t].copy()
        out = []
        for r in range(self.n):
            est, g, p = estimates[r], goals[r], pos[r]
            rel = between1(est, (g[0], g[1], est[2]))
            c, s = math.cos(p[2]), math.sin(p[2])
            goal_true = np.array([p[0] + c * rel[0] - s * rel[1], p[1] + s * rel[0] + c * rel[1]])
            others = np.delete(pos[:, :2], r, axis=0)
            turn, dist = apf.plan(pos[r], goal_true, w.landmarks, w.landmark_radius, w.size,
                                  others, self.planner)
            new = move(pos[r], turn, dist)
            out.append((odometry(pos[r], new, dist, self.noise, self.rng_odom[r]), dist))
            pos[r] = new
            self.distance[r] += dist
        self.t = t + 1
        self.truth[:, self.t] = pos
        return out

    def sonar(self, r: int):
        """Robot r's bearing-range measurements now: (landmark ids, bearings, ranges)."""
        return sonar(self.truth[r, self.t], self.world.landmarks, self.sonar_range, self.noise,
                     self.rng_sonar[r])

    def rendezvous(self, observer: int, max_range: float):
        """Relative poses of the teammates within `max_range` of `observer`: (ids, (k, 3))."""
        return rendezvous(self.truth[:, self.t], max_range, self.noise, self.rng_rdv[observer],
                          observer)
