"""Planar geometry shared by every layer: angle wrapping, Pose2 arithmetic on arrays, frame changes
of covariances and closed-form 2x2 inverses. Pure numpy, no state.

Poses are (x, y, heading) in the world frame; `between` and `compose` follow gtsam's Pose2.
"""

import math

import numpy as np


def wrap(a):
    """Angles wrapped to [-pi, pi), elementwise."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def wrap1(a: float) -> float:
    """`wrap` for one angle, in scalar arithmetic (the per-step hot path)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The pose of b in the frame of a (as gtsam's Pose2.between), for (..., 3) arrays."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(b[..., 2] - a[..., 2])], axis=-1)


def between1(a, b) -> np.ndarray:
    """`between` for two single poses, in scalar arithmetic."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap1(b[2] - a[2])])


def compose(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    """a ⊕ d: the pose d given in the frame of a, in the world frame (gtsam's Pose2.compose)."""
    a, d = np.asarray(a, float), np.asarray(d, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * d[..., 0] - s * d[..., 1],
                     a[..., 1] + s * d[..., 0] + c * d[..., 1],
                     wrap(a[..., 2] + d[..., 2])], axis=-1)


def body_to_world(cov_body: np.ndarray, theta) -> np.ndarray:
    """Pose2 covariances in gtsam's body-frame tangent space, expressed in world (x, y, theta);
    (3, 3) with a scalar theta, or (K, 3, 3) with (K,) thetas."""
    theta = np.asarray(theta, float)
    c, s = np.cos(theta), np.sin(theta)
    J = np.zeros(theta.shape + (3, 3))
    J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1] = c, -s, s, c
    J[..., 2, 2] = 1.0
    return J @ cov_body @ np.swapaxes(J, -1, -2)


def norms(v) -> np.ndarray:
    """Euclidean norms along the last axis: `np.linalg.norm(v, axis=-1)` bit for bit (the same
    squares, sum and square root) without its dispatch, for the per-step and per-decision paths."""
    v = np.asarray(v, float)
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def clip(v, lo, hi):
    """`np.clip(v, lo, hi)` (NaN kept) as two ufunc calls, under half of its call cost."""
    return np.minimum(np.maximum(v, lo), hi)


def det2(m: np.ndarray) -> np.ndarray:
    """Determinants of (..., 2, 2) matrices."""
    return m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]


def inv2(m: np.ndarray) -> np.ndarray:
    """Inverses of (..., 2, 2) matrices in closed form."""
    d = det2(m)
    out = np.empty_like(m)
    out[..., 0, 0] = m[..., 1, 1] / d
    out[..., 1, 1] = m[..., 0, 0] / d
    out[..., 0, 1] = -m[..., 0, 1] / d
    out[..., 1, 0] = -m[..., 1, 0] / d
    return out
