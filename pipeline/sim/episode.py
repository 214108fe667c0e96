"""The episode runner: a team of robots on one map, with SLAM and communication.

Gymnasium-like shape, at the level of goal decisions:

    env = TeamEnv(map_spec, sim_config)
    ready, info = env.reset(seed=7)                 # every robot needs a goal
    while True:
        ready, terminated, truncated, info = env.step({r: goal_xy for r in ready})
        if terminated or truncated: break

`step` advances the whole team one step at a time until some robot reaches its goal or is stuck,
or the episode ends, and returns the robots that now need a decision. The episode is *terminated*
when the SLAM RMSE of some robot's local map exceeds sigma_max (checked at every event and every
`CHECK_EVERY` steps) or when the `done` hook says so (the exploration-ratio end, which the virtual
map supplies), and *truncated* when the robots have moved `max_steps` steps.

How a robot moves: it believes it is at its SLAM estimate, so it steers toward its goal from its
estimated pose; the command is executed by the true robot among the true obstacles (the APF's
repulsion is local and sensed). A goal counts as reached when the *estimated* position is within
the goal radius. Distances travelled are measured on the ground truth.
"""

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pipeline.config import SimConfig
from pipeline.mapping.slam import SlamParams, TeamSlam, rmse
from pipeline.sim import apf
from pipeline.sim.comms import CommParams, Comms
from pipeline.sim.robot import NoiseSigmas, between1, move, odometry, rendezvous, sonar
from pipeline.sim.world import MapSpec

CHECK_EVERY = 10  # steps between SLAM-RMSE checks while no robot needs a decision


@dataclass(frozen=True)
class Snapshot:
    """What a robot broadcasts each step: how much of its trajectory and which landmarks it knows,
    and its current goal. Positions are read from the SLAM estimate when used."""
    n_poses: int
    landmarks: np.ndarray   # (L,) bool: landmarks this robot knows (own or relayed)
    goal: np.ndarray        # (2,), NaN when it has none


@dataclass
class LocalMap:
    """What one robot knows: how many poses of each robot, and which landmarks."""
    n_poses: np.ndarray     # (n,) poses known per robot (its own: all of them)
    landmarks: np.ndarray   # (L,) bool
    goals: dict[int, np.ndarray] = field(default_factory=dict)  # teammates' goals it heard of


def sim_params(sim: SimConfig):
    """The library-level parameter objects of a SimConfig."""
    deg = np.deg2rad
    sig = NoiseSigmas(odom_xy=sim.odometry.sigma_xy, odom_theta=deg(sim.odometry.sigma_theta_deg),
                      sonar_range=sim.sonar.sigma_range,
                      sonar_bearing=deg(sim.sonar.sigma_bearing_deg),
                      rdv_xy=sim.rendezvous.sigma_xy, rdv_theta=deg(sim.rendezvous.sigma_theta_deg))
    slam = SlamParams(prior_xy=sim.slam.prior_sigma_xy, prior_theta=sim.slam.prior_sigma_theta,
                      relinearize_threshold=sim.slam.relinearize_threshold,
                      relinearize_skip=sim.slam.relinearize_skip,
                      factorization=sim.slam.factorization)
    a = sim.apf
    planner = apf.ApfParams(attraction=a.attraction, repulsion=a.repulsion, influence=a.influence,
                            wall_influence=a.wall_influence, robot_influence=a.robot_influence,
                            safety_margin=a.safety_margin, robot_clearance=a.robot_clearance,
                            candidates=a.candidates, max_turn=deg(sim.motion.max_turn_deg),
                            step_length=sim.motion.step_length)
    comms = CommParams(range_m=sim.comms.range, drop=sim.comms.drop, delay=sim.comms.delay)
    return sig, slam, planner, comms


class TeamEnv:
    def __init__(self, world: MapSpec, sim: SimConfig, team_size: int | None = None,
                 record_slam: bool = False):
        self.world = world
        self.cfg = sim
        self.n = team_size or sim.team_size
        if self.n > len(world.starts):
            raise ValueError(f"team of {self.n} but map {world.index} stores "
                             f"{len(world.starts)} starts")
        self.sig, self.slam_params, self.apf, self.comm_params = sim_params(sim)
        self.record_slam = record_slam
        self.done_hook: Callable[["TeamEnv"], bool] | None = None
        self.step_hook: Callable[["TeamEnv"], None] | None = None

    # -- episode control -------------------------------------------------------------------------
    def reset(self, seed: int):
        n, world = self.n, self.world
        L = len(world.landmarks)
        T = self.cfg.episode.max_steps
        streams = np.random.SeedSequence([int(seed), 0x5EED]).spawn(3 * n + 1)
        self.rng_odom = [np.random.default_rng(s) for s in streams[0:n]]
        self.rng_sonar = [np.random.default_rng(s) for s in streams[n:2 * n]]
        self.rng_rdv = [np.random.default_rng(s) for s in streams[2 * n:3 * n]]
        self.comms = Comms(n, self.comm_params, np.random.default_rng(streams[3 * n]))
        self.t = 0
        self.truth = np.zeros((n, T + 1, 3))
        self.truth[:, 0] = world.starts[:n]
        self.distance = np.zeros(n)
        self.goals = np.full((n, 2), np.nan)
        self.monitors = [apf.ProgressMonitor(self.cfg.apf.stuck_steps, self.cfg.apf.progress_min)
                         for _ in range(n)]
        self.seen = np.zeros((n, L), bool)     # landmarks each robot observed itself
        self.known_lm = np.zeros((n, L), bool)  # own + relayed by teammates
        self.slam = TeamSlam(n, self.sig, self.slam_params, record=self.record_slam)
        ids, z = rendezvous(self.truth[:, 0], np.inf, self.sig, self.rng_rdv[0], observer=0)
        self.slam.initialize(self.truth[0, 0], ids, z)
        for r in range(n):
            self._sense_landmarks(r)
        self.slam.update()
        self._broadcast()
        self.terminated = self.truncated = False
        self.why = ""
        ready = list(range(n))
        return ready, self._info({r: "start" for r in ready})

    def step(self, goals: dict[int, np.ndarray]):
        if self.terminated or self.truncated:
            raise RuntimeError("step() after the episode ended; call reset()")
        for r, g in goals.items():
            self.goals[r] = np.asarray(g, float)[:2]
            self.monitors[r].reset(self._goal_distance(r))
        if np.isnan(self.goals).any():
            missing = np.flatnonzero(np.isnan(self.goals[:, 0])).tolist()
            raise ValueError(f"robots {missing} have no goal")
        T = self.cfg.episode.max_steps
        radius = self.cfg.apf.goal_radius
        while True:
            self._advance()
            events = {}
            for r in range(self.n):
                d = self._goal_distance(r)
                if d <= radius:
                    events[r] = "reached"
                elif self.monitors[r].update(d):
                    events[r] = "stuck"
            if self.step_hook is not None:
                self.step_hook(self)
            if self.t >= T:
                self.truncated, self.why = True, "max_steps"
            if events or self.truncated or self.t % CHECK_EVERY == 0:
                self._check_end()
            if events or self.terminated or self.truncated:
                break
        for r in events:
            self.goals[r] = np.nan
        ready = sorted(events) if not (self.terminated or self.truncated) else list(range(self.n))
        return ready, self.terminated, self.truncated, self._info(events)

    # -- one team step ---------------------------------------------------------------------------
    def _advance(self) -> None:
        w, t = self.world, self.t
        pos = self.truth[:, t].copy()
        for r in range(self.n):
            # steer from the estimated pose: the goal as the robot believes it lies, executed by
            # the true robot among the true obstacles
            est, g, p = self.slam.current[r], self.goals[r], pos[r]
            rel = between1(est, (g[0], g[1], est[2]))
            c, s = math.cos(p[2]), math.sin(p[2])
            goal_true = np.array([p[0] + c * rel[0] - s * rel[1], p[1] + s * rel[0] + c * rel[1]])
            others = np.delete(pos[:, :2], r, axis=0)
            turn, dist = apf.plan(pos[r], goal_true, w.landmarks, w.landmark_radius, w.size,
                                  others, self.apf)
            new = move(pos[r], turn, dist)
            self.slam.add_odometry(r, odometry(pos[r], new, self.sig, self.rng_odom[r]))
            pos[r] = new
            self.distance[r] += dist
        self.t = t = t + 1
        self.truth[:, t] = pos
        for r in range(self.n):
            self._sense_landmarks(r)
        every = self.cfg.rendezvous.interval
        for a in range(self.n):
            ids, z = rendezvous(pos, self.cfg.rendezvous.max_range, self.sig, self.rng_rdv[a], a)
            if t % every == 0:
                for b, zb in zip(ids.tolist(), z):
                    if b > a:  # one factor per pair
                        self.slam.add_rendezvous(a, b, zb)
        self.slam.update()
        self._broadcast()

    def _sense_landmarks(self, r: int) -> None:
        pose = self.truth[r, self.t]
        ids, b, rng_m = sonar(pose, self.world.landmarks, self.cfg.sonar.max_range, self.sig,
                              self.rng_sonar[r])
        if len(ids):
            self.slam.add_landmarks(r, ids, b, rng_m)
            self.seen[r, ids] = True
            self.known_lm[r, ids] = True

    def _broadcast(self) -> None:
        payloads = [Snapshot(self.slam.n_poses[r], self.known_lm[r].copy(), self.goals[r].copy())
                    for r in range(self.n)]
        self.comms.step(self.t, self.truth[:, self.t], payloads)
        for r in range(self.n):
            for msg in self.comms.known(r).values():
                self.known_lm[r] |= msg.payload.landmarks

    def _goal_distance(self, r: int) -> float:
        c, g = self.slam.current[r], self.goals[r]
        return math.hypot(c[0] - g[0], c[1] - g[1])

    # -- knowledge and errors --------------------------------------------------------------------
    def local_map(self, r: int) -> LocalMap:
        n_poses = np.zeros(self.n, int)
        n_poses[r] = self.slam.n_poses[r]
        goals = {}
        for s, msg in self.comms.known(r).items():
            n_poses[s] = msg.payload.n_poses
            goals[s] = msg.payload.goal
        return LocalMap(n_poses=n_poses, landmarks=self.known_lm[r].copy(), goals=goals)

    def errors(self) -> dict:
        """Errors of the current SLAM solution against ground truth."""
        poses, lms = self.slam.estimate()
        truth_poses = [self.truth[r, :self.slam.n_poses[r]] for r in range(self.n)]
        ids = np.array(sorted(lms), int)
        est_lm = np.array([lms[j] for j in ids]).reshape(-1, 2)
        true_lm = self.world.landmarks[ids] if len(ids) else np.empty((0, 2))
        sigma = np.zeros(self.n)
        for r in range(self.n):
            local = self.local_map(r)
            e = [poses[s][:k] - truth_poses[s][:k] for s, k in enumerate(local.n_poses) if k]
            mask = local.landmarks[ids] if len(ids) else np.zeros(0, bool)
            e.append(np.column_stack([est_lm[mask] - true_lm[mask], np.zeros(mask.sum())]))
            e = np.concatenate(e)
            sigma[r] = float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1))))
        cur_err = np.array([poses[r][-1] - truth_poses[r][-1] for r in range(self.n)])
        cur_err[:, 2] = (cur_err[:, 2] + np.pi) % (2 * np.pi) - np.pi
        return {
            "rmse_pose": rmse(np.concatenate(poses), np.concatenate(truth_poses)),
            "rmse_landmark": rmse(est_lm, true_lm),
            "sigma": sigma,                  # per robot: RMSE of its local map (poses + landmarks)
            "current_error": cur_err,        # per robot (ex, ey, etheta) of its newest pose
            "current_cov": self.slam.current_cov.copy(),
        }

    def _check_end(self) -> None:
        self.last_errors = self.errors()
        if (self.last_errors["sigma"] > self.cfg.episode.sigma_max).any():
            self.terminated, self.why = True, "sigma_max"
        elif self.done_hook is not None and self.done_hook(self):
            self.terminated, self.why = True, "explored"

    def _info(self, events: dict) -> dict:
        return {"t": self.t, "events": events, "why": self.why, "distance": self.distance.copy()}
