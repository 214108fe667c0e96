"""Policies asked at the lookahead planner's decisions (`pipeline.lookahead_choices`), their
picks scored by its rollouts (`pipeline.analysis.choices`), and the `choices` stage."""

import shutil

import numpy as np
import pandas as pd
import pytest

from pipeline.agents.baselines import NearestFrontier
from pipeline.agents.training import net_params, reward_params
from pipeline.analysis.choices import choices_table, pick_worth
from pipeline.cache import Pipeline
from pipeline.config import load_config
from pipeline.evaluation import grid, sim_for
from pipeline.headroom import LookaheadParams, Scripted, lookahead_episode
from pipeline.lookahead_choices import candidates_of, committed_script, policy_choices
from pipeline.sim.episode import TeamEnv
from pipeline.sim.rollout import run_episode
from pipeline.sim.world import generate_maps
from pipeline.stages import STAGES
from pipeline.stages import choices as choices_stage

PARAMS = LookaheadParams(start=2, every=4, candidates=2, draws=2, score="rmse_pose")


@pytest.fixture(scope="module")
def planned():
    """A smoke episode of the lookahead planner: its task and rows."""
    cfg = load_config("smoke", ["evaluate.methods=[nearest]", "evaluate.sweeps=[]",
                                "evaluate.map_sets=[]", "evaluate.seeds=1"])
    task = grid(cfg, {"main": generate_maps(cfg.maps)}, None, reward_params(cfg),
                net_params(cfg))[0]
    rows = pd.DataFrame(lookahead_episode(task, PARAMS))
    return task, rows


def test_the_committed_script_replays_the_planners_episode(planned):
    task, rows = planned
    ro = rows[rows["kind"] == "rollout"]
    assert ro["decision"].nunique() >= 2
    script = committed_script(ro, PARAMS.score)
    s = run_episode(TeamEnv(task.world, sim_for(task)), Scripted(script),
                    seed=task.episode_seed, rp=task.reward)
    (la,) = rows[rows["kind"] == "lookahead"].itertuples()
    assert (s.rmse_pose, s.steps, s.decisions) == (la.rmse_pose, la.steps, la.decisions)
    # the planner departed from nearest frontier, and the other score would not have there:
    # a script read with the wrong score or the wrong extreme would replay another episode
    assert la.departures >= 1 and committed_script(ro, "return") != script
    with pytest.raises(ValueError, match="score"):
        committed_script(ro, "distance")


def test_nearest_frontier_asked_at_the_decisions_picks_the_first_candidate(planned):
    task, rows = planned
    ro = rows[rows["kind"] == "rollout"]
    script, cands = committed_script(ro, PARAMS.score), candidates_of(ro)
    picks = policy_choices(task, script, {"nearest": NearestFrontier()}, cands)
    assert [p["decision"] for p in picks] == sorted(script)
    assert all(p["frontier"] == cands[p["decision"]][0] for p in picks)
    wrong = {k: c[::-1] for k, c in cands.items()}   # not the states the planner met
    with pytest.raises(RuntimeError, match="candidates"):
        policy_choices(task, script, {"nearest": NearestFrontier()}, wrong)


def test_a_pick_is_worth_its_candidates_mean_over_the_draws_minus_nearests():
    ident = {"map_set": "main", "map": 0, "seed": 0, "decision": 5}
    ro = pd.DataFrame([{**ident, "candidate": c, "frontier": f, "draw": m,
                        "return_mean": r, "rmse_pose": e}
                       for c, f, draws in ((0, 7, [(10.0, 0.5), (12.0, 0.7)]),
                                           (1, 3, [(20.0, 0.2), (16.0, 0.4)]))
                       for m, (r, e) in enumerate(draws)])
    picks = pd.DataFrame([{**ident, "policy": p, "frontier": f}
                          for p, f in (("a", 3), ("b", 7), ("c", 9))])
    w = pick_worth(ro, picks).set_index("policy")
    assert w.loc["a", "rank"] == 1 and w.loc["b", "rank"] == 0 and w.loc["c", "rank"] == -1
    assert w.loc["a", "d_return_mean"] == pytest.approx(18.0 - 11.0)
    assert w.loc["a", "d_rmse_pose"] == pytest.approx(0.3 - 0.6)
    assert w.loc["b", "d_rmse_pose"] == 0.0 and np.isnan(w.loc["c", "d_rmse_pose"])
    table = choices_table(pick_worth(ro, picks), n_resamples=50).set_index("policy")
    assert table.loc["a", "another candidate"] == "1.00"
    assert table.loc["c", "no candidate"] == "1.00"
    assert table.loc["c", "pose RMSE (m) − nearest's choice"].startswith("+0.000")
    assert table.loc["a", "pose RMSE (m), per pick of another candidate"] == "-0.300"


def test_the_stage_scores_the_trained_policies_picks(smoke_outputs, tmp_path):
    root, _ = smoke_outputs
    shutil.copytree(root, tmp_path / "root")
    cfg = load_config("smoke", ["headroom.maps=2", "headroom.every=6", "headroom.draws=2",
                                "headroom.candidates=2", "headroom.workers=1"])
    pipe = Pipeline(STAGES, root=tmp_path / "root")
    folder = pipe.ensure("choices", cfg, log=lambda s: None)
    worth = pd.read_csv(folder / "choices.csv")
    hr = pd.read_csv(pipe.folder("headroom", cfg) / "rows.csv")
    looked = hr[hr["kind"] == "rollout"][["map", "seed", "decision"]].drop_duplicates()
    for policy, w in worth.groupby("policy"):
        assert len(w) == len(looked), policy         # every lookahead decision, once
    check = worth[worth["policy"] == "nearest frontier (check)"]
    assert (check["rank"] == 0).all() and (check["d_rmse_pose"] == 0).all()
    assert {f"learned, seed {s}" for s in cfg.train.seeds} <= set(worth["policy"])
    assert "| learned, every seed |" in (folder / "table.md").read_text()
    # headroom rows without a lookahead decision (every episode failed, say): the stage says so
    inputs = pipe.input_folders("choices", cfg)
    hr[hr["kind"] != "rollout"].to_csv(tmp_path / "rows.csv", index=False)
    with pytest.raises(ValueError, match="no lookahead decision"):
        choices_stage.run(cfg, {**inputs, "headroom": tmp_path}, tmp_path)
