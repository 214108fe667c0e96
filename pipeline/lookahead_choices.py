"""Policies asked at the lookahead planner's decisions (library code: no file I/O).

The lookahead planner (`pipeline.headroom`) scores, at each decision it looks ahead, up to three
candidate frontiers by rollouts: the candidate taken, the future noise drawn afresh, nearest
frontier after. `policy_choices` replays its committed episode (the simulator is deterministic)
and asks other policies, at each of those decisions, which frontier they would take there. A
policy's pick that is one of the candidates is then scored by that candidate's rollouts
(`pipeline.analysis.choices`): futures the policy never saw, so, unlike the planner's own pick,
its mean over them estimates without the selection's luck what the pick is worth over nearest
frontier's choice at that state.
"""

import numpy as np
import pandas as pd

from pipeline.evaluation import EvalTask, sim_for
from pipeline.headroom import SCORES, Scripted, candidate_frontiers, score_value
from pipeline.sim.episode import TeamEnv
from pipeline.sim.rollout import run_episode


def committed_script(rollouts: pd.DataFrame, score: str) -> dict[int, int]:
    """{lookahead decision: the frontier the planner committed to} from one episode's rollout
    rows: the candidate of best mean score over its draws (the first of equals, as the planner)."""
    if score not in SCORES:
        raise ValueError(f"score must be one of {SCORES}, got {score!r}")
    script = {}
    for k, d in rollouts.groupby("decision", sort=True):
        means, frontiers = [], []
        for _, c in d.groupby("candidate", sort=True):
            means.append(np.mean([score_value(r, score)
                                  for r in c.sort_values("draw").to_dict("records")]))
            frontiers.append(int(c["frontier"].iloc[0]))
        script[int(k)] = frontiers[int(np.argmax(means))]
    return script


def candidates_of(rollouts: pd.DataFrame) -> dict[int, list[int]]:
    """{lookahead decision: the planner's candidate frontiers, nearest frontier's choice first}
    from one episode's rollout rows."""
    first = rollouts[rollouts["draw"] == rollouts["draw"].min()].sort_values(
        ["decision", "candidate"])
    return {int(k): d["frontier"].astype(int).tolist()
            for k, d in first.groupby("decision", sort=True)}


def policy_choices(task: EvalTask, script: dict[int, int], policies: dict[str, object],
                   candidates: dict[int, list[int]]) -> list[dict]:
    """One row per lookahead decision of `script` and policy: the frontier the policy picks at
    that decision of the committed episode (nearest frontier but at `script`'s decisions).
    `candidates` ({decision: the planner's candidate frontiers, nearest frontier's choice first})
    checks that the replay meets the states the planner met."""
    rows = []

    def ask(_env, obs, _action, k):
        if k not in script:
            return
        seen = candidate_frontiers(obs, len(candidates[k]))
        if seen != candidates[k]:
            raise RuntimeError(f"decision {k}: the replay's candidates {seen} are not the "
                               f"planner's {candidates[k]} (another simulator or config?)")
        for name, policy in policies.items():
            f = int(policy.choose(obs))
            rows.append({"decision": k, "robot": obs.robot, "policy": name, "frontier": f,
                         "frontier_kind": int(obs.frontiers.kind[f])})

    run_episode(TeamEnv(task.world, sim_for(task)), Scripted(script), seed=task.episode_seed,
                rp=task.reward, on_decision=ask)
    if {r["decision"] for r in rows} != set(script):
        raise RuntimeError("the replay ended before the planner's last lookahead decision")
    return rows
