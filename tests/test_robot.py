"""Kinematics and sensor models against gtsam's Pose2 and the noise they claim."""

import gtsam
import numpy as np

from pipeline.sim.robot import NoiseSigmas, between, between1, compose, move, odometry, sonar

SIG = NoiseSigmas(0.05, np.deg2rad(0.5), 0.002, np.deg2rad(0.5), 0.1, 0.004)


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


def test_odometry_noise_has_the_stated_sigmas():
    rng = np.random.default_rng(1)
    a, b = np.zeros(3), np.array([1.0, 0.0, 0.0])
    z = np.array([odometry(a, b, SIG, rng) for _ in range(20000)]) - [1.0, 0.0, 0.0]
    np.testing.assert_allclose(z.std(axis=0), [SIG.odom_xy, SIG.odom_xy, SIG.odom_theta],
                               rtol=0.03)


def test_sonar_sees_only_within_range_with_stated_noise():
    rng = np.random.default_rng(2)
    lms = np.array([[3.0, 0.0], [0.0, 7.4], [8.0, 0.0]])
    out = [sonar(np.zeros(3), lms, 7.5, SIG, rng) for _ in range(5000)]
    assert all(list(ids) == [0, 1] for ids, _, _ in out)
    b = np.array([o[1] for o in out]) - [0.0, np.pi / 2]
    r = np.array([o[2] for o in out]) - [3.0, 7.4]
    np.testing.assert_allclose(b.std(axis=0), SIG.sonar_bearing, rtol=0.05)
    np.testing.assert_allclose(r.std(axis=0), SIG.sonar_range, rtol=0.05)
