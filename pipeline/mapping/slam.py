"""Multi-robot factor-graph SLAM on one gtsam iSAM2: the team's joint graph (the centralised mode),
or one robot's graph of what it has measured and received (`pipeline.sim.estimators`).

Keys: robot r's i-th pose is `gtsam.symbol(ROBOT_CHARS[r], i)`, landmark j is `L(j)`.
Factors, as in the paper's Eq. 1-3:
  - a prior on robot 0's first pose, at its true start, which anchors the SLAM frame to the world
    (so errors against ground truth need no alignment);
  - the other robots' first poses tied in by robot 0's initial rendezvous observations of them;
  - odometry `BetweenFactorPose2` between consecutive poses of a robot;
  - `BearingRangeFactor2D` to landmarks, each landmark initialised from its first observation;
  - rendezvous `BetweenFactorPose2` between the current poses of two robots in range.

One `update()` per team step. The current pose of every robot and its marginal covariance are
refreshed after each update from iSAM2 itself (`calculateEstimatePose2`, `marginalCovariance`: for
the newest variables, which sit at the root of the Bayes tree, these are cheap), and everything
else (all poses, all landmarks, their covariances) is computed on demand at decision time.

On a drifted, poorly conditioned estimate iSAM2's `marginalCovariance` can raise gtsam's
indeterminate-system error where the graph itself is well posed; a covariance is then read from a
joint `gtsam.Marginals` of the whole graph at iSAM2's linearisation point (the point its own
marginals are computed at), built once per update (`fallbacks` counts them). Where that fails
too, the error stands and the episode fails with it. The update itself can raise the same error
on an incremental state that, eliminated afresh, is well posed (on long chains of odometry with
no loop closure, robots without communication): the update is then solved by a fresh iSAM2 over
every factor so far, from the failed one's linearisation point, which the episode goes on with
(`restarts` counts them); where that raises too, the episode fails.
"""

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L

from pipeline.noise import NoiseModel

ROBOT_CHARS = "abcdefgh"
INDETERMINATE = "Indeterminate linear system"   # gtsam's IndeterminateLinearSystemException
MAX_ROBOTS = len(ROBOT_CHARS)


def pose_key(robot: int, index: int) -> int:
    return gtsam.symbol(ROBOT_CHARS[robot], index)


def landmark_key(j: int) -> int:
    return L(j)


INDEX_BITS = 56  # a gtsam Symbol key is (character << 56) | index


def pose_keys(robot: int, indices) -> list[int]:
    """`pose_key` for many indices of one robot at once."""
    base = ord(ROBOT_CHARS[robot]) << INDEX_BITS
    return [base | int(i) for i in indices]


def decode_pose_keys(keys) -> tuple[np.ndarray, np.ndarray]:
    """(robots, indices) of pose keys."""
    k = np.asarray(keys, dtype=np.uint64)
    chars = (k >> np.uint64(INDEX_BITS)).astype(int)
    lut = np.full(256, -1)
    lut[[ord(c) for c in ROBOT_CHARS]] = np.arange(MAX_ROBOTS)
    return lut[chars], (k & np.uint64((1 << INDEX_BITS) - 1)).astype(int)


@dataclass(frozen=True)
class SlamParams:
    prior_xy: float              # m, robot 0's first pose
    prior_theta: float           # rad
    relinearize_threshold: float
    relinearize_skip: int
    factorization: str           # "CHOLESKY" or "QR"


class NoiseModels:
    """The factor noise models (gtsam-example style): built once per SLAM instance, the odometry
    model once per distinct commanded step length (its accelerometer bound depends on it)."""

    def __init__(self, noise: NoiseModel, p: SlamParams):
        d = gtsam.noiseModel.Diagonal.Sigmas
        self._noise = noise
        self.prior = d(np.array([p.prior_xy, p.prior_xy, p.prior_theta]))
        self.bearing_range = d(noise.bearing_range_sigmas())
        self.rendezvous = d(noise.rendezvous_sigmas())
        self._odometry: dict[float, gtsam.noiseModel.Base] = {}

    def odometry(self, distance: float) -> gtsam.noiseModel.Base:
        m = self._odometry.get(distance)
        if m is None:
            m = self._odometry[distance] = gtsam.noiseModel.Diagonal.Sigmas(
                self._noise.odometry_sigmas(distance))
        return m


def isam2_params(p: SlamParams) -> gtsam.ISAM2Params:
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(p.relinearize_threshold)
    params.relinearizeSkip = p.relinearize_skip
    params.setFactorization(p.factorization)
    return params


def _pose2(v) -> gtsam.Pose2:
    return gtsam.Pose2(float(v[0]), float(v[1]), float(v[2]))


class TeamSlam:
    """The team's joint factor graph, solved incrementally with iSAM2."""

    def __init__(self, n_robots: int, noise: NoiseModel, params: SlamParams,
                 record: bool = False, own: int | None = None):
        if not 1 <= n_robots <= MAX_ROBOTS:
            raise ValueError(f"team size must be 1..{MAX_ROBOTS}, got {n_robots}")
        self.n = n_robots
        self.noise = NoiseModels(noise, params)
        self._params = params
        self.isam = gtsam.ISAM2(isam2_params(params))
        # every factor so far, for a restart: not read back from an iSAM2 whose update raised
        self._factors = gtsam.NonlinearFactorGraph()
        self.n_poses = [0] * n_robots          # poses of each robot in the graph
        self.landmarks: dict[int, int] = {}    # landmark id -> robot that first observed it
        self.current = np.zeros((n_robots, 3))  # estimate of each robot's newest pose
        self.current_cov = np.zeros((n_robots, 3, 3))
        self._refreshed: dict[int, np.ndarray] = {}   # newest pose key -> its covariance, read
                                                      # by the last update
        # A robot's own estimator (`own` = its index) refreshes only its own newest pose and its
        # marginal covariance after an update, a teammate's newest pose when its next odometry
        # needs it as the initial guess (`_stale`); the joint graph (None) every robot's.
        self.own = own
        self._stale: set[int] = set()
        self.updates: list[tuple[gtsam.NonlinearFactorGraph, gtsam.Values]] | None = (
            [] if record else None)            # for replaying the same factors (benchmarks)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self.version = 0                        # number of updates so far
        self._estimate_cache: tuple[int, tuple] | None = None
        self.fallbacks = 0                      # covariances read from the joint Marginals
        self._fallback: tuple[int, gtsam.Marginals] | None = None
        self.restarts = 0                       # updates solved by a fresh iSAM2

    # -- building the graph ----------------------------------------------------------------------
    def initialize(self, start0: np.ndarray, observed: np.ndarray, z: np.ndarray) -> None:
        """Robot 0's prior at `start0`, and its rendezvous observations `z` of robots `observed`
        (one per other robot) that initialise and tie in their first poses. Landmark observations
        from the first poses may follow; then `update()`."""
        if sorted(observed.tolist()) != list(range(1, self.n)):
            raise ValueError("robot 0 must observe every teammate at the start (got "
                             f"{sorted(observed.tolist())})")
        k0 = pose_key(0, 0)
        p0 = _pose2(start0)
        self._graph.add(gtsam.PriorFactorPose2(k0, p0, self.noise.prior))
        self._values.insert(k0, p0)
        for r, zr in zip(observed.tolist(), z):
            rel = _pose2(zr)
            self._graph.add(gtsam.BetweenFactorPose2(k0, pose_key(r, 0), rel,
                                                     self.noise.rendezvous))
            self._values.insert(pose_key(r, 0), p0.compose(rel))
        self.n_poses = [1] * self.n

    def add_odometry(self, robot: int, z: np.ndarray, distance: float) -> None:
        """Odometry `z` of a step of commanded `distance` m (which sets its noise model)."""
        i = self.n_poses[robot]
        if robot in self._stale:   # the estimate after the last update, as the joint graph has
            p = self.isam.calculateEstimatePose2(pose_key(robot, i - 1))
            self.current[robot] = (p.x(), p.y(), p.theta())
            self._stale.discard(robot)
        rel = _pose2(z)
        self._graph.add(gtsam.BetweenFactorPose2(pose_key(robot, i - 1), pose_key(robot, i), rel,
                                                 self.noise.odometry(distance)))
        guess = _pose2(self.current[robot]).compose(rel)
        self._values.insert(pose_key(robot, i), guess)
        self.current[robot] = (guess.x(), guess.y(), guess.theta())  # until update() refines it
        self.n_poses[robot] = i + 1

    def add_landmarks(self, robot: int, ids: np.ndarray, bearings: np.ndarray,
                      ranges: np.ndarray) -> None:
        """Bearing-range observations from the robot's newest pose (added this step)."""
        key = pose_key(robot, self.n_poses[robot] - 1)
        guess = None
        for j, b, r in zip(ids.tolist(), bearings.tolist(), ranges.tolist()):
            self._graph.add(gtsam.BearingRangeFactor2D(key, landmark_key(j), gtsam.Rot2(b), r,
                                                       self.noise.bearing_range))
            if j not in self.landmarks:
                if guess is None:
                    guess = self._values.atPose2(key) if self._values.exists(key) else \
                        self.isam.calculateEstimatePose2(key)
                a = guess.theta() + b
                self._values.insert(landmark_key(j), np.array([guess.x() + r * np.cos(a),
                                                               guess.y() + r * np.sin(a)]))
                self.landmarks[j] = robot

    def add_rendezvous(self, a: int, b: int, z: np.ndarray) -> None:
        """Robot a observed robot b's pose `z` (in a's frame), both at their newest poses."""
        self._graph.add(gtsam.BetweenFactorPose2(
            pose_key(a, self.n_poses[a] - 1), pose_key(b, self.n_poses[b] - 1), _pose2(z),
            self.noise.rendezvous))

    def add_between(self, a: int, ia: int, b: int, ib: int, z: np.ndarray) -> None:
        """A rendezvous observation made earlier: robot a's pose ia observed robot b's pose ib
        (both already in the graph)."""
        self._graph.add(gtsam.BetweenFactorPose2(pose_key(a, ia), pose_key(b, ib), _pose2(z),
                                                 self.noise.rendezvous))

    def update(self) -> None:
        """One iSAM2 update with everything added since the last one; refreshes current poses."""
        if self.updates is not None:
            self.updates.append((self._graph, self._values))
        self._factors.push_back(self._graph)
        try:
            self.isam.update(self._graph, self._values)
        except RuntimeError as err:
            if INDETERMINATE not in str(err):
                raise
            self._restart()
        self.version += 1
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._refreshed = {}
        for r in range(self.n):
            if self.own is not None and r != self.own:
                self._stale.add(r)
                continue
            k = pose_key(r, self.n_poses[r] - 1)
            p = self.isam.calculateEstimatePose2(k)
            self.current[r] = (p.x(), p.y(), p.theta())
            self.current_cov[r] = self.covariance(k)
            self._refreshed[k] = self.current_cov[r].copy()

    def _restart(self) -> None:
        """Solve this update with a fresh iSAM2 over every factor so far, from the failed one's
        linearisation point (this update's new variables at their initial guesses), and go on
        with it; its error stands where the fresh one raises too."""
        theta = gtsam.Values(self.isam.getLinearizationPoint())
        for key in self._values.keys():
            if not theta.exists(key):
                theta.insert(key, self._values.atPoint2(key) if gtsam.Symbol(key).chr() == ord("l")
                             else self._values.atPose2(key))
        isam = gtsam.ISAM2(isam2_params(self._params))
        isam.update(self._factors, theta)
        self.isam = isam
        self.restarts += 1

    # -- reading the solution --------------------------------------------------------------------
    def estimate(self) -> tuple[list[np.ndarray], dict[int, np.ndarray]]:
        """All pose estimates, per robot (n_i, 3), and landmark estimates {id: (2,)}; computed
        once per update."""
        if self._estimate_cache is not None and self._estimate_cache[0] == self.version:
            return self._estimate_cache[1]
        values = self.isam.calculateEstimate()
        poses = gtsam.utilities.extractPose2(values)  # sorted by key: robot-major, then index
        out, row = [], 0
        for r in range(self.n):
            out.append(poses[row:row + self.n_poses[r]])
            row += self.n_poses[r]
        pts = gtsam.utilities.extractPoint2(values)
        lms = {j: pts[i] for i, j in enumerate(sorted(self.landmarks))}
        self._estimate_cache = (self.version, (out, lms))
        return out, lms

    def pending_point(self, j: int) -> np.ndarray:
        """The initial estimate of landmark j, added since the last update."""
        return self._values.atPoint2(landmark_key(j))

    def refreshed_covariance(self, key: int) -> np.ndarray | None:
        """The marginal covariance the last `update` read for `key` (a copy), if `key` is the
        newest pose of a robot whose current pose that update refreshed (every robot's in the
        joint graph, its own in a robot's own graph); None otherwise. Until the next update it is
        what `covariance(key)` gives, without asking iSAM2 again: a teammate's newest pose in a
        decision's graph costs no marginal."""
        c = self._refreshed.get(key)
        return None if c is None else c.copy()

    def covariance(self, key: int) -> np.ndarray:
        """The marginal covariance of one variable, from iSAM2 (see the module docstring for the
        fallback when iSAM2 finds the system indeterminate)."""
        try:
            return self.isam.marginalCovariance(key)
        except RuntimeError as err:
            if INDETERMINATE not in str(err):
                raise
        if self._fallback is None or self._fallback[0] != self.version:
            self._fallback = (self.version, gtsam.Marginals(self.isam.getFactorsUnsafe(),
                                                            self.isam.getLinearizationPoint()))
        self.fallbacks += 1
        return self._fallback[1].marginalCovariance(key)

    def marginals(self) -> gtsam.Marginals:
        """A joint `gtsam.Marginals` over the whole current graph (for many covariances at once)."""
        return gtsam.Marginals(self.isam.getFactorsUnsafe(), self.isam.calculateEstimate())


def replay(updates, params: SlamParams) -> gtsam.ISAM2:
    """Feed recorded (factors, values) updates into a bare iSAM2: the SLAM-only floor."""
    isam = gtsam.ISAM2(isam2_params(params))
    for graph, values in updates:
        isam.update(graph, values)
    return isam
