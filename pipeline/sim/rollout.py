"""One episode of decisions: every robot that needs a goal observes its exploration graph and a
policy picks one of its frontiers; each robot's transition runs from one decision to its next.

`run_episode` is shared by training and evaluation. A policy is any object with
`choose(obs) -> int` (the index of a frontier in `obs.frontiers`; `pipeline.sim.observation`);
it may also have `reset(seed)`, called with the episode seed before the first decision.
Per-decision records, completed transitions and the decisions themselves go to the callbacks;
the episode's summary comes back.
"""

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pipeline.mapping.frontiers import TYPE_NAMES
from pipeline.geometry import body_to_world
from pipeline.sim.episode import TeamEnv
from pipeline.sim.reward import RewardParams, reward


@dataclass
class RobotTransition:
    robot: int
    state: object           # the exploration graph (torch_geometric Data) it decided on
    action: int
    reward: float
    next_state: object      # the graph of its next decision; None when terminated
    terminated: bool
    steps: int = 1          # simulation steps from this decision to the next (or the end)


@dataclass
class EpisodeSummary:
    steps: int
    why: str
    terminated: bool
    truncated: bool
    decisions: int
    returns: np.ndarray             # per robot
    eta: float                      # team exploration ratio at the end
    rmse_pose: float
    rmse_landmark: float
    sigma: np.ndarray               # per robot local-map RMSE at the end
    distance: np.ndarray            # per robot, m (ground truth)
    records: list[dict] = field(default_factory=list)


def _decision_record(env: TeamEnv, r: int, obs, action: int, seconds: float,
                     decision: int) -> dict:
    e = env.last_errors
    cov = body_to_world(obs.pose_cov, obs.pose[2])   # world frame, as the errors
    return {
        "decision": decision, "robot": r, "step": env.t, "eta": env.exploration_ratio(), "eta_robot": obs.eta,
        "rmse_pose": e["rmse_pose"], "rmse_landmark": e["rmse_landmark"],
        "sigma": float(e["sigma"][r]), "distance": float(env.distance[r]),
        "distance_team": float(env.distance.sum()),
        "frontier_type": TYPE_NAMES[int(obs.frontiers.kind[action])],
        "n_frontiers": len(obs.frontiers), "n_vertices": int(obs.graph.num_nodes),
        "goal_x": float(obs.frontiers.xy[action, 0]), "goal_y": float(obs.frontiers.xy[action, 1]),
        "ex": float(e["current_error"][r, 0]), "ey": float(e["current_error"][r, 1]),
        "etheta": float(e["current_error"][r, 2]), "theta_est": float(obs.pose[2]),
        "cxx": float(cov[0, 0]), "cxy": float(cov[0, 1]), "cyy": float(cov[1, 1]),
        "ctt": float(cov[2, 2]), "map_aopt": obs.virtual_map.a_optimality()[1],
        "map_sd": obs.map_sd,
        "decision_ms": 1e3 * seconds,
    }


def run_episode(env: TeamEnv, policy, seed: int, rp: RewardParams,
                on_transition: Callable[[RobotTransition], None] | None = None,
                keep_records: bool = False,
                on_decision: Callable[[TeamEnv, object, int, int], None] | None = None
                ) -> EpisodeSummary:
    """Run one episode of `policy` from `env.reset(seed)`. `on_decision(env, obs, action, k)` is
    called after the k-th decision (k from 0), before the team moves."""
    ready, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(seed)
    n = env.n
    returns = np.zeros(n)
    # robot -> (graph, action, d, s, sigma, map_sd, t) at its decision
    pending: dict[int, tuple] = {}
    records: list[dict] = []
    decisions = 0

    def close(r: int, next_obs, terminated: bool) -> None:
        state, action, d0, s0, sig0, sd0, t0 = pending.pop(r)
        sig = float(env.last_errors["sigma"][r])
        sd = 0.0
        if rp.belief_shaping:   # the end's expected error too: one more observation per robot
            sd = (next_obs if next_obs is not None else env.observe(r)).map_sd
        rew = reward(rp, d0, float(env.distance[r]), s0, env.explored_area(r), sig0, sig,
                     env.exploration_ratio(), sd0, sd)
        returns[r] += rew
        if on_transition is not None:
            on_transition(RobotTransition(r, state, action, rew,
                                          None if next_obs is None else next_obs.graph,
                                          terminated, steps=env.t - t0))

    while True:
        goals = {}
        for r in ready:
            t0 = time.perf_counter()
            obs = env.observe(r)
            if r in pending:
                close(r, obs, terminated=False)
            action = int(policy.choose(obs))
            seconds = time.perf_counter() - t0
            if not 0 <= action < len(obs.frontiers):
                raise ValueError(f"policy chose frontier {action} of {len(obs.frontiers)}")
            if on_decision is not None:
                on_decision(env, obs, action, decisions)
            goals[r] = obs.frontiers.xy[action]
            pending[r] = (obs.graph, action, float(env.distance[r]), env.explored_area(r),
                          float(env.last_errors["sigma"][r]), obs.map_sd, env.t)
            if keep_records:
                records.append(_decision_record(env, r, obs, action, seconds, decisions))
            decisions += 1
        ready, term, trunc, _ = env.step(goals)
        if term or trunc:
            for r in sorted(pending):
                close(r, None if term else env.observe(r), terminated=term)
            break
    e = env.last_errors
    return EpisodeSummary(steps=env.t, why=env.why, terminated=term, truncated=trunc,
                          decisions=decisions, returns=returns, eta=env.exploration_ratio(),
                          rmse_pose=e["rmse_pose"], rmse_landmark=e["rmse_landmark"],
                          sigma=e["sigma"].copy(), distance=env.distance.copy(), records=records)
