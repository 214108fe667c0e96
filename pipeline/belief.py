"""A ground truth drawn from what the team believes (library code: no file I/O).

A lookahead rollout that starts from the episode's own ground truth knows how wrong the team's
estimate is right now, which no policy can know. `resample_truth` replaces that truth by one drawn
from the team's SLAM posterior: every pose and every landmark the joint graph holds is set to the
estimate moved by one joint draw of the Gaussian posterior (the graph linearised at the estimate,
the same approximation gtsam's `Marginals` makes), so the team's errors from then on are as likely
as its covariances say, and the landmarks it has not seen stay where the map has them. The
estimate, the virtual map and everything the robots know stay as they are.

`posterior_sample` is the draw; its covariance is gtsam's joint marginal covariance
(`tests/test_belief.py`).
"""

import dataclasses

import gtsam
import numpy as np
from scipy.linalg import solve_triangular

from pipeline.mapping.slam import TeamSlam, landmark_key, pose_key


def _keys(slam: TeamSlam) -> tuple[list[int], list[int]]:
    """Every variable of the graph, in the draw's order: robot by robot each pose by index, then
    the landmarks by id; and each variable's dimension."""
    keys = [pose_key(r, i) for r in range(slam.n) for i in range(slam.n_poses[r])]
    dims = [3] * len(keys)
    keys += [landmark_key(j) for j in sorted(slam.landmarks)]
    dims += [2] * len(slam.landmarks)
    return keys, dims


def posterior_information(slam: TeamSlam, values: gtsam.Values | None = None
                          ) -> tuple[np.ndarray, list[int], list[int]]:
    """The dense information matrix of the graph linearised at the current estimate (`values`,
    when the caller has it already), over the tangent spaces of `_keys` in their order (Pose2
    [x, y, theta] in its own frame, Point2), with the keys and their dimensions."""
    keys, dims = _keys(slam)
    ordering = gtsam.Ordering()
    for k in keys:
        ordering.push_back(k)
    if values is None:
        values = slam.isam.calculateEstimate()
    linear = slam.isam.getFactorsUnsafe().linearize(values)
    info, _ = linear.hessian(ordering)
    return info, keys, dims


def tangent_draws(info: np.ndarray, rng: np.random.Generator, size: int) -> np.ndarray:
    """(size, N) draws of xi ~ N(0, info⁻¹): with info = C Cᵀ (Cholesky), xi = C⁻ᵀ z."""
    chol = np.linalg.cholesky(info)
    z = rng.standard_normal((len(info), size))
    return solve_triangular(chol.T, z, lower=False).T


def posterior_sample(slam: TeamSlam, rng: np.random.Generator
                     ) -> tuple[list[np.ndarray], dict[int, np.ndarray]]:
    """One joint draw of every pose (per robot, (n_i, 3)) and landmark ({id: (2,)}) from the
    Gaussian posterior of `slam` at its estimate: the estimate retracted by xi ~ N(0, Λ⁻¹)."""
    values = slam.isam.calculateEstimate()
    info, _, dims = posterior_information(slam, values)
    xi = tangent_draws(info, rng, 1)[0]
    poses, row = [], 0
    for r in range(slam.n):
        out = np.empty((slam.n_poses[r], 3))
        for i in range(slam.n_poses[r]):
            p = values.atPose2(pose_key(r, i)).retract(xi[row:row + 3])
            out[i] = (p.x(), p.y(), p.theta())
            row += 3
        poses.append(out)
    landmarks = {}
    for j in sorted(slam.landmarks):
        landmarks[j] = values.atPoint2(landmark_key(j)) + xi[row:row + 2]
        row += 2
    assert row == sum(dims)
    return poses, landmarks


def resample_truth(env, rng: np.random.Generator) -> None:
    """Set `env`'s (a `TeamEnv` with one joint graph) ground truth so far to a draw from the
    team's posterior (`posterior_sample`): each robot's trajectory, and the landmarks the graph
    holds. The episode's errors are measured against it from now on."""
    slam = env.knowledge.slam
    if slam is None:
        raise ValueError("resample_truth needs the joint graph (perfect communication)")
    poses, landmarks = posterior_sample(slam, rng)
    tw = env.true_world
    for r, p in enumerate(poses):
        if len(p) != tw.t + 1:
            raise ValueError(f"robot {r} has {len(p)} poses in the graph at step {tw.t}")
        tw.truth[r, :len(p)] = p
    moved = tw.world.landmarks.copy()
    for j, xy in landmarks.items():
        moved[j] = xy
    tw.world = dataclasses.replace(tw.world, landmarks=moved)
    env.last_errors = env.errors()
