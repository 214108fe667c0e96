"""SLAM: drift statistics, covariances against gtsam.Marginals, information from factors."""

import gtsam
import numpy as np
import pytest

from pipeline.mapping.slam import SlamParams, TeamSlam, landmark_key, pose_key
from pipeline.geometry import compose, wrap
from pipeline.sim.robot import move, odometry
from tests.conftest import noise_with, sim_with

SIG = noise_with()
PARAMS = SlamParams(1e-4, 1e-6, 0.01, 1, "CHOLESKY")


def _propagated_covariance(turns, sigmas):
    """Linear propagation of dead-reckoning covariance, written independently of gtsam:
    x_k = x_{k-1} (+) z_k with z_k = u_k + n_k, n_k ~ N(0, Q) in the body frame, Q having the
    (along, lateral, theta) `sigmas` with respect to the step's new heading."""
    P = np.zeros((3, 3))
    x = np.zeros(3)
    for turn in turns:
        new = move(x, turn, 1.0)
        u = np.array([np.cos(turn), np.sin(turn), turn])
        c, s = np.cos(x[2]), np.sin(x[2])
        F = np.array([[1, 0, -s * u[0] - c * u[1]], [0, 1, c * u[0] - s * u[1]], [0, 0, 1]])
        G = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        ct, st = np.cos(turn), np.sin(turn)
        Rt = np.array([[ct, -st, 0], [st, ct, 0], [0, 0, 1]])
        Q = Rt @ np.diag(np.asarray(sigmas) ** 2) @ Rt.T
        P = F @ P @ F.T + G @ Q @ G.T
        x = new
    return P


def test_odometry_drift_matches_the_noise_model():
    """Empirical dead-reckoning error covariance after N steps over many seeded runs agrees with
    the linear propagation of the noise model: each diagonal entry within 20 % (the standard error
    of a variance from 600 runs is about 6 %, so 20 % is over 3 standard errors)."""
    M = 600
    turns = np.deg2rad(np.r_[np.zeros(10), np.full(10, 10.0), np.zeros(20)])
    rng = np.random.default_rng(123)
    errs = []
    for _ in range(M):
        truth, est = np.zeros(3), np.zeros(3)
        for turn in turns:
            new = move(truth, turn, 1.0)
            est = compose(est, odometry(truth, new, 1.0, SIG, rng))
            truth = new
        e = est - truth
        e[2] = wrap(e[2])
        errs.append(e)
    emp = np.cov(np.array(errs).T)
    # what is drawn: no lateral noise (the factor's floor is not in the world)
    pred = _propagated_covariance(turns, SIG.odometry_sigmas(1.0) * [1, 0, 1])
    np.testing.assert_allclose(np.diag(emp), np.diag(pred), rtol=0.2)
    # the drift accumulates: far above one step's variance (the turns couple heading into xy)
    assert np.all(np.diag(emp)[:2] > 10 * SIG.odometry_sigmas(1.0)[0] ** 2)


def test_slam_odometry_covariance_equals_propagation():
    turns = np.deg2rad(np.r_[np.zeros(5), np.full(10, 10.0)])
    slam = TeamSlam(1, SIG, PARAMS)
    truth = np.zeros(3)
    slam.initialize(truth, np.array([], int), np.empty((0, 3)))
    slam.update()
    rng = np.random.default_rng(0)
    for turn in turns:
        new = move(truth, turn, 1.0)
        slam.add_odometry(0, odometry(truth, new, 1.0, SIG, rng), 1.0)
        slam.update()
        truth = new
    # the SLAM covariance is in the pose's body frame (gtsam convention); rotate to world
    th = slam.current[0, 2]
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    world_cov = R @ slam.current_cov[0] @ R.T
    np.testing.assert_allclose(world_cov, _propagated_covariance(turns, SIG.odometry_sigmas(1.0)),
                               rtol=0.02,
                               atol=1e-6)


def _episode(paper_world, paper_cfg, steps=120, seed=3):
    from pipeline.sim.episode import TeamEnv
    env = TeamEnv(paper_world, sim_with(paper_cfg.sim, max_steps=steps, sigma_max=1e9))
    rng = np.random.default_rng(seed)
    ready, _ = env.reset(seed=seed)
    while True:
        goals = {r: env.world.starts[0, :2] + rng.uniform(-15, 15, 2).clip(-30, 30)
                 for r in ready}
        goals = {r: np.clip(g, 6, 74) for r, g in goals.items()}
        ready, term, trunc, _ = env.step(goals)
        if term or trunc:
            return env


def test_incremental_covariances_equal_gtsam_marginals(paper_world, paper_cfg):
    """iSAM2's covariances are those of the graph linearised at iSAM2's linearisation point:
    equal to gtsam.Marginals there to round-off, and within a few per cent of Marginals at the
    current estimate (variables that moved less than the relinearisation threshold keep their
    old linearisation)."""
    env = _episode(paper_world, paper_cfg)
    slam = env.knowledge.slam
    graph = slam.isam.getFactorsUnsafe()
    at_lin = gtsam.Marginals(graph, slam.isam.getLinearizationPoint())
    at_est = gtsam.Marginals(graph, slam.isam.calculateEstimate())

    def check(ours, key):
        scale = np.abs(ours).max()
        np.testing.assert_allclose(ours, at_lin.marginalCovariance(key), rtol=0,
                                   atol=1e-8 * scale)
        np.testing.assert_allclose(ours, at_est.marginalCovariance(key), rtol=0,
                                   atol=0.05 * scale)

    for r in range(slam.n):
        check(slam.current_cov[r], pose_key(r, slam.n_poses[r] - 1))
        for i in (0, slam.n_poses[r] // 2):
            check(slam.covariance(pose_key(r, i)), pose_key(r, i))
    assert slam.landmarks, "the episode should have mapped landmarks"
    for j in slam.landmarks:
        check(slam.covariance(landmark_key(j)), landmark_key(j))


def _chain(n_robots=1):
    slam = TeamSlam(n_robots, SIG, PARAMS)
    starts = np.array([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]])[:n_robots]
    z = np.array([compose(np.zeros(3), s) for s in starts[1:]]).reshape(-1, 3)
    slam.initialize(starts[0], np.arange(1, n_robots), z)
    slam.update()
    return slam


def _drive(slam, robot, n, truth, rng):
    for _ in range(n):
        new = move(truth, 0.0, 1.0)
        slam.add_odometry(robot, odometry(truth, new, 1.0, SIG, rng), 1.0)
        truth = new
    return truth


def test_a_newest_poses_refreshed_covariance_is_isam2s_bit_for_bit(paper_world, paper_cfg):
    """`refreshed_covariance`: for each robot's newest pose, the marginal the last update read,
    equal bit for bit to iSAM2's `marginalCovariance` asked afresh after other marginals (what a
    decision asked before); None for an older pose, a landmark, and a teammate's newest pose in a
    robot's own graph (not refreshed there); a copy each time."""
    from pipeline.sim.episode import TeamEnv
    env = _episode(paper_world, paper_cfg, steps=60)
    slam = env.knowledge.slam
    for j in sorted(slam.landmarks)[:3]:
        slam.covariance(landmark_key(j))
    for r in range(slam.n):
        key = pose_key(r, slam.n_poses[r] - 1)
        got = slam.refreshed_covariance(key)
        assert np.array_equal(got, slam.isam.marginalCovariance(key))
        got[:] = 0.0
        assert np.array_equal(slam.refreshed_covariance(key), slam.current_cov[r])
        assert slam.refreshed_covariance(pose_key(r, slam.n_poses[r] - 2)) is None
    assert slam.refreshed_covariance(landmark_key(sorted(slam.landmarks)[0])) is None
    own = TeamEnv(paper_world, sim_with(paper_cfg.sim, max_steps=20, sigma_max=1e9),
                  estimation="per_robot")
    ready, _ = own.reset(seed=3)
    own.step({r: own.world.starts[0, :2] + 5.0 for r in ready})
    mine = own.knowledge.estimators.slams[1]
    assert np.array_equal(mine.refreshed_covariance(pose_key(1, mine.n_poses[1] - 1)),
                          mine.isam.marginalCovariance(pose_key(1, mine.n_poses[1] - 1)))
    assert mine.refreshed_covariance(pose_key(0, mine.n_poses[0] - 1)) is None


def test_landmark_factor_reduces_uncertainty():
    """A second observation of a known landmark from a later pose shrinks that pose's covariance."""
    a, b = _chain(), _chain()
    for slam in (a, b):
        _drive(slam, 0, 20, np.zeros(3), np.random.default_rng(1))
        slam.update()
    for slam in (a, b):  # both see a landmark from here...
        slam.add_landmarks(0, np.array([0]), np.array([0.3]), np.array([4.0]))
        slam.update()
        _drive(slam, 0, 5, np.array([20.0, 0.0, 0.0]), np.random.default_rng(2))
        slam.update()
    # ... and only b sees it again five steps later
    b.add_landmarks(0, np.array([0]), np.array([0.3 + 0.9]), np.array([2.0]))
    b.update()
    assert np.trace(b.current_cov[0]) < 0.98 * np.trace(a.current_cov[0])


def test_rendezvous_factor_reduces_uncertainty():
    out = []
    for with_rdv in (False, True):
        slam = _chain(2)
        rng = np.random.default_rng(4)
        t0, t1 = np.zeros(3), np.array([0.0, 3.0, 0.0])
        for _ in range(15):
            n0, n1 = move(t0, 0.0, 1.0), move(t1, 0.0, 1.0)
            slam.add_odometry(0, odometry(t0, n0, 1.0, SIG, rng), 1.0)
            slam.add_odometry(1, odometry(t1, n1, 1.0, SIG, rng), 1.0)
            t0, t1 = n0, n1
        slam.update()
        before = np.trace(slam.current_cov[1])
        if with_rdv:
            slam.add_rendezvous(0, 1, compose(np.zeros(3), np.array([0.0, 3.0, 0.0])))
            slam.update()
        out.append(np.trace(slam.current_cov[1]))
    assert out[1] < 0.95 * out[0], (before, out)


def test_revisiting_a_landmark_after_a_loop_reduces_pose_covariance():
    """Observe a landmark, drive a square loop out of its sight, see it again."""
    slam = _chain()
    rng = np.random.default_rng(5)
    truth = np.zeros(3)
    lm = np.array([2.0, -3.0])

    def observe():
        d = lm - truth[:2]
        b = np.arctan2(d[1], d[0]) - truth[2]
        slam.add_landmarks(0, np.array([0]), np.array([b]), np.array([np.hypot(*d)]))

    observe()
    slam.update()
    for side in range(4):
        for _ in range(12):
            new = move(truth, 0.0, 1.0)
            slam.add_odometry(0, odometry(truth, new, 1.0, SIG, rng), 1.0)
            truth = new
            slam.update()
        for _ in range(6):  # turn 90 degrees in place, 15 degrees a step
            new = move(truth, np.deg2rad(15.0), 0.0)
            slam.add_odometry(0, odometry(truth, new, 0.0, SIG, rng), 0.0)
            truth = new
            slam.update()
    before = np.trace(slam.current_cov[0])
    assert np.hypot(*(truth[:2] - np.zeros(2))) < 1e-6
    observe()
    slam.update()
    after = np.trace(slam.current_cov[0])
    assert after < 0.5 * before, (before, after)


def test_factorizations_agree(paper_world, paper_cfg):
    """QR and Cholesky elimination give the same solution of the same episode."""
    import dataclasses

    def with_factorization(name):
        sim = dataclasses.replace(paper_cfg.sim, slam=dataclasses.replace(
            paper_cfg.sim.slam, factorization=name))
        return dataclasses.replace(paper_cfg, sim=sim)
    qr = _episode(paper_world, with_factorization("QR"), steps=60)
    chol = _episode(paper_world, with_factorization("CHOLESKY"), steps=60)
    assert qr.cfg.slam.factorization != chol.cfg.slam.factorization
    np.testing.assert_allclose(qr.knowledge.slam.current, chol.knowledge.slam.current, atol=1e-6)


class _Indeterminate:
    """An iSAM2 whose `marginalCovariance` raises what gtsam raises on an ill-conditioned Bayes
    tree (or another error, `message`); everything else is the real iSAM2's."""

    def __init__(self, isam, message="Indeterminate linear system detected while working near "
                                     "variable 7061644215716937889 (Symbol: b161)."):
        self._isam, self._message = isam, message

    def marginalCovariance(self, key):
        raise RuntimeError(self._message)

    def __getattr__(self, name):
        return getattr(self._isam, name)


def test_indeterminate_marginal_falls_back_to_the_joint_marginals(paper_world, paper_cfg):
    """Where iSAM2 finds the system indeterminate, a covariance comes from gtsam.Marginals at the
    linearisation point: the value iSAM2 gives where it works, to round-off; one Marginals per
    update, counted; any other error is not caught."""
    env = _episode(paper_world, paper_cfg, steps=60)
    slam = env.knowledge.slam
    keys = [pose_key(r, slam.n_poses[r] - 1) for r in range(slam.n)] + \
        [landmark_key(j) for j in sorted(slam.landmarks)[:3]]
    expected = [slam.covariance(k) for k in keys]
    assert slam.fallbacks == 0
    slam.isam = _Indeterminate(slam.isam)
    for k, want in zip(keys, expected):
        np.testing.assert_allclose(slam.covariance(k), want, rtol=0,
                                   atol=1e-8 * np.abs(want).max())
    assert slam.fallbacks == len(keys)
    built = slam._fallback[1]
    slam.covariance(keys[0])
    assert slam._fallback[1] is built, "one joint Marginals per update"
    slam.isam = _Indeterminate(slam.isam._isam, "some other gtsam error")
    with pytest.raises(RuntimeError, match="some other"):
        slam.covariance(keys[0])


class _IndeterminateUpdate:
    """An iSAM2 whose next `update` raises what gtsam raises on an ill-conditioned incremental
    state (or `message`), before touching anything; everything else is the real iSAM2's."""

    def __init__(self, isam, message="Indeterminate linear system detected while working near "
                                     "variable 6989586621679010004 (Symbol: a212)."):
        self._isam, self._message = isam, message

    def update(self, *args):
        raise RuntimeError(self._message)

    def __getattr__(self, name):
        return getattr(self._isam, name)


def _loop_measurements(seed=5):
    """A landmark seen, a square loop out of its sight, the landmark again: (kind, args) per
    update of one robot."""
    rng = np.random.default_rng(seed)
    truth, lm, out = np.zeros(3), np.array([2.0, -3.0]), []

    def sighting():
        d = lm - truth[:2]
        return ("landmarks", (0, np.array([0]), np.array([np.arctan2(d[1], d[0]) - truth[2]]),
                              np.array([np.hypot(*d)])))
    out.append([sighting()])
    for _ in range(4):
        for turn, dist, count in ((0.0, 1.0, 12), (np.deg2rad(15.0), 0.0, 6)):
            for _ in range(count):
                new = move(truth, turn, dist)
                out.append([("odometry", (0, odometry(truth, new, dist, SIG, rng), dist))])
                truth = new
    out.append([sighting()])
    return out


def _feed(slam, updates):
    for batch in updates:
        for kind, args in batch:
            getattr(slam, f"add_{kind}")(*args)
        slam.update()


def test_indeterminate_update_restarts_from_every_factor():
    """Where iSAM2's update raises the indeterminate-system error, a fresh iSAM2 over every factor
    so far solves it and the SLAM goes on with it: its estimate is the untouched twin's (the same
    graph, relinearised at once instead of incrementally) and its covariances those of gtsam
    Marginals over the whole graph at its linearisation point; later updates are incremental
    again. Where the fresh one raises too, or on any other error, the error stands."""
    updates = _loop_measurements()
    twin, slam = _chain(), _chain()
    _feed(twin, updates[:40])
    _feed(slam, updates[:39])
    slam.isam = _IndeterminateUpdate(slam.isam)
    _feed(slam, updates[39:40])   # new factors and a new variable in the failed update
    assert slam.restarts == 1 and not isinstance(slam.isam, _IndeterminateUpdate)
    factors = slam.isam.getFactorsUnsafe()
    assert factors.size() == twin.isam.getFactorsUnsafe().size()
    np.testing.assert_allclose(slam.current, twin.current, atol=1e-4)
    key = pose_key(0, slam.n_poses[0] - 1)
    joint = gtsam.Marginals(factors, slam.isam.getLinearizationPoint())
    np.testing.assert_allclose(slam.current_cov[0], joint.marginalCovariance(key), rtol=1e-6)
    _feed(slam, updates[40:-1])
    before = np.trace(slam.current_cov[0])
    _feed(slam, updates[-1:])
    _feed(twin, updates[40:])
    assert slam.restarts == 1
    np.testing.assert_allclose(slam.current, twin.current, atol=1e-4)
    np.testing.assert_allclose(slam.current_cov, twin.current_cov, rtol=1e-3, atol=1e-9)
    # the loop closes on the restarted SLAM too
    assert np.trace(slam.current_cov[0]) < 0.5 * before


def test_indeterminate_update_that_a_fresh_isam2_cannot_solve_fails(monkeypatch):
    import pipeline.mapping.slam as slam_module
    updates = _loop_measurements()
    slam = _chain()
    _feed(slam, updates[:10])
    real = slam_module.gtsam.ISAM2
    monkeypatch.setattr(slam_module.gtsam, "ISAM2", lambda *a: _IndeterminateUpdate(real(*a)))
    slam.isam = _IndeterminateUpdate(slam.isam)
    with pytest.raises(RuntimeError, match="Indeterminate"):
        _feed(slam, updates[10:11])
    monkeypatch.undo()
    other = _chain()
    _feed(other, updates[:10])
    other.isam = _IndeterminateUpdate(other.isam, "some other gtsam error")
    with pytest.raises(RuntimeError, match="some other"):
        _feed(other, updates[10:11])
    assert other.restarts == 0
