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

from pipeline.geometry import between, between1, wrap, wrap1
from pipeline.noise import NoiseModel


def move(pose: np.ndarray, turn: float, distance: float) -> np.ndarray:
    """Turn by `turn` rad, then advance `distance` m along the new heading."""
    th = wrap1(pose[2] + turn)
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
        z[2] = wrap1(z[2])
        return z
    th = z[2] + noise.draw1(noise.gyro_bound, u[2])
    w = noise.draw1(a, u[0])
    return np.array([z[0] + w * math.cos(th), z[1] + w * math.sin(th),
                     wrap1(th)])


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
