"""Measurement against the truth: how far the team's estimates are from the ground truth.

Only the episode's bookkeeping reads this (termination by sigma_max, rewards, metrics); no policy
does. sigma_t of robot r is the RMSE of robot r's local map: the position errors of every pose it
knows (its own and its teammates' up to their newest message) and of every landmark it knows.
"""

import numpy as np

from pipeline.geometry import wrap
from pipeline.sim.knowledge import TeamKnowledge
from pipeline.sim.truth import TrueWorld


def rms_position(diff: np.ndarray) -> float:
    """Root mean square of the position part (first two columns) of error rows (k, >=2); NaN
    for no rows."""
    if len(diff) == 0:
        return float("nan")
    d = np.asarray(diff)[..., :2]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))


def rmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Position RMSE of matched rows (..., >=2); NaN for no rows."""
    if len(estimate) == 0:
        return float("nan")
    return rms_position(np.asarray(estimate)[..., :2] - np.asarray(truth)[..., :2])


def errors(knowledge: TeamKnowledge, true_world: TrueWorld) -> dict:
    """Errors of the current SLAM solution against ground truth.

    With one joint graph: the team's RMSE over every pose and landmark of it. With per-robot
    estimators: pose RMSE over the union of each robot's estimate of its own trajectory,
    landmark RMSE over every (robot, landmark it observed itself) pair, in that robot's
    estimate; sigma_t and the current pose's error and covariance of robot r from r's own
    estimator."""
    if knowledge.per_robot:
        return _per_robot_errors(knowledge, true_world)
    slam, n = knowledge.slam, knowledge.n
    poses, lms = slam.estimate()
    truth_poses = [true_world.truth[r, :slam.n_poses[r]] for r in range(n)]
    ids = np.array(sorted(lms), int)
    est_lm = np.array([lms[j] for j in ids]).reshape(-1, 2)
    true_lm = true_world.world.landmarks[ids] if len(ids) else np.empty((0, 2))
    sigma = np.zeros(n)
    for r in range(n):
        local = knowledge.local_map(r)
        sigma[r] = _local_rmse(poses, truth_poses, local.n_poses,
                               est_lm[local.landmarks[ids]] if len(ids) else est_lm,
                               true_lm[local.landmarks[ids]] if len(ids) else true_lm)
    cur_err = np.array([poses[r][-1] - truth_poses[r][-1] for r in range(n)])
    cur_err[:, 2] = wrap(cur_err[:, 2])
    return {
        "rmse_pose": rmse(np.concatenate(poses), np.concatenate(truth_poses)),
        "rmse_landmark": rmse(est_lm, true_lm),
        "sigma": sigma,                  # per robot: RMSE of its local map (poses + landmarks)
        "current_error": cur_err,        # per robot (ex, ey, etheta) of its newest pose
        "current_cov": slam.current_cov.copy(),
    }


def _local_rmse(poses, truth_poses, n_poses, est_lm, true_lm) -> float:
    """RMSE of the poses of each robot up to n_poses[s] and of the given landmarks."""
    e = [poses[s][:k] - truth_poses[s][:k] for s, k in enumerate(n_poses) if k]
    e.append(est_lm - true_lm)
    return rms_position(np.concatenate([x[:, :2] for x in e]))


def _per_robot_errors(knowledge: TeamKnowledge, true_world: TrueWorld) -> dict:
    n, landmarks = knowledge.n, true_world.world.landmarks
    sigma, own, own_truth, cur_err = np.zeros(n), [], [], np.zeros((n, 3))
    lm_err = []
    for r in range(n):
        slam = knowledge.estimator(r)
        poses, lms = slam.estimate()
        truth_poses = [true_world.truth[s, :slam.n_poses[s]] for s in range(n)]
        ids = np.array(sorted(lms), int)
        est_lm = np.array([lms[j] for j in ids]).reshape(-1, 2)
        sigma[r] = _local_rmse(poses, truth_poses, slam.n_poses, est_lm,
                               landmarks[ids] if len(ids) else np.empty((0, 2)))
        own.append(poses[r])
        own_truth.append(truth_poses[r])
        cur_err[r] = poses[r][-1] - truth_poses[r][-1]
        mine = ids[knowledge.seen[r, ids]] if len(ids) else ids
        lm_err.append(np.array([lms[j] for j in mine]).reshape(-1, 2) - landmarks[mine])
    cur_err[:, 2] = wrap(cur_err[:, 2])
    return {
        "rmse_pose": rmse(np.concatenate(own), np.concatenate(own_truth)),
        "rmse_landmark": rms_position(np.concatenate(lm_err)),
        "sigma": sigma,
        "current_error": cur_err,
        "current_cov": knowledge.believed_covariances().copy(),
    }
