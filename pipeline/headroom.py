"""How much better than nearest frontier can frontier choices be in this world? A lookahead
planner that has what no policy has (library code: no file I/O).

`lookahead_episode` runs one evaluation episode of nearest frontier in which, every `every`-th
decision from decision `start`, the deciding robot's frontier is chosen by rollouts instead: each
of up to `candidates` frontiers (`candidate_frontiers`: nearest frontier's choice, the nearest
revisiting frontier, the next nearest exploration frontiers) is tried in `draws` rollouts. A
rollout replays the episode to that decision (the simulator is deterministic), takes the
candidate, draws the sensors' noise from there on afresh (`TeamEnv.renoise`; the same draws for
every candidate, so their differences are paired) and lets nearest frontier decide everything
after. The planner commits to the candidate of best mean `score` (the team's mean return, or
minus the final pose RMSE) and goes on to the next lookahead decision. It knows the true map and
the simulator but not the episode's own future noise, which the committed episode then meets.
With rollouts of nearest frontier it is one step of policy improvement over nearest frontier at
the decisions it looks ahead.

With `state="belief"` a rollout also forgets how wrong the team is at the decision: the ground
truth so far is replaced by a draw from the team's SLAM posterior (`pipeline.belief`; draw m the
same for every candidate), so the planner still knows the true map and the simulator, but of
the team's current errors only what its covariances say, all a policy can know of them.

The rows it returns: the committed episode ("lookahead"), nearest frontier's episode ("nearest",
the same episode seed and noise), and one row per (lookahead decision, candidate, draw).
"""

from dataclasses import dataclass

import numpy as np

from pipeline.agents.baselines import nearest_exploration, preferred_exploration
from pipeline.belief import resample_truth
from pipeline.evaluation import EvalTask, sim_for
from pipeline.mapping.frontiers import EXPLORATION, REVISIT
from pipeline.sim.episode import TeamEnv
from pipeline.sim.rollout import run_episode

SCORES = ("return", "rmse_pose")
STATES = ("truth", "belief")
BELIEF_STREAM = 0xBE11EF   # the SeedSequence word of the truth drawn from the belief


@dataclass(frozen=True)
class LookaheadParams:
    start: int = 3          # the first decision looked ahead (0-2: the team's first goals)
    every: int = 12         # decisions between lookahead decisions
    candidates: int = 3     # frontiers tried at each (nearest frontier's choice among them)
    draws: int = 4          # rollouts per candidate, each with its own future noise
    score: str = "return"   # what the planner maximises: "return" or (minus) "rmse_pose"
    state: str = "truth"    # where a rollout starts: the episode's "truth", or a "belief" draw


def candidate_frontiers(obs, k: int) -> list[int]:
    """Up to `k` allowed frontiers of `obs`: nearest frontier's choice first, then the nearest
    allowed revisiting frontier, then the other allowed exploration frontiers by distance."""
    fr = obs.frontiers
    d = np.linalg.norm(fr.xy - obs.pose[:2], axis=1)
    out = [preferred_exploration(fr.allowed, fr.kind, d)]   # nearest frontier's choice
    revisit = np.flatnonzero(fr.allowed & (fr.kind == REVISIT))
    if len(revisit):
        out.append(int(revisit[np.argmin(d[revisit])]))
    explore = np.flatnonzero(fr.allowed & (fr.kind == EXPLORATION))
    for i in explore[np.argsort(d[explore], kind="stable")]:
        if int(i) not in out:
            out.append(int(i))
    return out[:k]


class Scripted:
    """Nearest frontier, except at the decisions in `script` ({decision: frontier index})."""

    def __init__(self, script: dict[int, int]):
        self.script, self.k = dict(script), 0

    def reset(self, seed: int) -> None:
        self.k = 0

    def choose(self, obs) -> int:
        k, self.k = self.k, self.k + 1
        return self.script[k] if k in self.script else nearest_exploration(obs.frontiers, obs.pose)


def _run(task: EvalTask, script: dict[int, int], renoise_at: int | None = None,
         draw: int = 0, capture: int | None = None, belief: bool = False) -> tuple[dict, object]:
    """One episode of `Scripted(script)`: its metrics, and the observation at decision `capture`
    (None when the episode ended before it). With `renoise_at`, the noise after that decision is
    draw `draw`'s, and with `belief` the truth so far too (`pipeline.belief.resample_truth`)."""
    env = TeamEnv(task.world, sim_for(task))
    seen = {}

    def hook(env_, obs, _action, k):
        if k == capture:
            seen["obs"] = obs
        if k == renoise_at:
            if belief:
                resample_truth(env_, np.random.default_rng(
                    [task.episode_seed, BELIEF_STREAM, k, draw]))
            env_.renoise(k, draw)

    s = run_episode(env, Scripted(script), seed=task.episode_seed, rp=task.reward,
                    on_decision=hook)
    metrics = {"success": s.why == "explored", "why": s.why, "rmse_pose": s.rmse_pose,
               "rmse_landmark": s.rmse_landmark, "return_mean": float(s.returns.mean()),
               "distance_total": float(s.distance.sum()), "steps": s.steps,
               "decisions": s.decisions, "exploration_ratio": s.eta}
    return metrics, seen.get("obs")


def _episode(task: EvalTask) -> dict:
    """The columns that name a row's episode."""
    return {"map_set": task.map_set, "map": task.map_index, "seed": task.seed_index,
            "episode_seed": task.episode_seed}


def score_value(metrics: dict, score: str) -> float:
    """What the planner maximises of an episode's metrics: its mean return, or minus its final
    pose RMSE."""
    return metrics["return_mean"] if score == "return" else -metrics["rmse_pose"]


def lookahead_episode(task: EvalTask, p: LookaheadParams) -> list[dict]:
    """The lookahead planner's episode, nearest frontier's, and every rollout (rows)."""
    if p.score not in SCORES:
        raise ValueError(f"score must be one of {SCORES}, got {p.score!r}")
    if p.state not in STATES:
        raise ValueError(f"state must be one of {STATES}, got {p.state!r}")
    ident = _episode(task)
    script: dict[int, int] = {}    # lookahead decision -> the frontier committed to
    nearest: dict[int, int] = {}   # lookahead decision -> nearest frontier's choice there
    rows = []
    k = p.start
    while True:
        metrics, obs = _run(task, script, capture=k)
        if not script:
            rows.append({**ident, "kind": "nearest", **metrics})
        if obs is None:   # the committed episode ended before decision k
            break
        cands = candidate_frontiers(obs, p.candidates)
        means = []
        for rank, c in enumerate(cands):
            scores = []
            for m in range(p.draws if len(cands) > 1 else 0):
                out, _ = _run(task, {**script, k: c}, renoise_at=k, draw=m,
                              belief=p.state == "belief")
                scores.append(score_value(out, p.score))
                rows.append({**ident, "kind": "rollout", "decision": k, "robot": obs.robot,
                             "candidate": rank, "frontier": c,
                             "frontier_kind": int(obs.frontiers.kind[c]), "draw": m, **out})
            means.append(np.mean(scores) if scores else 0.0)
        nearest[k], script[k] = cands[0], cands[int(np.argmax(means))]
        k += p.every
    rows.append({**ident, "kind": "lookahead", **metrics, "lookaheads": len(script),
                 "departures": sum(script[j] != nearest[j] for j in script)})
    return rows


def lookahead_or_failure(task: EvalTask, p: LookaheadParams) -> list[dict]:
    """`lookahead_episode`, never raising: an episode the simulator could not finish is one row
    of kind "failed" with why (its other rows are dropped)."""
    try:
        return lookahead_episode(task, p)
    except Exception as err:   # recorded, never raised: a failure is a row, not a gap
        return [{**_episode(task), "kind": "failed",
                 "why": f"error: {type(err).__name__}: {err}"}]
