"""Kinematics and sensor models against gtsam's Pose2 and the noise they claim."""

import gtsam
import numpy as np

from pipeline.noise import clipped_std
from pipeline.geometry import between, between1, compose
from pipeline.sim.robot import move, odometry, rendezvous, sonar
from tests.conftest import noise_with

SIG = noise_with()                                       # the authors' model: 95 % bounds
HARSH = noise_with(per_bound=1.0, clip=False, isotropic=True)


def test_between_and_compose_match_gtsam():
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, b = rng.uniform(-5, 5, 3), rng.uniform(-5, 5, 3)
        ga, gb = gtsam.Pose2(*a), gtsam.Pose2(*b)
        rel = ga.between(gb)
        np.testing.assert_allclose(between(a, b), [rel.x(), rel.y(), rel.theta()], atol=1e-12)
        np.testing.assert_allclose(between1(a, b), [rel.x(), rel.y(), rel.theta()], atol=1e-12)
        c = ga.compose(gb)
        np.testing.assert_allclose(compose(a, b), [c.x(), c.y(), c.theta()], atol=1e-12)


def test_move_turns_then_advances():
    p = move(np.array([1.0, 2.0, 0.0]), np.pi / 2, 1.0)
    np.testing.assert_allclose(p, [1.0, 3.0, np.pi / 2], atol=1e-12)


def test_clipped_std_against_sampling():
    z = np.clip(np.random.default_rng(0).standard_normal(400_000), -1.96, 1.96)
    assert abs(clipped_std(1.96) - z.std()) < 3e-3
    assert abs(clipped_std(1.96) - 0.9555) < 1e-3
    assert clipped_std(float("inf")) == 1.0


def test_odometry_noise_along_the_heading_within_its_bounds():
    """The authors' model: translation noise along the noisy heading only, each draw within its
    95 % bound, standard deviations those the SLAM factor claims (x, theta), none laterally."""
    rng = np.random.default_rng(1)
    turn = np.deg2rad(10.0)
    a, b = np.zeros(3), move(np.zeros(3), turn, 1.0)
    z = np.array([odometry(a, b, 1.0, SIG, rng) for _ in range(20000)])
    # the factor's error, truth in the measurement's frame (gtsam's between(z, truth))
    e = between(z, between1(a, b))
    th_err = -e[:, 2]
    assert np.abs(th_err).max() <= SIG.gyro_bound + 1e-12
    along, lateral = -e[:, 0], e[:, 1]
    assert np.abs(lateral).max() < 1e-12
    assert np.abs(along).max() <= SIG.accel(1.0) + 1e-12
    np.testing.assert_allclose([along.std(), th_err.std()], SIG.odometry_sigmas(1.0)[[0, 2]],
                               rtol=0.03)
    assert SIG.odometry_sigmas(1.0)[1] == SIG.floor_xy
    # a turn in place has no translation noise at all, and a factor sigma of the floor on x, y
    spin = move(np.zeros(3), turn, 0.0)
    z0 = np.array([odometry(a, spin, 0.0, SIG, rng) for _ in range(200)])
    assert np.abs(z0[:, :2]).max() == 0.0
    np.testing.assert_allclose(SIG.odometry_sigmas(0.0)[:2], SIG.floor_xy)


def test_harsh_odometry_noise_has_the_bounds_as_sigmas():
    rng = np.random.default_rng(1)
    a, b = np.zeros(3), np.array([1.0, 0.0, 0.0])
    z = np.array([odometry(a, b, 1.0, HARSH, rng) for _ in range(20000)]) - [1.0, 0.0, 0.0]
    np.testing.assert_allclose(z.std(axis=0), [0.05, 0.05, np.deg2rad(0.5)], rtol=0.03)
    np.testing.assert_allclose(HARSH.odometry_sigmas(1.0), [0.05, 0.05, np.deg2rad(0.5)])


def test_rendezvous_noise_within_bounds_with_claimed_std():
    rng = np.random.default_rng(3)
    poses = np.array([[0.0, 0.0, 0.3], [3.0, 1.0, -0.2]])
    truth = between(poses[0], poses[1])
    z = np.array([rendezvous(poses, 7.5, SIG, rng, 0)[1][0] for _ in range(20000)]) - truth
    bounds = [SIG.rdv_xy_bound, SIG.rdv_xy_bound, SIG.rdv_theta_bound]
    assert (np.abs(z) <= np.array(bounds) + 1e-12).all()
    np.testing.assert_allclose(z.std(axis=0), SIG.rendezvous_sigmas(), rtol=0.03)


def test_sonar_sees_only_within_range_with_stated_noise():
    rng = np.random.default_rng(2)
    lms = np.array([[3.0, 0.0], [0.0, 7.4], [8.0, 0.0]])
    out = [sonar(np.zeros(3), lms, 7.5, SIG, rng) for _ in range(5000)]
    assert all(list(ids) == [0, 1] for ids, _, _ in out)
    b = np.array([o[1] for o in out]) - [0.0, np.pi / 2]
    r = np.array([o[2] for o in out]) - [3.0, 7.4]
    sig_b, sig_r = SIG.bearing_range_sigmas()
    np.testing.assert_allclose(b.std(axis=0), sig_b, rtol=0.05)
    np.testing.assert_allclose(r.std(axis=0), sig_r, rtol=0.05)
    assert np.abs(b).max() <= SIG.bearing_bound + 1e-12 and np.abs(r).max() <= SIG.range_bound


def test_fast_helpers_equal_numpy_bit_for_bit():
    """`norms`, `clip` and `NoiseModel.draw1` are the hot-path forms of np.linalg.norm(axis=-1),
    np.clip and `draw`: the same values bit for bit, NaN included."""
    from pipeline.geometry import clip, norms
    rng = np.random.default_rng(3)
    for shape in [(7, 2), (40, 5, 2), (300, 3)]:
        v = rng.normal(size=shape) * rng.choice([1e-4, 1.0, 1e4])
        assert np.array_equal(norms(v), np.linalg.norm(v, axis=-1))
    v = np.r_[rng.normal(size=50) * 3, np.nan, -np.inf, np.inf]
    assert np.array_equal(clip(v, -1.0, 1.0), np.clip(v, -1.0, 1.0), equal_nan=True)
    ij = rng.integers(-5, 30, size=(20, 2))
    got = clip(ij, 0, 19)
    assert got.dtype == ij.dtype and np.array_equal(got, np.clip(ij, 0, 19))
    for noise in (SIG, noise_with(clip=False)):
        for z in [*rng.normal(size=200) * 2, 0.0, -0.0, 5.0, -5.0]:
            assert noise.draw1(noise.gyro_bound, z) == float(noise.draw(noise.gyro_bound, z))
