"""Kinematics, dead-reckoning noise, sonar and rendezvous sensing (ground truth side).

Poses are (x, y, heading) arrays in the world frame. A robot turns by at most `max_turn` and then
moves `step_length` along its new heading (or, as an escape when every move is blocked, turns in
place). Measurements are drawn from seeded generators; every function here is pure.

Noise streams are laid out so that paired comparisons see the same noise: each robot has its own
generator per sensor, and each step draws a fixed number of variates whatever is observed (sonar
noise for every landmark, rendezvous noise for every teammate), so the noise of robot r at step t
does not depend on which method drove the team there.
"""

import math

import numpy as np

from pipeline.noise import NoiseModel


def wrap(a):
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The pose of b in the frame of a (as gtsam's Pose2.between), for (..., 3) arrays."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(b[..., 2] - a[..., 2])], axis=-1)


def compose(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    """a ⊕ d: the pose d given in the frame of a, in the world frame (gtsam's Pose2.compose)."""
    a, d = np.asarray(a, float), np.asarray(d, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * d[..., 0] - s * d[..., 1],
                     a[..., 1] + s * d[..., 0] + c * d[..., 1],
                     wrap(a[..., 2] + d[..., 2])], axis=-1)


def between1(a, b) -> np.ndarray:
    """`between` for two single poses, in scalar arithmetic (the per-step hot path)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    dth = (b[2] - a[2] + math.pi) % (2.0 * math.pi) - math.pi
    return np.array([c * dx + s * dy, -s * dx + c * dy, dth])


def move(pose: np.ndarray, turn: float, distance: float) -> np.ndarray:
    """Turn by `turn` rad, then advance `distance` m along the new heading."""
    th = (pose[2] + turn + math.pi) % (2.0 * math.pi) - math.pi
    return np.array([pose[0] + distance * math.cos(th), pose[1] + distance * math.sin(th), th])


def odometry(prev: np.ndarray, new: np.ndarray, distance: float, noise: NoiseModel,
             rng: np.random.Generator) -> np.ndarray:
    """Noisy relative motion prev -> new in prev's frame, for a step of commanded `distance` m
    (`pipeline.noise`: gyro on the heading change; accelerometer along the noisy heading, or on
    body x and y with `isotropic`). Three variates are drawn every step."""
    u = rng.standard_normal(3)
    z = between1(prev, new)
    a = noise.accel(distance)
    if noise.isotropic:
        z += noise.draw(np.array([a, a, noise.gyro_bound]), u)
        z[2] = (z[2] + math.pi) % (2.0 * math.pi) - math.pi
        return z
    th = z[2] + float(noise.draw(noise.gyro_bound, u[2]))
    w = float(noise.draw(a, u[0]))
    return np.array([z[0] + w * math.cos(th), z[1] + w * math.sin(th),
                     (th + math.pi) % (2.0 * math.pi) - math.pi])


def sonar(pose: np.ndarray, landmarks: np.ndarray, max_range: float, noise: NoiseModel,
          rng: np.random.Generator):
    """Bearing-range to every landmark within `max_range`: (ids, bearings, ranges).

    Noise for all landmarks is drawn every call so the stream does not depend on what is seen.
    """
    u = rng.standard_normal((len(landmarks), 2))
    if len(landmarks) == 0:
        return np.empty(0, int), np.empty(0), np.empty(0)
    d = landmarks - pose[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    ids = np.flatnonzero(r <= max_range)
    bearing = wrap(np.arctan2(d[ids, 1], d[ids, 0]) - pose[2]
                   + noise.draw(noise.bearing_bound, u[ids, 0]))
    rng_m = r[ids] + noise.draw(noise.range_bound, u[ids, 1])
    return ids, bearing, rng_m


def rendezvous(poses: np.ndarray, max_range: float, noise: NoiseModel, rng: np.random.Generator,
               observer: int):
    """Relative poses of the teammates within `max_range` of robot `observer`, in its frame.

    Returns (ids, measurements (k, 3)); noise for every teammate is drawn each call.
    """
    n = len(poses)
    u = noise.draw(np.array([noise.rdv_xy_bound, noise.rdv_xy_bound, noise.rdv_theta_bound]),
                   rng.standard_normal((n, 3)))
    d = np.hypot(*(poses[:, :2] - poses[observer, :2]).T)
    ids = np.flatnonzero((d <= max_range) & (np.arange(n) != observer))
    z = between(poses[observer], poses[ids]) + u[ids]
    z[:, 2] = wrap(z[:, 2])
    return ids, z
