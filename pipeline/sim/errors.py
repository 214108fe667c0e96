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
    """Errors of the current SLAM solution against ground truth."""
    slam, n = knowledge.slam, knowledge.n
    poses, lms = slam.estimate()
    truth_poses = [true_world.truth[r, :slam.n_poses[r]] for r in range(n)]
    ids = np.array(sorted(lms), int)
    est_lm = np.array([lms[j] for j in ids]).reshape(-1, 2)
    true_lm = true_world.world.landmarks[ids] if len(ids) else np.empty((0, 2))
    sigma = np.zeros(n)
    for r in range(n):
        local = knowledge.local_map(r)
        e = [poses[s][:k] - truth_poses[s][:k] for s, k in enumerate(local.n_poses) if k]
        mask = local.landmarks[ids] if len(ids) else np.zeros(0, bool)
        e.append(est_lm[mask] - true_lm[mask])
        sigma[r] = rms_position(np.concatenate([x[:, :2] for x in e]))
    cur_err = np.array([poses[r][-1] - truth_poses[r][-1] for r in range(n)])
    cur_err[:, 2] = wrap(cur_err[:, 2])
    return {
        "rmse_pose": rmse(np.concatenate(poses), np.concatenate(truth_poses)),
        "rmse_landmark": rmse(est_lm, true_lm),
        "sigma": sigma,                  # per robot: RMSE of its local map (poses + landmarks)
        "current_error": cur_err,        # per robot (ex, ey, etheta) of its newest pose
        "current_cov": slam.current_cov.copy(),
    }
