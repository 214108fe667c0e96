"""Artificial-potential-field local planner under the robot's motion constraints.

The potential at a point p is a conic attraction to the goal plus Khatib repulsion terms from every
landmark obstacle, the four walls and the teammates inside their influence distances:

    U(p) = k_att |p - g| + sum_o  k_rep/2 (1/rho_o(p) - 1/rho_0)^2   for rho_o(p) < rho_0

with rho_o the distance to obstacle o's surface. The robot cannot follow -grad U freely (it moves
1 m along its heading and turns at most 15 degrees per step), so the planner descends U over the
moves it can make: it scores `candidates` headings spread over [-max_turn, +max_turn], drops the
ones whose next position is unsafe (inside an obstacle's safety margin, a teammate's or out of the
area), and takes the lowest potential. If every move is unsafe it turns in place by the full turn
toward the best heading. All candidates and obstacles are scored in one vectorised pass.

Local minima are handled by the caller's progress monitor (`ProgressMonitor`): a robot whose best
distance to its goal has not improved by `progress_min` within `stuck_steps` steps is "stuck".
"""

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from pipeline.geometry import wrap


@dataclass(frozen=True)
class ApfParams:
    attraction: float        # k_att
    repulsion: float         # k_rep
    influence: float         # rho_0 for landmarks, m from the obstacle surface
    wall_influence: float    # rho_0 for the walls, m
    robot_influence: float   # rho_0 for teammates, m between centres
    safety_margin: float     # minimum clearance to an obstacle surface or wall after a move, m
    robot_clearance: float   # minimum distance between robot centres after a move, m
    candidates: int          # headings scored per step (odd, so "straight on" is one of them)
    max_turn: float          # rad per step
    step_length: float       # m per step


def _repulsion(rho: np.ndarray, rho0: float, k: float) -> np.ndarray:
    rho = np.maximum(rho, 1e-3)
    u = 0.5 * k * (1.0 / rho - 1.0 / rho0) ** 2
    return np.where(rho < rho0, u, 0.0)


@lru_cache(maxsize=32)
def _turns(max_turn: float, candidates: int) -> np.ndarray:
    return np.linspace(-max_turn, max_turn, candidates)


def _score(points: np.ndarray, goal: np.ndarray, landmarks: np.ndarray, radius: float,
           size: float, others: np.ndarray, p: ApfParams) -> tuple[np.ndarray, np.ndarray]:
    """(potential U, safe) at each of `points` (K, 2); obstacles beyond every influence and safety
    distance of all points should be left out by the caller (they contribute nothing)."""
    u = p.attraction * np.hypot(points[:, 0] - goal[0], points[:, 1] - goal[1])
    safe = np.all((points >= p.safety_margin) & (points <= size - p.safety_margin), axis=1)
    if len(landmarks):
        rho = np.hypot(points[:, None, 0] - landmarks[None, :, 0],
                       points[:, None, 1] - landmarks[None, :, 1]) - radius
        u = u + _repulsion(rho, p.influence, p.repulsion).sum(axis=1)
        safe &= rho.min(axis=1) >= p.safety_margin
    walls = np.concatenate([points, size - points], axis=1)  # distance to the 4 walls
    u = u + _repulsion(walls, p.wall_influence, p.repulsion).sum(axis=1)
    if len(others):
        d = np.hypot(points[:, None, 0] - others[None, :, 0], points[:, None, 1] - others[None, :, 1])
        u = u + _repulsion(d, p.robot_influence, p.repulsion).sum(axis=1)
        safe &= d.min(axis=1) >= p.robot_clearance
    return u, safe


def plan(pose: np.ndarray, goal: np.ndarray, landmarks: np.ndarray, radius: float, size: float,
         others: np.ndarray, p: ApfParams) -> tuple[float, float]:
    """The next (turn, distance) for a robot at `pose` heading for `goal`.

    `others` are the teammates' positions (k, 2). The turn is within [-max_turn, max_turn] and the
    distance is `step_length`, or 0 when the robot must turn in place.
    """
    turns = _turns(p.max_turn, p.candidates)
    th = pose[2] + turns
    pts = np.column_stack([pose[0] + p.step_length * np.cos(th),
                           pose[1] + p.step_length * np.sin(th)])
    # only obstacles that can matter after one step enter the vectorised scoring
    reach = p.step_length + radius + max(p.influence, p.safety_margin)
    if len(landmarks):
        near = np.hypot(landmarks[:, 0] - pose[0], landmarks[:, 1] - pose[1]) < reach
        landmarks = landmarks[near]
    if len(others):
        near = np.hypot(others[:, 0] - pose[0], others[:, 1] - pose[1]) < (
            p.step_length + max(p.robot_influence, p.robot_clearance))
        others = others[near]
    u, safe = _score(pts, goal, landmarks, radius, size, others, p)
    if safe.any():
        i = int(np.argmin(np.where(safe, u, np.inf)))
        return float(turns[i]), p.step_length
    # Every move is blocked: turn in place toward the goal.
    want = math.atan2(goal[1] - pose[1], goal[0] - pose[0])
    return float(np.sign(wrap(want - pose[2])) or 1.0) * p.max_turn, 0.0


class ProgressMonitor:
    """Flags a robot as stuck when it stops getting closer to its goal."""

    def __init__(self, stuck_steps: int, progress_min: float):
        self.stuck_steps = stuck_steps
        self.progress_min = progress_min
        self.best = np.inf
        self.since = 0

    def reset(self, distance: float) -> None:
        self.best = distance
        self.since = 0

    def update(self, distance: float) -> bool:
        """Record the distance to the goal after a step; True when the robot is stuck."""
        if distance < self.best - self.progress_min:
            self.best = distance
            self.since = 0
        else:
            self.since += 1
        return self.since >= self.stuck_steps
