"""What the team knows: the SLAM solution, what each robot has heard from its teammates, the
landmarks each robot knows and each robot's virtual map; and, from those, a robot's observation
at a decision (`observe`). Nothing here reads the ground truth, except that the comm model's
range check is handed the true positions.

With perfect communication the SLAM is one joint iSAM2 over every robot's factors and the whole
team shares one virtual map. Otherwise each robot has its own estimator
(`pipeline.sim.estimators`): its own measurements and the ones its teammates' messages brought
it, and its estimates, covariances, virtual map, frontiers and graph come from that estimator
alone. (`estimation="joint"` keeps one joint graph under imperfect communication too, "what r
knows" being a mask over it: the optimistic model, kept for comparison and the benchmark;
`estimation="per_robot"` uses per-robot estimators even with perfect communication, for tests.)
"""

import time
from dataclasses import dataclass, field

import numpy as np

from pipeline.mapping.frontiers import FrontierParams, find_frontiers, finite_goals
from pipeline.mapping.graph import GraphInput, build_graph
from pipeline.mapping.slam import (SlamParams, TeamSlam, decode_pose_keys, landmark_key, pose_key,
                                   pose_keys)
from pipeline.mapping.virtual_map import VirtualMap, VirtualMapParams, VirtualMapView
from pipeline.noise import NoiseModel
from pipeline.sim.comms import CommParams, Comms
from pipeline.sim.estimators import RobotEstimators
from pipeline.sim.observation import Observation, expected_map_rmse


@dataclass(frozen=True)
class Broadcast:
    """What a robot broadcasts each step: how much of its trajectory and which landmarks it knows,
    and its current goal. Positions are read from the SLAM estimate when used."""
    n_poses: int
    landmarks: np.ndarray   # (L,) bool: landmarks this robot knows (own or relayed)
    goal: np.ndarray        # (2,), NaN when it has none
    n_records: int = 0      # its measurement log's length (per-robot estimation)


@dataclass
class LocalMap:
    """What one robot knows: how many poses of each robot, and which landmarks."""
    n_poses: np.ndarray     # (n,) poses known per robot (its own: all of them)
    landmarks: np.ndarray   # (L,) bool
    goals: dict[int, np.ndarray] = field(default_factory=dict)  # teammates' goals it heard of


class TeamKnowledge:
    def __init__(self, n: int, n_landmarks: int, noise: NoiseModel, slam: SlamParams,
                 comms: CommParams, comm_rng: np.random.Generator, vm: VirtualMapParams,
                 frontiers: FrontierParams, keyframe_every: int, sensor_range: float,
                 step_length: float, record_slam: bool = False, time_maps: bool = False,
                 estimation: str = "auto"):
        if estimation not in ("auto", "joint", "per_robot"):
            raise ValueError(f"estimation must be auto, joint or per_robot, got {estimation!r}")
        self.n, self.noise, self.comm_params = n, noise, comms
        # one estimator per robot when communication is imperfect ("auto"), or always / never
        self.per_robot = estimation == "per_robot" or (estimation == "auto" and not comms.perfect)
        self.vm_params, self.frontier_params = vm, frontiers
        self.keyframe_every = keyframe_every
        self.sensor_range, self.step_length = sensor_range, step_length
        self.comms = Comms(n, comms, comm_rng)
        self.slam = None if self.per_robot else TeamSlam(n, noise, slam, record=record_slam)
        self.estimators = RobotEstimators(n, noise, slam) if self.per_robot else None
        self.t = 0
        self.goals = np.full((n, 2), np.nan)
        self.seen = np.zeros((n, n_landmarks), bool)      # landmarks each robot observed itself
        self.known_lm = np.zeros((n, n_landmarks), bool)  # own + relayed by teammates
        # each robot's newest estimate of each landmark (one shared array with the joint graph)
        self.landmark_xy = [np.full((n_landmarks, 2), np.nan)
                            for _ in range(n if self.per_robot else 1)]
        if not self.per_robot:
            self.landmark_xy *= n
        # per robot, its landmark observations in order: (pose indices, landmark ids)
        self.lm_obs = [(np.empty(0, int), np.empty(0, int)) for _ in range(n)]
        self.team_map = VirtualMap(vm)
        self.maps = ([self.team_map] * n if comms.perfect
                     else [VirtualMap(vm) for _ in range(n)])
        self.ingested = np.zeros((n, n), int)  # poses of robot s folded into robot r's map
        self.own_seen = np.zeros((n, self.team_map.nx ** 2), bool)  # cells each robot sensed
        # per estimator: the last step whose update shrank a pose materially, and the cached
        # marginal covariances (one of each for the joint graph)
        k = n if self.per_robot else 1
        self.material_step = [0] * k
        self._cov_cache: list[dict[int, np.ndarray]] = [{} for _ in range(k)]
        self._cov_cache_step = [0] * k
        # seconds of each virtual-map update, when asked for (the benchmark)
        self.map_seconds: list[float] | None = [] if time_maps else None

    # -- measurements in -------------------------------------------------------------------------
    def start(self, start0: np.ndarray, observed: np.ndarray, z: np.ndarray) -> None:
        """Robot 0's prior and its first rendezvous observations (`TeamSlam.initialize`), known
        to every robot."""
        (self.estimators or self.slam).initialize(start0, observed, z)

    def add_odometry(self, r: int, z: np.ndarray, distance: float) -> None:
        (self.estimators or self.slam).add_odometry(r, z, distance)

    def add_rendezvous(self, a: int, b: int, z: np.ndarray) -> None:
        (self.estimators or self.slam).add_rendezvous(a, b, z)

    def add_landmarks(self, r: int, ids: np.ndarray, bearings: np.ndarray,
                      ranges: np.ndarray) -> None:
        if not len(ids):
            return
        if self.per_robot:   # its estimator takes them in at the update
            self.estimators.add_landmarks(r, ids, bearings, ranges)
            pose = self.estimators.newest_pose(r)
        else:
            new = [j for j in ids.tolist() if j not in self.slam.landmarks]
            self.slam.add_landmarks(r, ids, bearings, ranges)
            for j in new:  # the initial guess, until a decision-time estimate refines it
                self.landmark_xy[r][j] = self.slam.pending_point(j)
            self.known_lm[r, ids] = True
            pose = self.slam.n_poses[r] - 1
        self.seen[r, ids] = True
        pose_idx, lm_ids = self.lm_obs[r]
        self.lm_obs[r] = (np.concatenate([pose_idx, np.full(len(ids), pose)]),
                          np.concatenate([lm_ids, np.asarray(ids, int)]))

    def update(self, t: int, positions: np.ndarray) -> None:
        """Close team step t: solve, exchange this step's messages (`positions`: the true ones,
        for the range check), fold the new poses into the virtual maps. With per-robot
        estimators the messages come first: each robot solves with what has reached it."""
        self.t = t
        if self.per_robot:
            prev_trace = None if self.estimators.t == 0 else \
                np.einsum("kii->k", self.believed_covariances())
            self._broadcast(positions)
            heard = [{s: m.payload.n_records for s, m in self.comms.known(r).items()}
                     for r in range(self.n)]
            for r, new in enumerate(self.estimators.update(t, heard)):
                for j, xy in new.items():  # the initial guess, until r's estimate refines it
                    self.landmark_xy[r][j] = xy
                self.known_lm[r, list(self.estimators.slams[r].landmarks)] = True
        else:
            prev_trace = None if self.slam.version == 0 else \
                np.einsum("kii->k", self.slam.current_cov)
            self.slam.update()
            self._broadcast(positions)
        t0 = time.perf_counter()
        self._update_maps(prev_trace)
        if self.map_seconds is not None:
            self.map_seconds.append(time.perf_counter() - t0)

    def _broadcast(self, positions: np.ndarray) -> None:
        est = self.estimators
        payloads = [Broadcast(self.n_own_poses(r), self.known_lm[r].copy(), self.goals[r].copy(),
                              est.log_length(r) if est else 0)
                    for r in range(self.n)]
        self.comms.step(self.t, positions, payloads)
        if self.per_robot:   # a robot knows the landmarks in its own graph
            return
        for r in range(self.n):
            for msg in self.comms.known(r).values():
                self.known_lm[r] |= msg.payload.landmarks

    # -- the estimates -----------------------------------------------------------------------------
    def estimator(self, r: int) -> TeamSlam:
        """The SLAM robot r's estimates come from: its own, or the joint graph."""
        return self.estimators.slams[r] if self.per_robot else self.slam

    def n_own_poses(self, r: int) -> int:
        return self.estimators.newest_pose(r) + 1 if self.per_robot else self.slam.n_poses[r]

    def believed_poses(self) -> np.ndarray:
        """(n, 3) each robot's estimate of its own newest pose (what it steers from)."""
        if not self.per_robot:
            return self.slam.current
        return np.array([s.current[r] for r, s in enumerate(self.estimators.slams)])

    def believed_covariances(self) -> np.ndarray:
        """(n, 3, 3) the marginal covariance of each robot's own newest pose, in its estimator."""
        if not self.per_robot:
            return self.slam.current_cov
        return np.array([s.current_cov[r] for r, s in enumerate(self.estimators.slams)])

    # -- virtual maps ----------------------------------------------------------------------------
    def _update_maps(self, prev_trace) -> None:
        """Fold this step's poses into the virtual maps (occupancy: every pose; covariance:
        keyframes), and note whether this update shrank some pose's covariance materially (per
        estimator: with per-robot estimators, robot r's own pose in r's graph)."""
        k = self.keyframe_every
        current, current_cov = self.believed_poses(), self.believed_covariances()
        trace = np.einsum("kii->k", current_cov)
        if prev_trace is not None:
            shrank = trace < (1 - self.vm_params.refresh_rtol) * prev_trace
            if self.per_robot:
                for r in np.flatnonzero(shrank):
                    self.material_step[r] = self.t
            elif np.any(shrank):
                self.material_step[0] = self.t
        for r in range(self.n):
            lm_all = self.landmark_xy[r][np.isfinite(self.landmark_xy[r][:, 0])]
            i = self.n_own_poses(r) - 1
            self.own_seen[r, self.team_map.observe_occupancy(current[r], lm_all)] = True
            if i % k == 0:
                self.team_map.observe_covariance(pose_key(r, i), current[r], current_cov[r])
        if self.comm_params.perfect:
            self.ingested[:] = np.array([self.n_own_poses(s) for s in range(self.n)])[None, :]
            return
        for r in range(self.n):
            known, slam = self.local_map(r), self.estimator(r)
            xy = self.landmark_xy[r]
            lm_r = xy[known.landmarks & np.isfinite(xy[:, 0])]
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

    def covariances(self, keys: list[int], r: int = 0) -> np.ndarray:
        """Marginal covariances (k, d, d) of `keys` (all poses or all landmarks) in robot r's
        estimator, cached between its material updates: odometry steps and new landmarks leave
        the marginals of existing variables unchanged, and smaller information gains are below
        the refresh threshold (with refresh_rtol = 0 nothing is cached)."""
        e = r if self.per_robot else 0
        if self.material_step[e] > self._cov_cache_step[e] or self.vm_params.refresh_rtol == 0:
            self._cov_cache[e] = {}  # refresh_rtol = 0: every change is material
        self._cov_cache_step[e] = self.t
        cache, slam = self._cov_cache[e], self.estimator(r)
        out = []
        for key in keys:
            c = cache.get(key)
            if c is None:   # a newest pose's marginal, the last update read already
                c = slam.refreshed_covariance(key)
                cache[key] = c = slam.covariance(key) if c is None else c
            out.append(c)
        return np.array(out)

    def forget_covariances(self) -> None:
        """Drop the cached covariances (the next decision recomputes them: for benchmarks)."""
        self._cov_cache = [{} for _ in self._cov_cache]

    # -- what one robot knows --------------------------------------------------------------------
    def local_map(self, r: int) -> LocalMap:
        goals = {s: msg.payload.goal for s, msg in self.comms.known(r).items()}
        if self.per_robot:   # what its own graph holds
            n_poses = np.array(self.estimators.slams[r].n_poses)
        else:
            n_poses = np.zeros(self.n, int)
            n_poses[r] = self.slam.n_poses[r]
            for s, msg in self.comms.known(r).items():
                n_poses[s] = msg.payload.n_poses
        return LocalMap(n_poses=n_poses, landmarks=self.known_lm[r].copy(), goals=goals)

    def exploration_ratio(self) -> float:
        """The team's exploration ratio (all robots' poses on one map)."""
        return self.team_map.exploration_ratio()

    def explored_area(self, r: int) -> float:
        """Area robot r has sensed itself, m^2 (the paper's s_t)."""
        return float(self.own_seen[r].sum()) * self.vm_params.cell ** 2

    def observe(self, r: int) -> Observation:
        """Robot r's observation at a decision, from what robot r knows."""
        slam, k = self.estimator(r), self.keyframe_every
        poses, lms = slam.estimate()
        landmark_xy = self.landmark_xy[r]
        for j, xy in lms.items():
            landmark_xy[j] = xy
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
        lm_ids = np.flatnonzero(local.landmarks & np.isfinite(landmark_xy[:, 0]))
        lm_xy = landmark_xy[lm_ids]

        # covariances: the virtual map's observers, the graph's poses, the landmarks
        vm = self.maps[r]
        flat = np.concatenate(poses)
        start = np.cumsum([0] + [len(p) for p in poses])
        obs_robot, obs_index = decode_pose_keys(vm.observers)
        obs_cov = self.covariances(vm.observers, r)
        vm.refresh(flat[start[obs_robot] + obs_index], obs_cov)
        graph_keys = [pose_keys(s, rows_of[s]) for s in traj_idx]
        graph_covs = [self.covariances(ks, r) if ks else np.empty((0, 3, 3)) for ks in graph_keys]
        traces = [np.einsum("kii->k", c) for c in graph_covs]
        lm_cov = self.covariances([landmark_key(j) for j in lm_ids.tolist()], r)
        fr = find_frontiers(vm, slam.current[r], lm_ids, lm_xy, local.goals,
                            self.frontier_params)
        gi = GraphInput(
            current=slam.current[r], current_trace=float(np.trace(slam.current_cov[r])),
            trajectories=[poses[s][rows_of[s], :2] for s in traj_idx], traces=traces,
            own=traj_idx.index(r) if r in traj_idx else -1,
            landmark_ids=lm_ids, landmark_xy=lm_xy,
            landmark_trace=np.einsum("kii->k", lm_cov) if len(lm_ids) else np.empty(0),
            pose_landmark=self._pose_landmark_edges(local, traj_idx, rows_of, lm_ids),
            frontiers=fr)
        return Observation(
            robot=r, graph=build_graph(gi), frontiers=fr, pose=slam.current[r].copy(),
            pose_cov=slam.current_cov[r].copy(), eta=vm.exploration_ratio(),
            landmark_ids=lm_ids, landmark_xy=lm_xy.copy(),
            landmark_cov=lm_cov.reshape(-1, 2, 2), teammate_goals=finite_goals(local.goals),
            virtual_map=VirtualMapView(vm), noise=self.noise, sensor_range=self.sensor_range,
            step_length=self.step_length,
            map_sd=expected_map_rmse(local.n_poses, dict(zip(traj_idx, graph_covs)), r,
                                     slam.current_cov[r], lm_cov.reshape(-1, 2, 2)))

    def _pose_landmark_edges(self, local: LocalMap, traj_idx: list[int], rows_of: list,
                             lm_ids: np.ndarray) -> np.ndarray:
        """(e, 3) pose-landmark edges (trajectory index, keyframe row, landmark row): each
        observation r knows of, linked to the nearest keyframe row kept in the graph (the
        earlier one on a tie); the distinct edges of each trajectory in (row, landmark) order,
        the trajectories in traj_idx's order."""
        width = len(lm_ids)
        if width == 0 or not traj_idx:
            return np.empty((0, 3), int)
        row_lm = np.full(len(local.landmarks), -1)
        row_lm[lm_ids] = np.arange(width)
        obs = [self.lm_obs[s] for s in traj_idx]
        t = np.repeat(np.arange(len(traj_idx)), [len(p) for p, _ in obs])
        pidx = np.concatenate([p for p, _ in obs])
        lm_row = row_lm[np.concatenate([lid for _, lid in obs])]
        ok = (pidx < np.asarray(local.n_poses)[traj_idx][t]) & (lm_row >= 0)
        t, pidx, lm_row = t[ok], pidx[ok], lm_row[ok]
        if len(t) == 0:
            return np.empty((0, 3), int)
        # every trajectory's rows in one ascending array: trajectory-major keys
        rows = np.concatenate([rows_of[s] for s in traj_idx])
        count = np.array([len(rows_of[s]) for s in traj_idx])
        start = np.cumsum(count) - count
        span = int(max(rows.max(), pidx.max())) + 1
        first_after = np.searchsorted(np.repeat(np.arange(len(count)), count) * span + rows,
                                      t * span + pidx)
        n_rows, at = count[t], start[t]
        near = np.minimum(np.maximum(first_after - at, 1), n_rows - 1)   # 0 for a lone row
        before = rows[at + np.maximum(near - 1, 0)]
        earlier = (n_rows > 1) & (np.abs(before - pidx) <= np.abs(rows[at + near] - pidx))
        near = np.where(earlier, near - 1, near)
        # the distinct (trajectory, row, landmark) triples in lexicographic order
        deep = int(count.max())
        key = np.unique((t * deep + near) * width + lm_row)
        return np.column_stack([key // (deep * width), key // width % deep, key % width])
