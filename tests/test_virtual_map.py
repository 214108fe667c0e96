"""Virtual-map formulas and the incremental map."""

import numpy as np
import pytest

from pipeline.geometry import body_to_world
from pipeline.mapping.virtual_map import (VirtualMap, VirtualMapParams, cell_covariance,
                                          ci_weight, covariance_intersection, jacobians)

SIG_B, SIG_R = np.deg2rad(0.5), 0.002


def _g(pose, m):
    d = m - pose[:2]
    return np.array([np.arctan2(d[1], d[0]) - pose[2], np.hypot(*d)])


def test_jacobians_against_finite_differences():
    rng = np.random.default_rng(0)
    for _ in range(20):
        pose = np.array([*rng.uniform(0, 10, 2), rng.uniform(-3, 3)])
        m = pose[:2] + rng.uniform(1, 5, 2) * rng.choice([-1, 1], 2)
        hx, hl = jacobians(pose, m[None])
        eps = 1e-6
        num_x = np.column_stack([(_g(pose + eps * e, m) - _g(pose - eps * e, m)) / (2 * eps)
                                 for e in np.eye(3)])
        num_l = np.column_stack([(_g(pose, m + eps * e) - _g(pose, m - eps * e)) / (2 * eps)
                                 for e in np.eye(2)])
        np.testing.assert_allclose(hx[0], num_x, atol=1e-7)
        np.testing.assert_allclose(hl[0], num_l, atol=1e-7)


def test_cell_covariance_against_monte_carlo():
    """Propagate pose noise and sonar noise through the inverse observation model
    m = p + r (cos(theta + b), sin(theta + b)); the sample covariance of m must match the
    linearised formula within 5 % (Frobenius, relative) for 200 000 samples."""
    rng = np.random.default_rng(1)
    pose = np.array([3.0, 4.0, 0.4])
    A = rng.normal(size=(3, 3)) * [0.2, 0.2, 0.02]
    cov_body = A @ A.T + np.diag([0.01, 0.01, 1e-4])
    m = np.array([8.0, 6.0])
    z = _g(pose, m)
    N = 200_000
    # gtsam's Pose2 covariance is in the body frame: perturb as pose (+) delta
    delta = rng.multivariate_normal(np.zeros(3), cov_body, size=N)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    xs = np.column_stack([pose[0] + c * delta[:, 0] - s * delta[:, 1],
                          pose[1] + s * delta[:, 0] + c * delta[:, 1], pose[2] + delta[:, 2]])
    b = z[0] + rng.normal(0, SIG_B, N)
    r = z[1] + rng.normal(0, SIG_R, N)
    ms = xs[:, :2] + r[:, None] * np.column_stack([np.cos(xs[:, 2] + b), np.sin(xs[:, 2] + b)])
    emp = np.cov(ms.T)
    pred = cell_covariance(pose, body_to_world(cov_body, pose[2]), m[None], SIG_B, SIG_R)[0]
    assert np.linalg.norm(emp - pred) / np.linalg.norm(pred) < 0.05


def _spd(rng, n=None):
    A = rng.normal(size=(n, 2, 2)) if n else rng.normal(size=(2, 2))
    return A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(2)


def test_ci_weight_maximises_the_determinant():
    rng = np.random.default_rng(2)
    I0, I1 = _spd(rng, 2000), _spd(rng, 2000)
    w = ci_weight(I0, I1)
    grid = np.linspace(0, 1, 201)
    dets = np.linalg.det(grid[None, :, None, None] * I0[:, None] +
                         (1 - grid)[None, :, None, None] * I1[:, None])
    best = np.linalg.det(covariance_intersection(I0, I1))
    assert np.all(best >= dets.max(axis=1) * (1 - 1e-9))
    assert np.all((w >= 0) & (w <= 1))
    assert ((w > 0) & (w < 1)).any(), "interior weights occur: not forced to 0 or 1"


def test_ci_properties():
    rng = np.random.default_rng(3)
    I0, I1 = _spd(rng, 500), _spd(rng, 500)
    F = covariance_intersection(I0, I1)
    np.testing.assert_allclose(F, np.swapaxes(F, -1, -2))
    assert np.all(np.linalg.eigvalsh(F) > 0)
    # no more confident than the sum of the two informations
    assert np.all(np.linalg.eigvalsh(I0 + I1 - F) >= -1e-9)
    # symmetric in its arguments
    np.testing.assert_allclose(covariance_intersection(I1, I0), F, rtol=1e-9, atol=1e-12)
    # equal inputs give the input back
    np.testing.assert_allclose(covariance_intersection(I0, I0), I0, rtol=1e-12)


PARAMS = VirtualMapParams(size=80.0, cell=2.0, sensor_range=7.5, prior_sigma=1.2,
                          sigma_range=SIG_R, sigma_bearing=SIG_B, landmark_radius=0.5,
                          refresh_rtol=0.1)


def test_exploration_ratio_of_one_pose_is_the_sensor_disc():
    vm = VirtualMap(PARAMS)
    vm.observe_occupancy(np.array([40.0, 40.0, 0.0]), np.empty((0, 2)))
    expected = np.pi * 7.5 ** 2 / 80.0 ** 2
    # cell quantisation: the disc's boundary crosses cells; one ring of cells of tolerance
    tol = 2 * np.pi * 7.5 * 2.0 / 80.0 ** 2
    assert abs(vm.exploration_ratio() - expected) < tol


def test_cells_in_range_and_occupancy_against_every_cell():
    """The cells in range of a point are, in increasing index order, every cell centre within
    sensor range and at least MIN_RANGE (a scan of the whole grid), inside the grid, on its edges
    and corners, and beyond it; a cell turns occupied exactly when a landmark lies within
    landmark_radius + half a cell of its centre, landmarks far away included."""
    from pipeline.mapping.virtual_map import LOGODDS_FREE, LOGODDS_OCC, MIN_RANGE
    vm = VirtualMap(PARAMS)
    rng = np.random.default_rng(4)
    pts = np.r_[rng.uniform(-3.0, 83.0, (300, 2)), [[0.0, 0.0], [80.0, 80.0], [40.0, 40.0],
                                                    [0.2, 79.9], [7.0, 40.0], [72.9, 12.0]]]
    for xy in pts:
        d = np.hypot(*(vm.centres - xy).T)
        want = np.flatnonzero((d <= PARAMS.sensor_range) & (d >= MIN_RANGE))
        np.testing.assert_array_equal(vm.cells_in_range(xy), want)
    landmarks = rng.uniform(0.0, 80.0, (40, 2))
    for xy in pts[:60]:
        vm = VirtualMap(PARAMS)
        idx = vm.observe_occupancy(np.r_[xy, 0.0], landmarks)
        near = np.hypot(*(vm.centres[idx, None] - landmarks[None]).transpose(2, 0, 1)).min(1)
        want = np.where(near <= PARAMS.landmark_radius + 0.5 * PARAMS.cell, LOGODDS_OCC,
                        LOGODDS_FREE)
        np.testing.assert_array_equal(vm.logodds[idx], want)


def test_cells_in_range_many_is_cells_in_range_of_each_point():
    """All points at once (inside the grid, on its edges and corners, beyond it, none): each
    point's cells, in its order, and nothing else."""
    vm = VirtualMap(PARAMS)
    rng = np.random.default_rng(5)
    pts = np.r_[rng.uniform(-3.0, 83.0, (200, 2)), [[0.0, 0.0], [80.0, 80.0], [40.0, 40.0],
                                                    [0.2, 79.9], [7.0, 40.0], [72.9, 12.0]]]
    cells, point = vm.cells_in_range_many(pts)
    assert np.all(np.diff(point) >= 0)
    for q, xy in enumerate(pts):
        np.testing.assert_array_equal(cells[point == q], vm.cells_in_range(xy))
    for none in (np.empty((0, 2)), np.array([[-30.0, -30.0]])):
        cells, point = vm.cells_in_range_many(none)
        assert len(cells) == len(point) == 0


def test_observed_cells_get_the_formula_covariance():
    vm = VirtualMap(PARAMS)
    pose, cov = np.array([40.0, 40.0, 0.3]), np.diag([0.04, 0.02, 1e-4])
    vm.observe_covariance(0, pose, cov)
    idx = vm.cells_in_range(pose)
    obs = cell_covariance(pose, body_to_world(cov, pose[2]), vm.centres[idx], SIG_B, SIG_R)
    expect = np.linalg.inv(covariance_intersection(np.tile(vm.prior_info, (len(idx), 1, 1)),
                                                   np.linalg.inv(obs)))
    np.testing.assert_allclose(vm.covariances(idx), expect, rtol=1e-9)
    # unobserved cells keep the prior
    far = vm.cell_of(np.array([5.0, 5.0]))
    np.testing.assert_allclose(vm.covariances(np.array([far]))[0], np.eye(2) * 1.44)


@pytest.mark.parametrize("rtol", [0.0, 0.1])
def test_incremental_equals_recomputation_after_a_loop_closure(rtol):
    """Observers fold in with their covariances at the time; then a 'loop closure' shrinks some of
    them. After refresh the map equals a recomputation from scratch: exactly for refresh_rtol 0;
    for the default rtol, cells whose observers changed by more than rtol are exact, the rest are
    within what rtol allows."""
    import dataclasses
    p = dataclasses.replace(PARAMS, refresh_rtol=rtol)
    rng = np.random.default_rng(4)
    poses = {o: np.array([10.0 + 2.0 * o, 40.0, 0.1 * o]) for o in range(20)}
    covs = {o: np.diag([0.01, 0.01, 1e-5]) * (1 + o) for o in range(20)}
    vm = VirtualMap(p)
    for o in range(20):
        vm.observe_covariance(o, poses[o], covs[o])
    # loop closure: late observers become much more certain, early ones barely change
    new = {o: covs[o] * (0.2 if o >= 12 else 1.0 - 0.01 * rng.uniform()) for o in range(20)}
    P = np.array([poses[o] for o in vm.observers])
    N = np.array([new[o] for o in vm.observers])
    vm.refresh(P, N)
    ref = VirtualMap(p)
    for o in range(20):
        ref.observe_covariance(o, poses[o], covs[o])
    ref.recompute(P, N)
    if rtol == 0.0:
        np.testing.assert_allclose(vm.info, ref.info, rtol=1e-12)
    else:
        np.testing.assert_allclose(vm.info, ref.info, rtol=0.05)
        late = np.unique(np.concatenate([vm.log_cells[vm.observers.index(o)]
                                         for o in range(12, 20)]))
        np.testing.assert_allclose(vm.info[late], ref.info[late], rtol=1e-12)


def test_episode_map_equals_recomputation_after_a_real_loop_closure(paper_world, paper_cfg):
    """A 3-robot episode on a paper map with refresh_rtol = 0: after a decision that follows a
    material SLAM update (loop closure or rendezvous), the incrementally kept virtual map equals
    the covariance layer recomputed from scratch with the current SLAM covariances."""
    import dataclasses

    from pipeline.mapping.slam import decode_pose_keys
    from pipeline.sim.episode import TeamEnv
    from tests.conftest import sim_with
    sim = sim_with(paper_cfg.sim, max_steps=120, sigma_max=1e9)
    sim = dataclasses.replace(sim, mapping=dataclasses.replace(sim.mapping, refresh_rtol=0.0))
    env = TeamEnv(paper_world, sim)
    ready, _ = env.reset(seed=4)
    rng = np.random.default_rng(4)
    checked = 0
    while True:
        goals = {}
        for r in ready:
            obs = env.observe(r)  # refreshes robot r's map
            if 0 < env.knowledge.material_step[0] >= env.t - 10:
                vm = env.knowledge.maps[r]
                poses, _ = env.knowledge.slam.estimate()
                flat = np.concatenate(poses)
                start = np.cumsum([0] + [len(p) for p in poses])
                rob, idx = decode_pose_keys(vm.observers)
                P = flat[start[rob] + idx]
                C = np.array([env.knowledge.slam.covariance(k) for k in vm.observers])
                ref = VirtualMap(vm.p)
                ref.observers, ref.log_cells = list(vm.observers), list(vm.log_cells)
                ref.recompute(P, C)
                assert vm.refresh(P, C) == 0  # observe() left nothing to refresh
                np.testing.assert_allclose(vm.info, ref.info, rtol=1e-9, atol=1e-12)
                checked += 1
            goals[r] = obs.frontiers.xy[int(rng.integers(len(obs.frontiers)))]
        ready, term, trunc, _ = env.step(goals)
        if term or trunc:
            break
    assert checked >= 1, "no material update happened in the episode"
