"""EM-style uncertainty planner (Wang & Englot; the multi-robot version of Huang et al.).

Each candidate frontier is scored by the predicted change of the virtual map's A-optimality after
the robot travels there, plus weighted distance and task-allocation terms; the lowest score wins:

    score(f) = sum over the cells seen from f of [tr Sigma_cell^new - tr Sigma_cell^now]
               + w_d * |f - x| + w_t * penalty(f near a teammate's goal)

The prediction is linear and closed-form, never a fresh factor graph per candidate:
  1. the pose covariance is propagated along the straight path to f (n steps of odometry noise,
     summed in closed form: F^k = I + k N for a constant heading);
  2. every known landmark within sensor range of f corrects it with a virtual noiseless-position
     bearing-range observation (information form, the landmark's own covariance included);
  3. the cells within range of f receive the predicted cell covariance (the virtual-map formula)
     fused by covariance intersection, and the traces are compared.
`predict_arrival_covariance` and `predicted_map_gain` are pure functions; the bench compares the
planner with rebuilding iSAM2 and `Marginals` per candidate.
"""

import numpy as np

from pipeline.agents.baselines import _teammate_goals, task_penalty
from pipeline.mapping.slam import landmark_key
from pipeline.mapping.virtual_map import (_inv2, body_to_world, cell_covariance,
                                          covariance_intersection, jacobians)


def propagate_straight(P0: np.ndarray, heading: np.ndarray, n: np.ndarray, q_xy: float,
                       q_theta: float) -> np.ndarray:
    """World-frame pose covariance after n unit steps at constant heading, for K candidates:
    P_n = F^n P0 F^nT + sum_k F^k G Q G^T F^kT with F^k = I + k N."""
    K = len(heading)
    c, s = np.cos(heading), np.sin(heading)
    N = np.zeros((K, 3, 3))
    N[:, 0, 2], N[:, 1, 2] = -s, c
    G = np.zeros((K, 3, 3))
    G[:, 0, 0], G[:, 0, 1], G[:, 1, 0], G[:, 1, 1], G[:, 2, 2] = c, -s, s, c, 1.0
    M = G @ np.diag([q_xy ** 2, q_xy ** 2, q_theta ** 2]) @ np.swapaxes(G, 1, 2)
    NT = np.swapaxes(N, 1, 2)
    n = n.astype(float)
    Fn = np.eye(3) + n[:, None, None] * N
    s1 = (n * (n - 1) / 2)[:, None, None]
    s2 = ((n - 1) * n * (2 * n - 1) / 6)[:, None, None]
    noise = n[:, None, None] * M + s1 * (N @ M + M @ NT) + s2 * (N @ M @ NT)
    return Fn @ P0 @ np.swapaxes(Fn, 1, 2) + noise


def landmark_correction(P: np.ndarray, poses: np.ndarray, landmarks: np.ndarray,
                        landmark_cov: np.ndarray, sensor_range: float, sig_b: float,
                        sig_r: float) -> np.ndarray:
    """Posterior world-frame pose covariance after observing every landmark within range."""
    out = P.copy()
    if len(landmarks) == 0:
        return out
    R = np.diag([sig_b ** 2, sig_r ** 2])
    for k in range(len(P)):
        d = np.linalg.norm(landmarks - poses[k, :2], axis=1)
        sel = np.flatnonzero((d <= sensor_range) & (d > 0.5))
        if len(sel) == 0:
            continue
        hx, hl = jacobians(poses[k], landmarks[sel])
        S = R + hl @ landmark_cov[sel] @ np.swapaxes(hl, 1, 2)
        info = np.linalg.inv(P[k]) + np.einsum("lji,ljk,lkm->im", hx, np.linalg.inv(S), hx)
        out[k] = np.linalg.inv(info)
    return out


def predicted_map_gain(vm, poses: np.ndarray, P_world: np.ndarray, sig_b: float,
                       sig_r: float) -> np.ndarray:
    """Sum over the cells within range of each predicted pose of the change of the cell
    covariance trace (negative = the map gets more certain)."""
    gain = np.zeros(len(poses))
    for k in range(len(poses)):
        idx = vm.cells_in_range(poses[k])
        if len(idx) == 0:
            continue
        new_info = _inv2(cell_covariance(poses[k], P_world[k], vm.centres[idx], sig_b, sig_r))
        fused = covariance_intersection(vm.info[idx], new_info)
        gain[k] = np.einsum("kii->", _inv2(fused)) - np.einsum("kii->", _inv2(vm.info[idx]))
    return gain


class EMPlanner:
    name = "em"

    def __init__(self, w_distance: float = 1.0, w_task: float = 50.0, task_radius: float = 15.0):
        self.w_d, self.w_t, self.radius = w_distance, w_task, task_radius

    def scores(self, obs, env) -> np.ndarray:
        fr, pose = obs.frontiers, obs.pose
        delta = fr.xy - pose[:2]
        dist = np.linalg.norm(delta, axis=1)
        heading = np.arctan2(delta[:, 1], delta[:, 0])
        step = env.cfg.motion.step_length
        n = np.ceil(dist / step)
        P0 = body_to_world(obs.pose_cov, pose[2])
        q = env.sig.odometry_sigmas(step)
        P = propagate_straight(P0, heading, n, q[0], q[2])
        arrive = np.column_stack([fr.xy, heading])
        local = env.local_map(obs.robot)
        ids = np.flatnonzero(local.landmarks & np.isfinite(env.landmark_xy[:, 0]))
        lm_cov = env.covariances([landmark_key(j) for j in ids.tolist()]) if len(ids) \
            else np.empty((0, 2, 2))
        P = landmark_correction(P, arrive, env.landmark_xy[ids], lm_cov,
                                env.cfg.sonar.max_range, *env.sig.bearing_range_sigmas())
        gain = predicted_map_gain(env.maps[obs.robot], arrive, P, *env.sig.bearing_range_sigmas())
        return gain + self.w_d * dist + self.w_t * task_penalty(
            fr.xy, _teammate_goals(env, obs.robot), self.radius)

    def choose(self, obs, env) -> int:
        return int(np.argmin(np.where(obs.frontiers.allowed, self.scores(obs, env), np.inf)))
