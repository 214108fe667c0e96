"""choices: the learned policy's picks at the lookahead planner's decisions, scored by its
rollouts (`python -m pipeline choices --config NAME [key=value ...]`).

Reads the headroom stage's rows (the same `headroom.*` keys; it runs first where not cached) and
the learned policy of every training seed (`evaluate.policies`: selected or shipped), replays
each committed lookahead episode (`pipeline.lookahead_choices`) and asks each seed's network, and
nearest frontier as a check (its worth is 0 by construction), which frontier it would take at
each lookahead decision. Writes `choices.csv` (per decision and policy: the pick, its rank among
the candidates, its worth over nearest frontier's choice) and `table.md`
(`pipeline.analysis.choices`; the command prints it). No other stage reads it, and `make all`
does not run it.
"""

import functools
import sys
from pathlib import Path

import pandas as pd

from pipeline.agents.baselines import NearestFrontier
from pipeline.agents.training import GreedyPolicy, load_q, net_params
from pipeline.analysis.choices import DECISION, choices_table, pick_worth
from pipeline.cache import Stage
from pipeline.config import Config
from pipeline.lookahead_choices import candidates_of, committed_script, policy_choices
from pipeline.parallel import LocalExecutor
from pipeline.stages import evaluate as evaluate_stage
from pipeline.stages import headroom as headroom_stage
from pipeline.stages import maps as maps_stage
from pipeline.stages.tables import markdown

PLANNER = "lookahead (its own pick, in hindsight)"


def _ask(job: tuple, weights: dict[int, bytes], net) -> list[dict]:
    task, script, candidates = job
    policies = {f"learned, seed {s}": GreedyPolicy(load_q(net, w)) for s, w in weights.items()}
    policies["nearest frontier (check)"] = NearestFrontier()
    ident = {"map_set": task.map_set, "map": task.map_index, "seed": task.seed_index}
    return [{**ident, **r} for r in policy_choices(task, script, policies, candidates)]


def jobs(cfg: Config, worlds: list, rows: pd.DataFrame) -> list[tuple]:
    """(task, committed script, {decision: candidate frontiers}) of every headroom episode with a
    lookahead decision."""
    ro = rows[rows["kind"] == "rollout"]
    out = []
    for task in headroom_stage.tasks(cfg, worlds):
        ep = ro[(ro["map_set"] == task.map_set) & (ro["map"] == task.map_index)
                & (ro["seed"] == task.seed_index)]
        if ep.empty:
            continue
        out.append((task, committed_script(ep, cfg.headroom.score), candidates_of(ep)))
    return out


def run(cfg: Config, inputs: dict, out: Path) -> None:
    weights = evaluate_stage.policies(cfg, inputs)
    if not weights:
        raise ValueError("choices needs a learned method in evaluate.methods (its policies)")
    rows = pd.read_csv(Path(inputs["headroom"]) / "rows.csv")
    todo = jobs(cfg, maps_stage.load(inputs["maps"]), rows)
    if not todo:
        raise ValueError("the headroom rows hold no lookahead decision to ask at (every episode "
                         "ended before headroom.start, or failed)")
    with LocalExecutor(cfg.headroom.workers) as ex:
        asked = ex.map(functools.partial(_ask, weights=weights, net=net_params(cfg)), todo,
                       progress="choices")
    picks = pd.DataFrame([r for rs in asked for r in rs])
    own = pd.DataFrame([{"map_set": t.map_set, "map": t.map_index, "seed": t.seed_index,
                         "decision": k, "policy": PLANNER, "frontier": f}
                        for t, script, _ in todo for k, f in script.items()])
    worth = pick_worth(rows[rows["kind"] == "rollout"], pd.concat([picks, own]))
    worth = worth.sort_values([*DECISION], kind="stable").reset_index(drop=True)
    worth.to_csv(out / "choices.csv", index=False)
    learned = worth[worth["policy"].str.startswith("learned")].assign(
        policy="learned, every seed")
    table = choices_table(pd.concat([worth, learned]), cfg.tables.seed, cfg.tables.bootstrap)
    h = cfg.headroom
    (out / "table.md").write_text(
        f"{cfg.name}: picks at the {len(own)} lookahead decisions of {len(todo)} headroom "
        f"episodes (score {h.score}), scored by the rollouts of the candidate picked ({h.draws} "
        f"draws; a pick that is no candidate counts 0)\n\n" + markdown(table))
    print(f"choices: {len(own)} decisions x {len(weights)} learned policies", file=sys.stderr)


STAGE = Stage(name="choices", area="results",
              sections=("headroom", "sim", "evaluate.base_seed", "evaluate.policies",
                        "train.reward", "train.net", "tables"),
              inputs=("maps", "headroom"),
              code=("stages/choices.py", "lookahead_choices.py", "analysis/choices.py",
                    "analysis/aggregate.py", "headroom.py", "evaluation.py", "agents", "sim",
                    "mapping", "noise.py", "geometry.py", "parallel.py"),
              run=run, variants=evaluate_stage.policy_configs, exclude=("headroom.workers",))
