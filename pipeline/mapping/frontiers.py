"""Frontiers: the candidate goals of a decision, of three types (the paper's §III).

  - exploration: on the explored/unexplored border near the robot's latest position, clustered to
    one per block of cells and bounded in number;
  - revisiting: a free point near a previously seen landmark, from which it is observable (only
    for landmarks at least `revisit_min_distance` from the robot);
  - rendezvous: a teammate's current goal, as far as the robot knows it.

None lies in the boundary band, within `clearance` of a known landmark's surface, or nearer than
`min_distance` to the robot. Each carries its type, what it belongs to (block, landmark id or
teammate id) and the covariance of the nearest virtual-map cell.

The action mask (the paper's binary vector over frontiers, `Frontiers.allowed`) forbids an
exploration frontier within `claim_radius` of a teammate's current goal, as far as the robot
knows it: a teammate is already on its way to explore there (the rendezvous frontier still offers
the spot when meeting is the point). When that would forbid everything, everything is allowed.
"""

from dataclasses import dataclass

import numpy as np

from pipeline.geometry import norms
from pipeline.mapping.virtual_map import VirtualMap

EXPLORATION, REVISIT, RENDEZVOUS = 0, 1, 2
TYPE_NAMES = ("exploration", "revisit", "rendezvous")
# the directions a revisiting frontier is tried in around its landmark, the robot-facing one first
REVISIT_TURNS = np.deg2rad([0, 45, -45, 90, -90, 135, -135, 180])


@dataclass(frozen=True)
class FrontierParams:
    boundary_band: float
    landmark_radius: float
    clearance: float
    min_distance: float
    cluster_cells: int
    max_exploration: int
    revisit_distance: float
    max_revisit: int
    claim_radius: float
    revisit_min_distance: float


@dataclass
class Frontiers:
    xy: np.ndarray      # (F, 2)
    kind: np.ndarray    # (F,) EXPLORATION / REVISIT / RENDEZVOUS
    owner: np.ndarray   # (F,) block index, landmark id or teammate id
    cov: np.ndarray     # (F, 2, 2) covariance of the nearest virtual-map cell
    allowed: np.ndarray  # (F,) bool, the action mask

    def __len__(self) -> int:
        return len(self.xy)


def _valid(xy: np.ndarray, size: float, landmarks: np.ndarray, robot_xy: np.ndarray,
           p: FrontierParams) -> np.ndarray:
    """Per point of `xy` (k, 2): outside the boundary band, clear of every known landmark and
    at least `min_distance` from the robot. Point by point, so one call serves every kind."""
    ok = np.all((xy >= p.boundary_band) & (xy <= size - p.boundary_band), axis=1)
    if len(landmarks):
        d = norms(xy[:, None] - landmarks[None]).min(axis=1)
        ok &= d >= p.landmark_radius + p.clearance
    ok &= norms(xy - robot_xy) >= p.min_distance
    return ok


def border_cells(vm: VirtualMap) -> np.ndarray:
    """Flat indices of the free explored cells with an unexplored 4-neighbour (none beyond the
    map): where exploration frontiers can lie."""
    n = vm.nx
    explored = vm.explored().reshape(n, n)
    free = (vm.logodds < 0).reshape(n, n) & explored
    unexplored = ~explored
    touches = np.zeros_like(unexplored)
    touches[1:] |= unexplored[:-1]
    touches[:-1] |= unexplored[1:]
    touches[:, 1:] |= unexplored[:, :-1]
    touches[:, :-1] |= unexplored[:, 1:]
    return np.flatnonzero((free & touches).ravel())


def exploration_frontiers(vm: VirtualMap, idx: np.ndarray, robot_xy: np.ndarray,
                          p: FrontierParams) -> tuple[np.ndarray, np.ndarray]:
    """(xy (k, 2), block ids (k,)) of the valid border cells `idx` clustered, one per block of
    cells (the cell nearest its block's mean), nearest to the robot first."""
    if len(idx) == 0:
        return np.empty((0, 2)), np.empty(0, int)
    n = vm.nx
    xy = vm.centres[idx]
    ij = np.stack([idx // n, idx % n], axis=1) // p.cluster_cells
    nb = -(-n // p.cluster_cells)
    block = ij[:, 0] * nb + ij[:, 1]
    blocks, inv = np.unique(block, return_inverse=True)
    count = np.bincount(inv)
    mean = np.stack([np.bincount(inv, xy[:, 0]), np.bincount(inv, xy[:, 1])], 1) / count[:, None]
    # representative: the border cell of each block nearest its block's mean
    d = norms(xy - mean[inv])
    order = np.lexsort((d, inv))
    first = order[np.r_[0, np.flatnonzero(np.diff(inv[order])) + 1]]
    reps = xy[first]
    dist = norms(reps - robot_xy)
    keep = np.argsort(dist, kind="stable")[:p.max_exploration]
    return reps[keep], blocks[inv[first]][keep]


def revisit_candidates(landmarks: np.ndarray, robot_xy: np.ndarray,
                       p: FrontierParams) -> tuple[np.ndarray, np.ndarray]:
    """(the rows of the known landmarks at least `revisit_min_distance` from the robot,
    nearest to the robot first (L,); the points `revisit_distance` around each of them (L, 8, 2),
    the side facing the robot first, then the other `REVISIT_TURNS`)."""
    if len(landmarks) == 0 or p.max_revisit == 0:
        return np.empty(0, int), np.empty((0, len(REVISIT_TURNS), 2))
    dist = norms(landmarks - robot_xy)
    near = np.argsort(dist, kind="stable")
    if p.revisit_min_distance > 0:
        near = near[dist[near] >= p.revisit_min_distance]
    lm = landmarks[near]                                                    # (L, 2)
    away = robot_xy - lm
    angles = np.arctan2(away[:, 1], away[:, 0])[:, None] + REVISIT_TURNS[None]  # (L, 8)
    return near, lm[:, None] + p.revisit_distance * np.stack([np.cos(angles), np.sin(angles)], -1)


def revisit_frontiers(landmark_ids: np.ndarray, near: np.ndarray, cand: np.ndarray,
                      ok: np.ndarray, p: FrontierParams) -> tuple[np.ndarray, np.ndarray]:
    """One free point near each of the nearest known landmarks that has one (`cand`'s first
    valid point, `ok` (L, 8)), at most `max_revisit`: (xy (k, 2), landmark ids (k,))."""
    some = np.flatnonzero(ok.any(axis=1))[:p.max_revisit]   # the nearest landmarks with one
    if len(some) == 0:
        return np.empty((0, 2)), np.empty(0, int)
    return cand[some, np.argmax(ok[some], axis=1)], np.asarray(landmark_ids)[near[some]].astype(int)


def find_frontiers(vm: VirtualMap, robot_xy: np.ndarray, landmark_ids: np.ndarray,
                   landmarks: np.ndarray, teammate_goals: dict[int, np.ndarray],
                   p: FrontierParams) -> Frontiers:
    """All frontiers of one decision. Every kind's candidate points (border cells, points around
    landmarks, teammates' goals) pass `_valid` in one call. If none qualifies, the nearest
    unexplored valid cell centre is offered as a single exploration frontier (owner -1), so a
    decision always has a choice."""
    robot_xy = np.asarray(robot_xy[:2], float)
    border = border_cells(vm)
    near, around = revisit_candidates(landmarks, robot_xy, p)
    mates = [s for s in sorted(teammate_goals) if np.all(np.isfinite(teammate_goals[s]))]
    goals = np.array([teammate_goals[s] for s in mates]).reshape(-1, 2)
    n_border, n_around = len(border), len(near) * len(REVISIT_TURNS)
    ok = _valid(np.concatenate([vm.centres[border], around.reshape(-1, 2), goals]), vm.p.size,
                landmarks, robot_xy, p)
    ex, ex_owner = exploration_frontiers(vm, border[ok[:n_border]], robot_xy, p)
    rv, rv_owner = revisit_frontiers(landmark_ids, near, around, ok[n_border:n_border + n_around]
                                     .reshape(len(near), len(REVISIT_TURNS)), p)
    on_goal = ok[n_border + n_around:]
    rz, rz_owner = goals[on_goal], np.array(mates, int)[on_goal]
    xy = np.concatenate([ex, rv, rz]).reshape(-1, 2)
    kind = np.concatenate([np.full(len(ex), EXPLORATION), np.full(len(rv), REVISIT),
                           np.full(len(rz), RENDEZVOUS)]).astype(int)
    owner = np.concatenate([ex_owner, rv_owner, rz_owner]).astype(int)
    if len(xy) == 0:
        cand = vm.centres[~vm.explored()]
        if len(cand) == 0:
            cand = vm.centres
        ok = _valid(cand, vm.p.size, landmarks, robot_xy, p)
        cand = cand[ok] if ok.any() else cand
        xy = cand[[np.argmin(norms(cand - robot_xy))]]
        kind, owner = np.array([EXPLORATION]), np.array([-1])
    return Frontiers(xy=xy, kind=kind, owner=owner, cov=vm.covariances(vm.cell_of(xy)),
                     allowed=action_mask(xy, kind, teammate_goals, p.claim_radius))


def finite_goals(goals: dict[int, np.ndarray]) -> np.ndarray:
    """(k, 2) the teammates' goals that are set (a robot between goals sends NaN)."""
    return np.array([g for g in goals.values() if np.all(np.isfinite(g))]).reshape(-1, 2)


def action_mask(xy: np.ndarray, kind: np.ndarray, teammate_goals: dict[int, np.ndarray],
                claim_radius: float) -> np.ndarray:
    """False for the exploration frontiers within `claim_radius` of a teammate's goal; all True
    when that leaves nothing allowed."""
    goals = finite_goals(teammate_goals)
    allowed = np.ones(len(xy), bool)
    if len(goals) and len(xy):
        d = norms(xy[:, None] - goals[None]).min(axis=1)
        allowed = ~((kind == EXPLORATION) & (d < claim_radius))
    return allowed if allowed.any() else np.ones(len(xy), bool)
