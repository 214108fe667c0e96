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
