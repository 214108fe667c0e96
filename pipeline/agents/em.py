"""EM planner (Wang & Englot; the multi-robot version of Huang et al.), faithful to its authors.

Each candidate frontier is scored by the predicted uncertainty of the whole virtual map after the
robot has travelled there, plus the predecessor's task-allocation and distance terms; the lowest
utility wins:

    U(f) = u_map(f) + w_task * max(1 - eta, 0) * u_task(f) + w_distance * eta * u_dist(f)

  u_map  = A-optimality of the whole virtual map after the trip, sum over cells of tr(Sigma_cell)
           (m^2), computed as its change from now (cells never reached keep theirs and cancel,
           so only the cells seen along the way count; the argmin is the same);
  u_task = task-allocation penalty in [0, 1] of f near a teammate's goal (`task_penalty`);
  u_dist = straight-line distance to f (m);
  eta    = the robot's exploration ratio: early on, spreading out matters; late, distance does.
Predecessor's weights: w_task = 100, w_distance = 10 (REFERENCE.md §2); they live in the config.

The prediction is linear and closed-form, never a fresh factor graph per candidate. Along the
straight path to f, a virtual pose every `path_step` m (and at f):
  1. the pose covariance is propagated from the previous virtual pose (odometry noise summed in
     closed form, `propagate_straight`);
  2. every known landmark within sensor range corrects it, as a bearing-range observation that
     carries the landmark's own covariance (`landmark_information`, `corrected`);
  3. the cells within range receive the predicted cell covariance (the virtual-map formula),
     fused by covariance intersection into the candidate's copy of the map, in path order.
All candidates advance together, one virtual pose at a time; what does not depend on the path
so far (each virtual pose's landmark information, its cells and their observations) is computed
for every virtual pose at once (`landmark_information`, `predicted_map_gain`).
"""

import numpy as np

from pipeline.agents.baselines import nearest_exploration, task_penalty
from pipeline.geometry import body_to_world, inv2
from pipeline.mapping.virtual_map import cell_covariance, covariance_intersection, jacobians


def propagate_straight(P0: np.ndarray, heading: np.ndarray, n: np.ndarray, q_along: float,
                       q_theta: float, q_lateral: float | None = None) -> np.ndarray:
    """World-frame pose covariance after n unit steps at constant heading, for K candidates:
    P_n = F^n P0 F^nT + sum_k F^k G Q G^T F^kT with F^k = I + k N, Q = diag(q_along^2,
    q_lateral^2, q_theta^2) in the heading's frame (q_lateral defaults to q_along)."""
    q_lateral = q_along if q_lateral is None else q_lateral
    K = len(heading)
    c, s = np.cos(heading), np.sin(heading)
    N = np.zeros((K, 3, 3))
    N[:, 0, 2], N[:, 1, 2] = -s, c
    G = np.zeros((K, 3, 3))
    G[:, 0, 0], G[:, 0, 1], G[:, 1, 0], G[:, 1, 1], G[:, 2, 2] = c, -s, s, c, 1.0
    M = G @ np.diag([q_along ** 2, q_lateral ** 2, q_theta ** 2]) @ np.swapaxes(G, 1, 2)
    NT = np.swapaxes(N, 1, 2)
    n = np.asarray(n, float)
    Fn = np.eye(3) + n[:, None, None] * N
    s1 = (n * (n - 1) / 2)[:, None, None]
    s2 = ((n - 1) * n * (2 * n - 1) / 6)[:, None, None]
    noise = n[:, None, None] * M + s1 * (N @ M + M @ NT) + s2 * (N @ M @ NT)
    return Fn @ P0 @ np.swapaxes(Fn, 1, 2) + noise


def landmark_information(poses: np.ndarray, landmarks: np.ndarray, landmark_cov: np.ndarray,
                         sensor_range: float, sig_b: float,
                         sig_r: float) -> tuple[np.ndarray, np.ndarray]:
    """What each pose (K, 3) would learn from every landmark (L, 2): (seen (K, L) bool, the
    landmark within range; information (K, L, 3, 3) of its bearing-range observation in world
    pose coordinates, the landmark's covariance (L, 2, 2) carried by the observation)."""
    K, L = len(poses), len(landmarks)
    d = np.linalg.norm(landmarks[None] - poses[:, None, :2], axis=-1)       # (K, L)
    seen = (d <= sensor_range) & (d > 0.5)
    if not seen.any():
        return seen, np.zeros((K, L, 3, 3))
    hx, hl = jacobians(np.repeat(poses, L, axis=0), np.tile(landmarks, (K, 1)))
    S = np.diag([sig_b ** 2, sig_r ** 2]) + hl @ np.tile(landmark_cov, (K, 1, 1)) @ \
        np.swapaxes(hl, 1, 2)
    return seen, (np.swapaxes(hx, 1, 2) @ inv2(S) @ hx).reshape(K, L, 3, 3)


def corrected(P: np.ndarray, seen: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """Posterior covariances (K, 3, 3) of poses with prior P after the observations
    `landmark_information` gives, in information form."""
    if not seen.any():
        return P.copy()
    info = np.linalg.inv(P) + np.einsum("kl,klij->kij", seen.astype(float), gain)
    return np.where(seen.any(axis=1)[:, None, None], np.linalg.inv(info), P)


def path_samples(start: np.ndarray, goals: np.ndarray, path_step: float):
    """Virtual poses every `path_step` m along the straight paths start -> goal (the goal last):
    (positions (K, S, 2), valid (K, S) bool, distance of each from the start (K, S), headings
    (K,), path lengths (K,))."""
    delta = goals - start[:2]
    dist = np.linalg.norm(delta, axis=1)
    heading = np.arctan2(delta[:, 1], delta[:, 0])
    count = np.maximum(np.ceil(dist / path_step).astype(int), 1)
    S = int(count.max()) if len(count) else 0
    j = np.arange(1, S + 1)
    along = np.minimum(j[None] * path_step, dist[:, None])                  # (K, S)
    valid = j[None] <= count[:, None]
    unit = np.column_stack([np.cos(heading), np.sin(heading)])
    xy = start[None, None, :2] + along[..., None] * unit[:, None]
    return xy, valid, along, heading, dist


def predicted_map_gain(vm, xy: np.ndarray, valid: np.ndarray, heading: np.ndarray,
                       P_world: np.ndarray, sig_b: float, sig_r: float) -> np.ndarray:
    """Change of the whole map's A-optimality (sum of cell covariance traces, m^2; negative =
    more certain) when each candidate's virtual poses (K, S) with world covariances (K, S, 3, 3)
    fold their cells in path order, each candidate into its own copy of the map.

    The observations do not depend on the map, so they are computed for every virtual pose at
    once; the fusion runs in path order, one virtual pose of every candidate per round."""
    K, S = valid.shape
    js, ks = np.nonzero(valid.T)               # the virtual poses, round (path step) major
    cells, point = vm.cells_in_range_many(xy[ks, js])
    k_of, j_of = ks[point], js[point]
    # each candidate's copy of the cells it reaches: candidate-major, cells ascending
    n_cells = len(vm.centres)
    keys = np.unique(k_of * n_cells + cells)
    offset = np.searchsorted(keys, np.arange(K + 1) * n_cells)
    local = vm.info[keys % n_cells]
    before = local.copy()
    if len(cells):
        pos = np.searchsorted(keys, k_of * n_cells + cells)
        pose = np.column_stack([xy[k_of, j_of], heading[k_of]])
        obs = inv2(cell_covariance(pose, P_world[k_of, j_of], vm.centres[cells], sig_b, sig_r))
        bounds = np.searchsorted(j_of, np.arange(S + 1))
        for a, b in zip(bounds[:-1], bounds[1:]):
            if b > a:
                local[pos[a:b]] = covariance_intersection(local[pos[a:b]], obs[a:b])
    tr = np.einsum("kii->k", inv2(local)) - np.einsum("kii->k", inv2(before))
    return np.array([tr[offset[k]:offset[k + 1]].sum() for k in range(K)])


class EMPlanner:
    """The EM utility (module docstring); constants from the config's `planners.em`."""
    name = "em"

    def __init__(self, w_task: float = 100.0, w_distance: float = 10.0,
                 task_radius: float = 15.0, path_step: float = 5.0):
        self.w_t, self.w_d, self.radius, self.path_step = w_task, w_distance, task_radius, \
            path_step

    def utilities(self, obs) -> np.ndarray:
        fr, pose = obs.frontiers, obs.pose
        xy, valid, along, heading, dist = path_samples(pose, fr.xy, self.path_step)
        K, S = valid.shape
        step = obs.step_length
        q = obs.noise.odometry_sigmas(step)
        sig_b, sig_r = obs.noise.bearing_range_sigmas()
        lm_xy, lm_cov = obs.landmark_xy, obs.landmark_cov
        P = np.broadcast_to(body_to_world(obs.pose_cov, pose[2]), (K, 3, 3)).copy()
        covs = np.zeros((K, S, 3, 3))
        done = np.zeros(K)
        # what every virtual pose would learn from the landmarks does not depend on its prior:
        # all of them at once, (S, K, ...)
        if len(lm_xy):
            poses = np.concatenate([np.swapaxes(xy, 0, 1),
                                    np.broadcast_to(heading, (S, K))[..., None]], axis=-1)
            seen, gain = landmark_information(poses.reshape(-1, 3), lm_xy, lm_cov,
                                              obs.sensor_range, sig_b, sig_r)
            seen, gain = seen.reshape(S, K, -1), gain.reshape(S, K, -1, 3, 3)
        for j in range(S):
            n = np.where(valid[:, j], np.ceil((along[:, j] - done) / step), 0.0)
            P = propagate_straight(P, heading, n, q[0], q[2], q[1])
            if len(lm_xy):
                P = np.where(valid[:, j, None, None], corrected(P, seen[j], gain[j]), P)
            covs[:, j] = P
            done = np.where(valid[:, j], along[:, j], done)
        u_map = predicted_map_gain(obs.virtual_map, xy, valid, heading, covs, sig_b, sig_r)
        eta = obs.eta
        u_task = task_penalty(fr.xy, obs.teammate_goals, self.radius)
        return u_map + self.w_t * max(1.0 - eta, 0.0) * u_task + self.w_d * eta * dist

    def choose(self, obs) -> int:
        return int(np.argmin(np.where(obs.frontiers.allowed, self.utilities(obs), np.inf)))


class NearestEM:
    """Nearest frontier that hands the decision to the EM planner while the robot is uncertain:
    EM's choice (constants as `EMPlanner`'s) while the trace of the robot's pose covariance
    exceeds `trace` (m^2 + rad^2), the nearest exploration frontier otherwise. EM picks which
    revisit (or none) pays for the map, where `NearestRevisit` takes the nearest revisit."""
    name = "nearest_em"

    def __init__(self, trace: float = 0.6, **em):
        self.trace, self.em = trace, EMPlanner(**em)

    def choose(self, obs) -> int:
        if float(np.trace(obs.pose_cov)) > self.trace:
            return self.em.choose(obs)
        return nearest_exploration(obs.frontiers, obs.pose)
