"""The episode runner: a team of robots on one map, with SLAM and communication.

Gymnasium-like shape, at the level of goal decisions:

    env = TeamEnv(map_spec, sim_config)
    ready, info = env.reset(seed=7)                 # every robot needs a goal
    while True:
        ready, terminated, truncated, info = env.step({r: goal_xy for r in ready})
        if terminated or truncated: break

`step` advances the whole team one step at a time until some robot reaches its goal or is stuck,
or the episode ends, and returns the robots that now need a decision. The episode is *terminated*
when the SLAM RMSE of some robot's local map exceeds sigma_max, or the team's exploration ratio
reaches eta_min (both checked at every event and every `CHECK_EVERY` steps), and *truncated* when
the robots have moved `max_steps` steps. `observe(r)` gives robot r's decision state: its
exploration graph (`pipeline.mapping.graph`), built from what robot r knows.

How a robot moves: it believes it is at its SLAM estimate, so it steers toward its goal from its
estimated pose; the command is executed by the true robot among the true obstacles (the APF's
repulsion is local and sensed). A goal counts as reached when the *estimated* position is within
the goal radius. Distances travelled are measured on the ground truth.
"""

import dataclasses
import math

import numpy as np

from pipeline.config import SimConfig, params_from
from pipeline.mapping.frontiers import FrontierParams
from pipeline.mapping.slam import SlamParams
from pipeline.mapping.virtual_map import VirtualMapParams
from pipeline.noise import NoiseModel
from pipeline.sim import apf
from pipeline.sim.comms import CommParams
from pipeline.sim.errors import errors
from pipeline.sim.knowledge import LocalMap, TeamKnowledge
from pipeline.sim.observation import Observation
from pipeline.sim.reward import explored
from pipeline.sim.truth import TrueWorld
from pipeline.sim.world import MapSpec

CHECK_EVERY = 10  # steps between SLAM-RMSE checks while no robot needs a decision


def noise_model(sim: SimConfig) -> NoiseModel:
    """The sensors' noise model of a SimConfig (`pipeline.noise`)."""
    n, o, so, rv = sim.noise, sim.odometry, sim.sonar, sim.rendezvous
    deg = np.deg2rad
    return NoiseModel(per_bound=n.per_bound, clip=n.clip, isotropic=n.translation == "isotropic",
                      floor_xy=n.floor_xy, accel_bound=o.accel_bound,
                      accel_fraction=o.accel_fraction, gyro_bound=float(deg(o.gyro_bound_deg)),
                      range_bound=so.range_bound, bearing_bound=float(deg(so.bearing_bound_deg)),
                      rdv_xy_bound=rv.xy_bound, rdv_theta_bound=float(deg(rv.theta_bound_deg)))


def sim_params(sim: SimConfig):
    """The library-level parameter objects of a SimConfig: noise, SLAM, APF, communication."""
    sl = sim.slam
    slam = params_from(SlamParams, sl, prior_xy=sl.prior_sigma_xy, prior_theta=sl.prior_sigma_theta)
    planner = params_from(apf.ApfParams, sim.apf, max_turn=np.deg2rad(sim.motion.max_turn_deg),
                          step_length=sim.motion.step_length)
    comms = params_from(CommParams, sim.comms, range_m=sim.comms.range)
    return noise_model(sim), slam, planner, comms


def mapping_params(sim: SimConfig, world: MapSpec) -> tuple[VirtualMapParams, FrontierParams]:
    """The virtual map's and the frontiers' parameters on map `world`."""
    sig_b, sig_r = noise_model(sim).bearing_range_sigmas()
    vm = params_from(VirtualMapParams, sim.mapping, size=world.size,
                     sensor_range=sim.sonar.max_range, sigma_range=float(sig_r),
                     sigma_bearing=float(sig_b), landmark_radius=world.landmark_radius)
    fr = params_from(FrontierParams, sim.frontiers, boundary_band=world.boundary_band,
                     landmark_radius=world.landmark_radius)
    return vm, fr


class TeamEnv:
    def __init__(self, world: MapSpec, sim: SimConfig, team_size: int | None = None,
                 record_slam: bool = False, time_maps: bool = False, estimation: str = "auto"):
        self.world = world
        self.cfg = sim
        self.n = team_size or sim.team_size
        if self.n > len(world.starts):
            raise ValueError(f"team of {self.n} but map {world.index} stores "
                             f"{len(world.starts)} starts")
        self.noise, self.slam_params, self.apf, self.comm_params = sim_params(sim)
        # "auto": a SLAM estimator per robot under imperfect communication, one joint graph
        # otherwise (`pipeline.sim.knowledge`); "joint" / "per_robot" force one or the other
        self.record_slam, self.time_maps, self.estimation = record_slam, time_maps, estimation
        self.vm_params, self.frontier_params = mapping_params(sim, world)

    # -- episode control -------------------------------------------------------------------------
    def reset(self, seed: int):
        self.seed = int(seed)
        n, sim = self.n, self.cfg
        streams = np.random.SeedSequence([int(seed), 0x5EED]).spawn(3 * n + 1)
        self.true_world = TrueWorld(self.world, n, self.noise, self.apf, sim.sonar.max_range,
                                    sim.episode.max_steps, streams[:3 * n])
        self.knowledge = TeamKnowledge(
            n, len(self.world.landmarks), self.noise, self.slam_params, self.comm_params,
            np.random.default_rng(streams[3 * n]), self.vm_params, self.frontier_params,
            sim.mapping.keyframe_every, sim.sonar.max_range, sim.motion.step_length,
            record_slam=self.record_slam, time_maps=self.time_maps, estimation=self.estimation)
        self.monitors = [apf.ProgressMonitor(sim.apf.stuck_steps, sim.apf.progress_min)
                         for _ in range(n)]
        tw, kn = self.true_world, self.knowledge
        kn.start(tw.poses[0], *tw.rendezvous(0, np.inf))
        for r in range(n):
            kn.add_landmarks(r, *tw.sonar(r))
        kn.update(0, tw.poses)
        self.terminated = self.truncated = False
        self.why = ""
        self.last_errors = self.errors()
        ready = list(range(n))
        return ready, self._info({r: "start" for r in ready})

    def renoise(self, *key: int) -> None:
        """From now on, draw every sensor's noise and every message drop from streams of
        (episode seed, `key`) instead of the episode's own: the state so far is kept, the future
        noise is another one. Lookahead rollouts use it (`pipeline.headroom`)."""
        streams = np.random.SeedSequence([self.seed, 0x5EED, 1, *map(int, key)]).spawn(
            3 * self.n + 1)
        self.true_world.renoise(streams[:3 * self.n])
        self.knowledge.comms.rng = np.random.default_rng(streams[3 * self.n])

    @property
    def t(self) -> int:
        """Simulation steps so far."""
        return self.true_world.t

    @property
    def distance(self) -> np.ndarray:
        """(n,) metres each robot has driven (ground truth)."""
        return self.true_world.distance

    @property
    def goals(self) -> np.ndarray:
        """(n, 2) each robot's current goal, NaN when it needs one."""
        return self.knowledge.goals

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

    def _advance(self) -> None:
        """One team step: drive, sense, rendezvous, solve, communicate, map."""
        tw, kn = self.true_world, self.knowledge
        for r, (z, dist) in enumerate(tw.drive(kn.believed_poses(), self.goals)):
            kn.add_odometry(r, z, dist)
        for r in range(self.n):
            kn.add_landmarks(r, *tw.sonar(r))
        if tw.t % self.cfg.rendezvous.interval == 0:
            for a in range(self.n - 1):
                ids, z = tw.rendezvous(a, self.cfg.rendezvous.max_range)
                for b, zb in zip(ids.tolist(), z):
                    if b > a:  # one factor per pair, from the lower-numbered robot
                        kn.add_rendezvous(a, b, zb)
        kn.update(tw.t, tw.poses)

    def _goal_distance(self, r: int) -> float:
        c, g = self.knowledge.believed_poses()[r], self.goals[r]
        return math.hypot(c[0] - g[0], c[1] - g[1])

    def _check_end(self) -> None:
        self.last_errors = self.errors()
        if (self.last_errors["sigma"] > self.cfg.episode.sigma_max).any():
            self.terminated, self.why = True, "sigma_max"
        elif explored(self.exploration_ratio(), self.cfg.episode.eta_min):
            self.terminated, self.why = True, "explored"

    def _info(self, events: dict) -> dict:
        return {"t": self.t, "events": events, "why": self.why, "distance": self.distance.copy()}

    # -- what the robots know, and how wrong it is -------------------------------------------
    def observe(self, r: int) -> Observation:
        """Robot r's observation at a decision (`pipeline.sim.observation`), its graph's
        `progress` the episode's clock (t / max_steps, which every robot can count) and the
        robot's own exploration ratio."""
        obs = self.knowledge.observe(r)
        progress = np.array([self.t / self.cfg.episode.max_steps, obs.eta])
        return dataclasses.replace(obs, graph=dataclasses.replace(obs.graph, progress=progress))

    def local_map(self, r: int) -> LocalMap:
        return self.knowledge.local_map(r)

    def exploration_ratio(self) -> float:
        """The team's exploration ratio (all robots' poses on one map)."""
        return self.knowledge.exploration_ratio()

    def explored_area(self, r: int) -> float:
        """Area robot r has sensed itself, m^2 (the paper's s_t)."""
        return self.knowledge.explored_area(r)

    def errors(self) -> dict:
        """Errors of the current SLAM solution against ground truth (`pipeline.sim.errors`)."""
        return errors(self.knowledge, self.true_world)
