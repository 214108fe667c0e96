"""The lookahead planner (`pipeline.headroom`), the future noise drawn afresh
(`TeamEnv.renoise`), and its table (`pipeline.analysis.headroom`)."""

import numpy as np
import pandas as pd
import pytest

from pipeline.agents.baselines import NearestFrontier, nearest_exploration
from pipeline.analysis.headroom import decision_gains, episode_differences, headroom_table
from pipeline.evaluation import run_task, sim_for
from pipeline.headroom import (LookaheadParams, Scripted, candidate_frontiers,
                               lookahead_episode)
from pipeline.mapping.frontiers import EXPLORATION, REVISIT
from pipeline.sim.episode import TeamEnv
from pipeline.sim.rollout import run_episode


def _odometry_after(task, steps_before: int, key: tuple | None, steps_after: int = 5):
    """The odometry the team measures for `steps_after` steps after `steps_before` steps toward
    fixed goals, the noise renewed with `key` in between (None: the episode's own)."""
    env = TeamEnv(task.world, sim_for(task))
    env.reset(seed=task.episode_seed)
    goals = task.world.starts[:env.n, :2] + np.array([6.0, 0.0])
    tw = env.true_world
    for _ in range(steps_before):
        tw.drive(env.knowledge.believed_poses(), goals)
    if key is not None:
        env.renoise(*key)
    return np.array([z for _ in range(steps_after)
                     for z, _ in tw.drive(env.knowledge.believed_poses(), goals)])


def test_renoise_keeps_the_state_and_redraws_only_the_future(smoke_tasks):
    t = smoke_tasks[0]
    own = _odometry_after(t, 3, None)
    a, a2, b = (_odometry_after(t, 3, k) for k in ((7, 0), (7, 0), (7, 1)))
    assert np.array_equal(a, a2)                     # a key is a seed: the same draws again
    assert not np.allclose(a, own) and not np.allclose(a, b)
    # the state at the renewal is the episode's own: the first measured motion is the same
    # command, only its noise differs, so it stays within the noise of the episode's own
    assert np.allclose(a[0], own[0], atol=0.05)


def test_scripted_with_no_script_is_nearest_frontier(smoke_tasks):
    t = smoke_tasks[1]
    env = TeamEnv(t.world, sim_for(t))
    ours = run_episode(env, Scripted({}), seed=t.episode_seed, rp=t.reward)
    row, _ = run_task(t)
    assert (ours.rmse_pose, ours.steps, ours.decisions) == \
        (row["rmse_pose"], row["steps"], row["decisions"])


def test_candidates_start_with_nearest_and_are_allowed(smoke_tasks):
    t = smoke_tasks[0]
    seen = []
    run_episode(TeamEnv(t.world, sim_for(t)), NearestFrontier(), seed=t.episode_seed,
                rp=t.reward, on_decision=lambda _e, obs, _a, _k: seen.append(obs))
    assert seen
    for obs in seen:
        c = candidate_frontiers(obs, 4)
        fr = obs.frontiers
        assert c[0] == nearest_exploration(fr, obs.pose)
        assert len(set(c)) == len(c) and all(fr.allowed[i] for i in c)
        assert len(c) <= 4
        if int((fr.allowed & (fr.kind == EXPLORATION)).sum()) >= 4:
            assert len(c) == 4
        if (fr.allowed & (fr.kind == REVISIT)).any() and len(c) > 1:
            assert fr.kind[c[1]] == REVISIT


def test_lookahead_commits_to_the_best_rollout_and_replays_it(smoke_tasks):
    t = smoke_tasks[2]
    p = LookaheadParams(start=3, every=7, candidates=3, draws=2, score="rmse_pose")
    rows = pd.DataFrame(lookahead_episode(t, p))
    assert (rows["kind"] == "nearest").sum() == 1 and (rows["kind"] == "lookahead").sum() == 1
    ro = rows[rows["kind"] == "rollout"]
    assert len(ro) > 0 and set(ro["draw"]) == {0, 1}
    script = {}
    for k, g in ro.groupby("decision"):
        means = g.groupby("candidate")["rmse_pose"].mean()
        best = int(means.idxmin())
        script[int(k)] = int(g.loc[g["candidate"] == best, "frontier"].iloc[0])
    # the committed episode is nearest frontier with those choices, on the episode's own noise
    replay = run_episode(TeamEnv(t.world, sim_for(t)), Scripted(script), seed=t.episode_seed,
                         rp=t.reward)
    la = rows[rows["kind"] == "lookahead"].iloc[0]
    assert la["rmse_pose"] == replay.rmse_pose and la["steps"] == replay.steps
    nearest_choice = {int(k): int(g.loc[g["candidate"] == 0, "frontier"].iloc[0])
                      for k, g in ro.groupby("decision")}
    assert la["departures"] == sum(script[k] != nearest_choice[k] for k in script)
    # rollouts of one candidate on different draws are different futures
    assert ro.groupby(["decision", "candidate"])["rmse_pose"].nunique().max() > 1


def _synthetic_rows() -> pd.DataFrame:
    """Two decisions of one episode, two candidates, four draws, with known gains."""
    rows = []
    ident = {"map_set": "main", "map": 0, "seed": 0}
    # decision 3: candidate 1 is 0.1 m better on every draw; decision 9: 0.2 m worse on even
    # draws and 0.3 m better on odd ones (the even draws choose nearest's, scored 0)
    base = [0.5, 0.6, 0.4, 0.7]
    for d, delta in ((3, [-0.1, -0.1, -0.1, -0.1]), (9, [0.2, -0.3, 0.2, -0.3])):
        for m in range(4):
            for c, v in ((0, base[m]), (1, base[m] + delta[m])):
                rows.append({**ident, "kind": "rollout", "decision": d, "candidate": c,
                             "frontier": c, "draw": m, "rmse_pose": v,
                             "return_mean": -10 * v})
    rows.append({**ident, "kind": "nearest", "rmse_pose": 0.5, "return_mean": 30.0,
                 "success": True, "distance_total": 100.0})
    rows.append({**ident, "kind": "lookahead", "rmse_pose": 0.4, "return_mean": 31.0,
                 "success": True, "distance_total": 104.0, "departures": 1})
    return pd.DataFrame(rows)


def test_decision_gains_against_a_hand_computation():
    g = decision_gains(_synthetic_rows()).set_index("decision")
    # pose: positive is better after the sign, so a 0.1 m lower RMSE is a gain of +0.1
    assert g.loc[3, "rmse_pose_heldout"] == pytest.approx(0.1)
    assert g.loc[3, "rmse_pose_hindsight"] == pytest.approx(0.1)
    # decision 9: mean over all draws of candidate 1 is 0.05 m better (the hindsight choice),
    # the even draws prefer nearest's choice, worth 0 on the odd ones
    assert g.loc[9, "rmse_pose_hindsight"] == pytest.approx(0.05)
    assert g.loc[9, "rmse_pose_heldout"] == pytest.approx(0.0)
    assert g.loc[3, "return_mean_heldout"] == pytest.approx(1.0)
    assert g.loc[3, "rmse_pose_noise"] == pytest.approx(np.std([0.5, 0.6, 0.4, 0.7], ddof=1))
    ep = episode_differences(_synthetic_rows()).iloc[0]
    assert (ep["rmse_pose"], ep["return_mean"], ep["distance_total"]) == \
        pytest.approx((-0.1, 1.0, 4.0))
    table = headroom_table(_synthetic_rows(), n_resamples=200)
    assert table.iloc[0]["pose RMSE (m)"].startswith("-0.100")
    # the held-out row in the metric's own sign: pose RMSE lower by 0.05 on average
    assert table.iloc[1]["pose RMSE (m)"].startswith("-0.050")


def test_an_episode_that_fails_is_a_row(smoke_tasks, monkeypatch):
    import pipeline.headroom as hr

    def broken(*_a, **_k):
        raise RuntimeError("indeterminant linear system")

    monkeypatch.setattr(hr, "_run", broken)
    (row,) = hr.lookahead_or_failure(smoke_tasks[0], LookaheadParams())
    assert row["kind"] == "failed" and "indeterminant" in row["why"]
    assert row["map"] == smoke_tasks[0].map_index


def test_the_command_writes_rows_and_prints_the_table(tmp_path, capsys):
    """`python -m pipeline headroom` on one smoke map, from a fresh root; then a bad key."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    args = [sys.executable, "-m", "pipeline", "headroom", "--config", "smoke", "headroom.maps=1",
            "headroom.draws=2", "headroom.every=1000", "headroom.candidates=2",
            "headroom.workers=1"]   # one lookahead decision: the wiring, not the planner
    proc = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "lookahead − nearest, per episode (n = 1)" in proc.stdout
    (rows_csv,) = (tmp_path / "results" / "headroom").glob("*/rows.csv")
    rows = pd.read_csv(rows_csv)
    assert set(rows["kind"]) == {"nearest", "lookahead", "rollout"}
    assert (rows_csv.parent / "manifest.json").exists()
    from pipeline import __main__ as cli    # a bad value: the command's main, in this process
    assert cli.main([*args[3:], "headroom.score=distance"]) == 2
    assert "headroom.score" in capsys.readouterr().err
    # no episode reaches decision 10^5: nothing is looked ahead, and the table says so
    assert cli.main([*args[3:], "headroom.start=100000"]) == 0
    out = capsys.readouterr().out
    assert "0 departures from nearest frontier in 0 lookahead decisions" in out
    assert "(n = 0)" in out and "+0.000 [+0.000, +0.000]" in out
