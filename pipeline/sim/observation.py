"""What a robot knows when it decides: the observation every policy reads, and nothing else.

A policy is any object with `choose(obs: Observation) -> int`, the index of a frontier in
`obs.frontiers` (allowed by `obs.frontiers.allowed`); it may have `reset(seed: int)`, called with
the episode seed before the first decision. Everything in the observation comes from the deciding
robot's own knowledge (its SLAM estimate, the teammates' messages it received, its virtual map):
never the ground truth.
"""

from dataclasses import dataclass

import numpy as np

from pipeline.mapping.frontiers import Frontiers
from pipeline.mapping.graph import ExplorationGraph
from pipeline.mapping.virtual_map import VirtualMapView
from pipeline.noise import NoiseModel


@dataclass(frozen=True)
class Observation:
    robot: int
    graph: ExplorationGraph     # the exploration graph (the learned policy's input)
    frontiers: Frontiers        # the candidate goals, in action order, with the action mask
    pose: np.ndarray            # (3,) current pose estimate (world frame)
    pose_cov: np.ndarray        # (3, 3) its marginal covariance (gtsam body frame)
    eta: float                  # exploration ratio of the robot's virtual map
    landmark_ids: np.ndarray    # (m,) the landmarks the robot knows
    landmark_xy: np.ndarray     # (m, 2) their estimates, m
    landmark_cov: np.ndarray    # (m, 2, 2) their marginal covariances, m^2
    teammate_goals: np.ndarray  # (k, 2) current goals of the teammates it has heard of
    virtual_map: VirtualMapView  # the robot's virtual map, read-only
    noise: NoiseModel           # the sensors' noise model
    sensor_range: float         # sonar range, m
    step_length: float          # metres per simulation step
    map_sd: float = float("nan")  # its local map's expected RMSE under its covariances, m
                                  # (`expected_map_rmse`)


def expected_map_rmse(n_poses: np.ndarray, pose_covs: dict[int, np.ndarray], robot: int,
                      current_cov: np.ndarray, landmark_cov: np.ndarray) -> float:
    """The RMSE a robot expects of its local map, from its marginal covariances alone:
    sqrt(E[sigma^2]) with sigma the position RMSE over every pose it knows and every landmark
    (`pipeline.sim.errors`), E[|e|^2] of a variable the trace of its position covariance.

    n_poses (n,): the poses it knows of each robot; pose_covs: robot -> (k, 3, 3) covariances of
    that robot's graph vertices (keyframes and a teammate's newest pose), which stand for all of
    the robot's poses (their mean trace times n_poses); `robot`'s own newest pose, current_cov
    (3, 3), is one of its vertices; landmark_cov (m, 2, 2). NaN when it knows nothing.
    """
    total, count = 0.0, 0
    for s, n in enumerate(np.asarray(n_poses, int).tolist()):
        if n == 0:
            continue
        c = pose_covs.get(s, np.empty((0, 3, 3)))
        tr = c[:, 0, 0] + c[:, 1, 1]
        if s == robot:
            tr = np.r_[tr, current_cov[0, 0] + current_cov[1, 1]]
        if len(tr) == 0:
            continue
        total += n * float(tr.mean())
        count += n
    lm = np.asarray(landmark_cov).reshape(-1, 2, 2)
    total += float((lm[:, 0, 0] + lm[:, 1, 1]).sum())
    count += len(lm)
    return float(np.sqrt(total / count)) if count else float("nan")
