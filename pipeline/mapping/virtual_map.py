"""The virtual map: a grid of virtual landmarks with an occupancy layer and a covariance layer.

Each cell m_i (centre c_i) holds
  - an occupancy log-odds: a pose observing the cell (centre within sensor range of the pose's
    estimate) adds log-odds "free" (p = 0.3), or "occupied" (p = 0.7) where a known landmark lies,
    clamped to p in [0.05, 0.95]; a cell counts as explored once p < 0.45 or p > 0.55;
  - an information matrix I_i (2x2), starting from the prior sigma_0 (I = I_2 / sigma_0^2). A
    keyframe pose x with marginal covariance Sigma_x observing the cell gives

        Sigma_obs = H_l^+ (H_x Sigma_x H_x^T + R) H_l^+^T,   H_l^+ = (H_l^T H_l)^-1 H_l^T

    (H_x, H_l: Jacobians of the bearing-range model g(x, m) w.r.t. the pose and the point; R the
    sonar noise), fused into I_i by covariance intersection with the determinant-maximising weight.

Incremental by design: each team step touches only the cells within sensor range of the new poses
(occupancy for every pose, covariance for keyframes), vectorised over those cells. Loop closures and
rendezvous shrink the covariances of past poses; `refresh` takes the current estimates and
covariances of the keyframes that fed the map and re-folds every cell observed by a keyframe whose
covariance trace moved by more than `refresh_rtol` (relative), or whose estimate moved by more
than `refresh_rtol` position standard deviations, since it was used: that is what "changed
materially" means here. The re-fold of a cell replays all its observations in their
original order with current values, exactly what `recompute` does for every cell.
"""

import math
from dataclasses import dataclass

import numpy as np

from pipeline.geometry import body_to_world, clip, det2, inv2, norms

LOGODDS_FREE = float(np.log(0.3 / 0.7))
LOGODDS_OCC = float(np.log(0.7 / 0.3))
LOGODDS_MIN = float(np.log(0.05 / 0.95))
LOGODDS_MAX = float(np.log(0.95 / 0.05))
EXPLORED_LO = float(np.log(0.45 / 0.55))   # p < 0.45
EXPLORED_HI = float(np.log(0.55 / 0.45))   # p > 0.55
MIN_RANGE = 0.5  # m: cells closer than this to the pose are skipped (H_l is singular at 0)


@dataclass(frozen=True)
class VirtualMapParams:
    size: float            # side of the mission area, m
    cell: float            # cell side, m
    sensor_range: float    # m
    prior_sigma: float     # sigma_0 of a never-observed cell, m
    sigma_range: float     # sonar range noise, m
    sigma_bearing: float   # sonar bearing noise, rad
    landmark_radius: float  # cells within this (plus half a cell) of a landmark are occupied
    refresh_rtol: float    # relative change of a keyframe's covariance trace that re-folds


# --------------------------------------------------------------------------------------------------
# formulas (pure functions, vectorised over leading dimensions)
# --------------------------------------------------------------------------------------------------
def jacobians(pose: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of the bearing-range model (bearing, range) = g(x, m) at `pose` ((3,) or one
    per point, (K, 3)) for points (K, 2): H_x (K, 2, 3) w.r.t. the pose in world coordinates
    (x, y, theta) and H_l (K, 2, 2) w.r.t. the point."""
    pose = np.asarray(pose)
    dx = points[:, 0] - pose[..., 0]
    dy = points[:, 1] - pose[..., 1]
    q = dx * dx + dy * dy
    r = np.sqrt(q)
    K = len(points)
    hx = np.zeros((K, 2, 3))
    hx[:, 0, 0] = dy / q
    hx[:, 0, 1] = -dx / q
    hx[:, 0, 2] = -1.0
    hx[:, 1, 0] = -dx / r
    hx[:, 1, 1] = -dy / r
    hl = np.empty((K, 2, 2))
    hl[:, 0, 0] = -dy / q
    hl[:, 0, 1] = dx / q
    hl[:, 1, 0] = dx / r
    hl[:, 1, 1] = dy / r
    return hx, hl


def cell_covariance(pose: np.ndarray, pose_cov_world: np.ndarray, points: np.ndarray,
                    sigma_bearing: float, sigma_range: float) -> np.ndarray:
    """Sigma_obs = H_l^+ (H_x Sigma_x H_x^T + R) H_l^+^T for every point (K, 2) -> (K, 2, 2).

    `pose` and `pose_cov_world` are one pose ((3,), (3, 3)) or one per point ((K, 3), (K, 3, 3)).
    """
    hx, hl = jacobians(pose, points)
    R = np.diag([sigma_bearing ** 2, sigma_range ** 2])
    cov = np.broadcast_to(pose_cov_world, (len(points), 3, 3))
    inner = np.einsum("kij,kjl,kml->kim", hx, cov, hx) + R
    # H_l is square and invertible for r > 0, so H_l^+ = (H_l^T H_l)^-1 H_l^T = H_l^-1
    hl_pinv = np.linalg.inv(hl)
    return np.einsum("kij,kjl,kml->kim", hl_pinv, inner, hl_pinv)


def ci_weight(I0: np.ndarray, I1: np.ndarray) -> np.ndarray:
    """The weight w in [0, 1] maximising det(w I0 + (1 - w) I1) (Wang & Englot), for (..., 2, 2).

    With a = |I0|, b = |I1|, c = a tr(I0^-1 I1): det = w^2 a + (1-w)^2 b + w(1-w) c, stationary at
    w* = (2b - c) / (2d), d = a + b - c; a maximum inside [0, 1] when d < 0, else the better end.
    """
    a, b = det2(I0), det2(I1)
    c = a * np.einsum("...ij,...ji->...", inv2(I0), I1)
    d = a + b - c
    tiny = np.abs(d) <= 1e-12 * np.maximum(a + b, 1e-300)
    w = np.where(tiny, 0.5, (2.0 * b - c) / np.where(tiny, 1.0, 2.0 * d))
    zero = ((w < 0) & (d < 0)) | ((w > 1) & (d > 0))
    one = ((w < 0) & (d > 0)) | ((w > 1) & (d < 0))
    w = np.where(zero, 0.0, np.where(one, 1.0, w))
    # the end-points when det is linear in w (d = 0): the better one; equal inputs give 0.5
    w = np.where(tiny & (np.abs(a - b) > 1e-12 * (a + b)), np.where(a > b, 1.0, 0.0), w)
    return clip(w, 0.0, 1.0)


def covariance_intersection(I0: np.ndarray, I1: np.ndarray) -> np.ndarray:
    """Fused information w I0 + (1 - w) I1 with the determinant-maximising w."""
    w = ci_weight(I0, I1)[..., None, None]
    return w * I0 + (1.0 - w) * I1


# --------------------------------------------------------------------------------------------------
# the map
# --------------------------------------------------------------------------------------------------
class VirtualMap:
    def __init__(self, p: VirtualMapParams):
        self.p = p
        self.nx = int(round(p.size / p.cell))
        self.centres = (np.stack(np.meshgrid(np.arange(self.nx), np.arange(self.nx),
                                             indexing="ij"), -1).reshape(-1, 2) + 0.5) * p.cell
        n = self.nx * self.nx
        self.logodds = np.zeros(n)
        self.prior_info = np.eye(2) / p.prior_sigma ** 2
        self.info = np.tile(self.prior_info, (n, 1, 1))
        # disc of cell offsets within sensor range of a cell centre (the pose's cell), plus one
        # cell of slack since the pose is anywhere inside its cell; filtered exactly per pose
        k = int(np.ceil(p.sensor_range / p.cell)) + 1
        o = np.stack(np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij"),
                     -1).reshape(-1, 2)
        self._offsets = o[np.hypot(*o.T) * p.cell <= p.sensor_range + 1.5 * p.cell]
        # the same offsets as flat indices, for a pose whose disc lies inside the grid
        self._margin = int(np.abs(self._offsets).max())
        self._flat_offsets = self._offsets[:, 0] * self.nx + self._offsets[:, 1]
        # observation log of the covariance layer, in fold order: observer k (an id the caller
        # chooses, e.g. a gtsam key) observed cells log_cells[k] and was folded in with a
        # covariance of trace used_trace[k]
        self.observers: list[int] = []
        self.log_cells: list[np.ndarray] = []
        self._used_trace: list[float] = []
        self._used_xy: list[np.ndarray] = []

    # -- geometry --------------------------------------------------------------------------------
    def cells_in_range(self, xy: np.ndarray) -> np.ndarray:
        """Indices of the cells whose centres lie within sensor range of `xy` (and >= MIN_RANGE)."""
        i, j = math.floor(xy[0] / self.p.cell), math.floor(xy[1] / self.p.cell)
        m, nx = self._margin, self.nx
        if m <= i < nx - m and m <= j < nx - m:   # the whole disc inside the grid
            idx = (i * nx + j) + self._flat_offsets
        else:
            ij = np.array([i, j]) + self._offsets
            ij = ij[np.all((ij >= 0) & (ij < nx), axis=1)]
            idx = ij[:, 0] * nx + ij[:, 1]
        d = self.centres[idx] - xy[:2]
        d = np.hypot(d[:, 0], d[:, 1])
        return idx[(d <= self.p.sensor_range) & (d >= MIN_RANGE)]

    def cells_in_range_many(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`cells_in_range` of each point (P, 2) at once: (cells, point) with point[i] the row
        of xy whose range holds cells[i]; grouped by point in row order, each point's cells in
        `cells_in_range`'s order."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        ij = np.floor(xy / self.p.cell).astype(int)
        nx = self.nx
        # a disc's flat indices are right wherever its cell lies in the grid
        in_grid = np.all((ij[:, None] + self._offsets[None] >= 0)
                         & (ij[:, None] + self._offsets[None] < nx), axis=2)
        idx = np.where(in_grid, (ij[:, 0] * nx + ij[:, 1])[:, None] + self._flat_offsets[None], 0)
        d = self.centres[idx] - xy[:, None]
        d = np.hypot(d[..., 0], d[..., 1])
        keep = in_grid & (d <= self.p.sensor_range) & (d >= MIN_RANGE)
        return idx[keep], np.nonzero(keep)[0]

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Index of the cell containing each point (..., 2), clipped to the grid."""
        ij = clip(np.floor(np.asarray(xy) / self.p.cell).astype(int), 0, self.nx - 1)
        return ij[..., 0] * self.nx + ij[..., 1]

    # -- updates ---------------------------------------------------------------------------------
    def observe_occupancy(self, pose: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
        """Occupancy update from a pose estimate; `landmarks` (k, 2) known landmark estimates."""
        idx = self.cells_in_range(pose)
        upd = np.full(len(idx), LOGODDS_FREE)
        occupied = self.p.landmark_radius + 0.5 * self.p.cell
        if len(landmarks):   # those that can be that near a cell in range (a box, 1 m to spare)
            reach = self.p.sensor_range + occupied + 1.0
            landmarks = landmarks[(np.abs(landmarks[:, 0] - pose[0]) <= reach)
                                  & (np.abs(landmarks[:, 1] - pose[1]) <= reach)]
        if len(landmarks):
            d = norms(self.centres[idx, None, :] - landmarks[None]).min(axis=1)
            upd[d <= occupied] = LOGODDS_OCC
        self.logodds[idx] = clip(self.logodds[idx] + upd, LOGODDS_MIN, LOGODDS_MAX)
        return idx

    def observe_covariance(self, observer: int, pose: np.ndarray, cov_body: np.ndarray) -> None:
        """Fold a keyframe pose (estimate, gtsam body-frame marginal covariance) into its cells."""
        idx = self.cells_in_range(pose)
        if len(idx) == 0:
            return
        self._fold(idx, pose, cov_body)
        self.observers.append(observer)
        self.log_cells.append(idx)
        self._used_trace.append(float(np.trace(cov_body)))
        self._used_xy.append(np.asarray(pose[:2], float).copy())

    def _obs_info(self, idx: np.ndarray, pose: np.ndarray, cov_body: np.ndarray) -> np.ndarray:
        cov = cell_covariance(pose, body_to_world(cov_body, pose[2]), self.centres[idx],
                              self.p.sigma_bearing, self.p.sigma_range)
        return inv2(cov)

    def _fold(self, idx: np.ndarray, pose: np.ndarray, cov_body: np.ndarray) -> None:
        self.info[idx] = covariance_intersection(self.info[idx], self._obs_info(idx, pose,
                                                                                 cov_body))

    def refresh(self, poses: np.ndarray, covs: np.ndarray) -> int:
        """Re-fold the cells of every observer that changed materially: its covariance trace
        moved by more than refresh_rtol (relative), or its estimate moved by more than
        refresh_rtol times its position standard deviation.

        `poses` (K, 3) and `covs` (K, 3, 3) are the current estimates and body-frame covariances
        of `self.observers`, in that order. Returns the number of cells re-folded.
        """
        if not self.observers:
            return 0
        rtol = self.p.refresh_rtol
        used = np.asarray(self._used_trace)
        tr = np.einsum("kii->k", covs)
        moved = norms(poses[:, :2] - np.asarray(self._used_xy))
        sd = np.sqrt(covs[:, 0, 0] + covs[:, 1, 1])
        changed = np.flatnonzero((np.abs(tr - used) > rtol * used) | (moved > rtol * sd))
        if len(changed) == 0:
            return 0
        dirty = np.zeros(len(self.info), bool)
        for k in changed:
            dirty[self.log_cells[k]] = True
        self._refold(dirty, poses, covs)
        return int(dirty.sum())

    def recompute(self, poses: np.ndarray, covs: np.ndarray) -> None:
        """The whole covariance layer from scratch, from the log and current values."""
        self._refold(np.ones(len(self.info), bool), poses, covs)

    def _refold(self, dirty: np.ndarray, poses: np.ndarray, covs: np.ndarray) -> None:
        """Replay the log for the dirty cells: all observations at once, folded in rounds (the
        k-th observation of every cell in round k), so the order per cell is the log's."""
        self.info[dirty] = self.prior_info
        self._used_trace = np.einsum("kii->k", covs).tolist()
        self._used_xy = list(np.asarray(poses[:, :2], float).copy())
        if not self.log_cells:
            return
        sizes = np.array([len(c) for c in self.log_cells])
        cells = np.concatenate(self.log_cells)
        obs = np.repeat(np.arange(len(self.log_cells)), sizes)
        keep = dirty[cells]
        cells, obs = cells[keep], obs[keep]
        if len(cells) == 0:
            return
        C = body_to_world(covs, poses[:, 2])
        info_obs = inv2(cell_covariance(poses[obs], C[obs], self.centres[cells],
                                         self.p.sigma_bearing, self.p.sigma_range))
        order = np.argsort(cells, kind="stable")
        sc = cells[order]
        first = np.searchsorted(sc, sc, side="left")
        rank = np.empty(len(cells), int)
        rank[order] = np.arange(len(cells)) - first
        for k in range(rank.max() + 1):
            sel = rank == k
            c = cells[sel]
            self.info[c] = covariance_intersection(self.info[c], info_obs[sel])

    # -- summaries -------------------------------------------------------------------------------
    def explored(self) -> np.ndarray:
        return (self.logodds < EXPLORED_LO) | (self.logodds > EXPLORED_HI)

    def exploration_ratio(self) -> float:
        return float(self.explored().mean())

    def covariances(self, idx: np.ndarray | None = None) -> np.ndarray:
        info = self.info if idx is None else self.info[idx]
        return inv2(info)

    def a_optimality(self) -> tuple[float, float]:
        """Sum and mean over cells of the trace of the cell covariance."""
        tr = np.einsum("kii->k", self.covariances())
        return float(tr.sum()), float(tr.mean())


def _read_only(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


class VirtualMapView:
    """A read-only view of a `VirtualMap` (what a planner may read): its geometry, its layers as
    non-writeable arrays, and its summaries. It follows the map it views."""

    def __init__(self, vm: VirtualMap):
        self._vm = vm

    @property
    def params(self) -> VirtualMapParams:
        return self._vm.p

    @property
    def nx(self) -> int:
        return self._vm.nx

    @property
    def centres(self) -> np.ndarray:
        return _read_only(self._vm.centres)

    @property
    def info(self) -> np.ndarray:
        """(cells, 2, 2) information matrices of the covariance layer."""
        return _read_only(self._vm.info)

    @property
    def logodds(self) -> np.ndarray:
        return _read_only(self._vm.logodds)

    def cells_in_range(self, xy: np.ndarray) -> np.ndarray:
        return self._vm.cells_in_range(xy)

    def cells_in_range_many(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._vm.cells_in_range_many(xy)

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        return self._vm.cell_of(xy)

    def explored(self) -> np.ndarray:
        return self._vm.explored()

    def exploration_ratio(self) -> float:
        return self._vm.exploration_ratio()

    def covariances(self, idx: np.ndarray | None = None) -> np.ndarray:
        return self._vm.covariances(idx)

    def a_optimality(self) -> tuple[float, float]:
        return self._vm.a_optimality()

