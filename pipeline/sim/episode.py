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

import math
from dataclasses import dataclass, field
import numpy as np

from pipeline.config import SimConfig
from pipeline.mapping.frontiers import FrontierParams, Frontiers, find_frontiers
from pipeline.mapping.graph import GraphInput, build_graph
from pipeline.mapping.slam import (SlamParams, TeamSlam, decode_pose_keys, landmark_key, pose_key,
                                   pose_keys, rmse)
from pipeline.mapping.virtual_map import VirtualMap, VirtualMapParams
from pipeline.sim import apf
from pipeline.sim.comms import CommParams, Comms
from pipeline.sim.reward import explored
from pipeline.noise import NoiseModel
from pipeline.sim.robot import between1, move, odometry, rendezvous, sonar
from pipeline.sim.world import MapSpec

CHECK_EVERY = 10  # steps between SLAM-RMSE checks while no robot needs a decision


@dataclass(frozen=True)
class Broadcast:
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
    """The library-level parameter objects of a SimConfig."""
    deg = np.deg2rad
    sig = noise_model(sim)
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


def mapping_params(sim: SimConfig, world: MapSpec) -> tuple[VirtualMapParams, FrontierParams]:
    m, f = sim.mapping, sim.frontiers
    sig_b, sig_r = noise_model(sim).bearing_range_sigmas()
    vm = VirtualMapParams(size=world.size, cell=m.cell, sensor_range=sim.sonar.max_range,
                          prior_sigma=m.prior_sigma, sigma_range=float(sig_r),
                          sigma_bearing=float(sig_b),
                          landmark_radius=world.landmark_radius, refresh_rtol=m.refresh_rtol)
    fr = FrontierParams(boundary_band=world.boundary_band, landmark_radius=world.landmark_radius,
                        clearance=f.clearance, min_distance=f.min_distance,
                        cluster_cells=f.cluster_cells, max_exploration=f.max_exploration,
                        revisit_distance=f.revisit_distance, max_revisit=f.max_revisit,
                        claim_radius=f.claim_radius)
    return vm, fr


@dataclass
class Observation:
    """The state of one robot's decision: its exploration graph and what the graph was made of."""
    robot: int
    graph: "object"            # torch_geometric.data.Data
    frontiers: Frontiers
    pose: np.ndarray           # (3,) current pose estimate
    pose_cov: np.ndarray       # (3, 3) its marginal covariance (body frame)
    eta: float                 # exploration ratio of the robot's virtual map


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
        self.vm_params, self.frontier_params = mapping_params(sim, world)
        self.keyframe_every = sim.mapping.keyframe_every

    # -- episode control -------------------------------------------------------------------------
    def reset(self, seed: int):
        self.seed = int(seed)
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
        self.landmark_xy = np.full((L, 2), np.nan)  # newest estimate of each mapped landmark
        self.lm_obs = [([], []) for _ in range(n)]   # per robot: (pose indices, landmark ids)
        self.slam = TeamSlam(n, self.sig, self.slam_params, record=self.record_slam)
        ids, z = rendezvous(self.truth[:, 0], np.inf, self.sig, self.rng_rdv[0], observer=0)
        self.slam.initialize(self.truth[0, 0], ids, z)
        for r in range(n):
            self._sense_landmarks(r)
        self.team_map = VirtualMap(self.vm_params)
        self.maps = ([self.team_map] * n if self.comm_params.perfect
                     else [VirtualMap(self.vm_params) for _ in range(n)])
        self.ingested = np.zeros((n, n), int)  # poses of robot s folded into robot r's map
        self.own_seen = np.zeros((n, self.team_map.nx ** 2), bool)  # cells each robot sensed
        self.material_step = 0                 # last step whose update shrank a pose materially
        self._cov_cache: dict[int, np.ndarray] = {}
        self._cov_cache_step = 0
        self.slam.update()
        self._broadcast()
        self._update_maps(prev_trace=None)
        self.terminated = self.truncated = False
        self.why = ""
        self.last_errors = self.errors()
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
            self.slam.add_odometry(r, odometry(pos[r], new, dist, self.sig, self.rng_odom[r]), dist)
            pos[r] = new
            self.distance[r] += dist
        self.t = t = t + 1
        self.truth[:, t] = pos
        for r in range(self.n):
            self._sense_landmarks(r)
        if t % self.cfg.rendezvous.interval == 0:
            for a in range(self.n - 1):
                ids, z = rendezvous(pos, self.cfg.rendezvous.max_range, self.sig,
                                    self.rng_rdv[a], a)
                for b, zb in zip(ids.tolist(), z):
                    if b > a:  # one factor per pair, from the lower-numbered robot
                        self.slam.add_rendezvous(a, b, zb)
        prev_trace = np.einsum("kii->k", self.slam.current_cov)
        self.slam.update()
        self._broadcast()
        self._update_maps(prev_trace)

    def _sense_landmarks(self, r: int) -> None:
        pose = self.truth[r, self.t]
        ids, b, rng_m = sonar(pose, self.world.landmarks, self.cfg.sonar.max_range, self.sig,
                              self.rng_sonar[r])
        if len(ids):
            new = [j for j in ids.tolist() if j not in self.slam.landmarks]
            self.slam.add_landmarks(r, ids, b, rng_m)
            for j in new:  # the initial guess, until a decision-time estimate refines it
                self.landmark_xy[j] = self.slam.pending_point(j)
            self.seen[r, ids] = True
            self.known_lm[r, ids] = True
            pose_idx, lm_ids = self.lm_obs[r]
            pose_idx.extend([self.slam.n_poses[r] - 1] * len(ids))
            lm_ids.extend(ids.tolist())

    def _broadcast(self) -> None:
        payloads = [Broadcast(self.slam.n_poses[r], self.known_lm[r].copy(), self.goals[r].copy())
                    for r in range(self.n)]
        self.comms.step(self.t, self.truth[:, self.t], payloads)
        for r in range(self.n):
            for msg in self.comms.known(r).values():
                self.known_lm[r] |= msg.payload.landmarks

    # -- virtual maps ----------------------------------------------------------------------------
    def _update_maps(self, prev_trace) -> None:
        """Fold this step's poses into the virtual maps (occupancy: every pose; covariance:
        keyframes), and note whether this update shrank some pose's covariance materially."""
        slam, k = self.slam, self.keyframe_every
        trace = np.einsum("kii->k", slam.current_cov)
        if prev_trace is not None and np.any(trace < (1 - self.vm_params.refresh_rtol) * prev_trace):
            self.material_step = self.t
        lm_all = self.landmark_xy[np.isfinite(self.landmark_xy[:, 0])]
        for r in range(self.n):
            i = slam.n_poses[r] - 1
            self.own_seen[r, self.team_map.observe_occupancy(slam.current[r], lm_all)] = True
            if i % k == 0:
                self.team_map.observe_covariance(pose_key(r, i), slam.current[r],
                                                 slam.current_cov[r])
        if self.comm_params.perfect:
            self.ingested[:] = np.array(slam.n_poses)[None, :]
            return
        for r in range(self.n):
            known = self.local_map(r)
            lm_r = self.landmark_xy[known.landmarks & np.isfinite(self.landmark_xy[:, 0])]
            for s in range(self.n):
                lo, hi = self.ingested[r, s], known.n_poses[s]
                for i in range(lo, hi):
                    key = pose_key(s, i)
                    if s == r and i == hi - 1:
                        pose, cov = slam.current[s], slam.current_cov[s]
                    else:
                        p = slam.isam.calculateEstimatePose2(key)
                        pose = np.array([p.x(), p.y(), p.theta()])
                        cov = slam.covariance(key) if i % k == 0 else None
                    self.maps[r].observe_occupancy(pose, lm_r)
                    if i % k == 0:
                        self.maps[r].observe_covariance(key, pose, cov)
                self.ingested[r, s] = max(lo, hi)

    def covariances(self, keys: list[int]) -> np.ndarray:
        """Marginal covariances (k, d, d) of `keys` (all poses or all landmarks), cached between
        material updates: odometry steps and new landmarks leave the marginals of existing
        variables unchanged, and smaller information gains are below the refresh threshold
        (with refresh_rtol = 0 nothing is cached)."""
        if self.material_step > self._cov_cache_step or self.vm_params.refresh_rtol == 0:
            self._cov_cache = {}  # refresh_rtol = 0: every change is material, nothing cached
        self._cov_cache_step = self.t
        cache, slam = self._cov_cache, self.slam
        out = []
        for key in keys:
            c = cache.get(key)
            if c is None:
                c = cache[key] = slam.covariance(key)
            out.append(c)
        return np.array(out)

    def observe(self, r: int) -> Observation:
        """The exploration graph of robot r's decision, from what robot r knows."""
        slam, k = self.slam, self.keyframe_every
        poses, lms = slam.estimate()
        for j, xy in lms.items():
            self.landmark_xy[j] = xy
        local = self.local_map(r)
        # historical poses: keyframes of every robot r knows; a teammate's newest known pose too;
        # r's own newest pose is the current-pose vertex
        rows_of = []
        for s in range(self.n):
            n_known = int(local.n_poses[s])
            rows = np.arange(0, n_known, k)
            if s == r:
                rows = rows[rows != n_known - 1]
            elif n_known and rows[-1] != n_known - 1:
                rows = np.r_[rows, n_known - 1]
            rows_of.append(rows)
        traj_idx = [s for s in range(self.n) if len(rows_of[s])]
        lm_ids = np.flatnonzero(local.landmarks & np.isfinite(self.landmark_xy[:, 0]))
        lm_xy = self.landmark_xy[lm_ids]

        # covariances: the virtual map's observers, the graph's poses, the landmarks
        vm = self.maps[r]
        flat = np.concatenate(poses)
        start = np.cumsum([0] + [len(p) for p in poses])
        obs_robot, obs_index = decode_pose_keys(vm.observers)
        obs_cov = self.covariances(vm.observers)
        vm.refresh(flat[start[obs_robot] + obs_index], obs_cov)
        graph_keys = [pose_keys(s, rows_of[s]) for s in traj_idx]
        traces = [np.einsum("kii->k", self.covariances(ks)) if ks else np.empty(0)
                  for ks in graph_keys]
        lm_cov = self.covariances([landmark_key(j) for j in lm_ids.tolist()])
        fr = find_frontiers(vm, slam.current[r], lm_ids, lm_xy, local.goals,
                            self.frontier_params)

        # pose-landmark edges: each observation linked to the nearest keyframe row kept
        pl = []
        row_lm = np.full(len(local.landmarks), -1)
        row_lm[lm_ids] = np.arange(len(lm_ids))
        for t_i, s in enumerate(traj_idx):
            pidx, lid = (np.asarray(a, int) for a in self.lm_obs[s])
            ok = (pidx < local.n_poses[s]) & (row_lm[lid] >= 0) if len(pidx) else pidx > 0
            if not ok.any():
                continue
            rows = rows_of[s]
            near = np.clip(np.searchsorted(rows, pidx[ok]), 1, len(rows) - 1) if len(rows) > 1 \
                else np.zeros(ok.sum(), int)
            if len(rows) > 1:
                near = np.where(np.abs(rows[near - 1] - pidx[ok]) <= np.abs(rows[near] - pidx[ok]),
                                near - 1, near)
            pairs = np.unique(np.column_stack([near, row_lm[lid[ok]]]), axis=0)
            pl.append(np.column_stack([np.full(len(pairs), t_i), pairs]))
        gi = GraphInput(
            current=slam.current[r], current_trace=float(np.trace(slam.current_cov[r])),
            trajectories=[poses[s][rows_of[s], :2] for s in traj_idx], traces=traces,
            own=traj_idx.index(r) if r in traj_idx else -1,
            landmark_ids=lm_ids, landmark_xy=lm_xy,
            landmark_trace=np.einsum("kii->k", lm_cov) if len(lm_ids) else np.empty(0),
            pose_landmark=np.concatenate(pl) if pl else np.empty((0, 3), int), frontiers=fr)
        return Observation(robot=r, graph=build_graph(gi), frontiers=fr,
                           pose=slam.current[r].copy(), pose_cov=slam.current_cov[r].copy(),
                           eta=vm.exploration_ratio())

    def exploration_ratio(self) -> float:
        """The team's exploration ratio (all robots' poses on one map)."""
        return self.team_map.exploration_ratio()

    def explored_area(self, r: int) -> float:
        """Area robot r has sensed itself, m^2 (the paper's s_t)."""
        return float(self.own_seen[r].sum()) * self.vm_params.cell ** 2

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
        elif explored(self.exploration_ratio(), self.cfg.episode.eta_min):
            self.terminated, self.why = True, "explored"

    def _info(self, events: dict) -> dict:
        return {"t": self.t, "events": events, "why": self.why, "distance": self.distance.copy()}
