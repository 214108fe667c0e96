"""The claim's bars (pipeline/analysis/targets.py) against values computed by hand."""

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.aggregate import paired_differences
from pipeline.analysis.targets import markdown, target_table

MAPS, SEEDS = 6, 5


def _episodes(learner_offset: dict) -> pd.DataFrame:
    """Four methods on the same episodes. Per episode a method's pose RMSE, landmark RMSE, return
    and distance are the planner's base value plus an offset with an episode-level wiggle, so
    every paired difference has a spread; success is a fixed pattern per method."""
    rng = np.random.default_rng(7)
    base = {"nearest": (0.40, 0.40, 300.0, 640.0), "cost_utility": (0.45, 0.44, 290.0, 620.0),
            "em": (0.33, 0.35, 280.0, 680.0)}
    base["learned"] = tuple(b + o for b, o in zip(base["nearest"], learner_offset["values"]))
    fails = {"nearest": {(0, 0)}, "cost_utility": {(0, 0), (1, 1)}, "em": {(0, 0), (1, 1), (2, 2)},
             "learned": learner_offset["fails"]}
    rows = []
    for m in range(MAPS):
        for s in range(SEEDS):
            w = rng.normal(0, 1, 4)   # the episode's draw, shared by every method
            for method, (pose, lm, ret, dist) in base.items():
                jitter = rng.normal(0, 0.01, 4)
                rows.append({"method": method, "team_size": 3, "comm": "perfect", "noise": "paper",
                             "map_set": "main", "map": m, "seed": s,
                             "rmse_pose": pose + 0.05 * w[0] + jitter[0],
                             "rmse_landmark": lm + 0.05 * w[1] + jitter[1],
                             "return_mean": ret + 20 * w[2] + 100 * jitter[2],
                             "distance_total": dist + 10 * w[3] + 100 * jitter[3],
                             "success": (m, s) not in fails[method], "failed": False})
    return pd.DataFrame(rows)


def _table(episodes):
    return target_table(episodes, paired_differences(episodes, n_resamples=400)).set_index(
        ["target", "baseline"])


def test_a_learner_better_in_everything_meets_every_bar():
    e = _episodes({"values": (-0.1, -0.1, 15.0, 60.0), "fails": set()})
    t = _table(e)
    assert t["met"].all() and len(t) == 11
    # success: the learner's rate less the best planner's (nearest, 29 of 30), by hand
    assert t.loc[("success", "nearest"), "value"] == pytest.approx(1 - 29 / 30)
    # distance at success: the mean over each method's successful episodes, their ratio
    ok = e[e["success"]].groupby("method")["distance_total"].mean()
    assert t.loc[("distance at success", "nearest"), "value"] == \
        pytest.approx(ok["learned"] / ok["nearest"])
    # the paired mean difference of a metric is the mean of the per-episode differences
    wide = e.pivot_table(index=["map", "seed"], columns="method", values="rmse_pose")
    assert t.loc[("pose RMSE", "cost_utility"), "value"] == \
        pytest.approx((wide["learned"] - wide["cost_utility"]).mean())
    assert "learned: every bar met" in markdown(t.reset_index())


def test_each_bar_fails_on_its_own_shortfall():
    # one more failure than nearest frontier: success short; 20 % longer trips: distance short
    t = _table(_episodes({"values": (-0.1, -0.1, 15.0, 130.0), "fails": {(0, 0), (3, 3)}}))
    assert not t.loc[("success", "nearest"), "met"]
    assert t.loc[("success", "nearest"), "value"] == pytest.approx(28 / 30 - 29 / 30)
    assert not t.loc[("distance at success", "nearest"), "met"]
    # as accurate as nearest frontier (no interval below zero) and a return no better than it
    t = _table(_episodes({"values": (0.0, 0.0, 0.0, 0.0), "fails": {(0, 0)}}))
    assert t.loc[("success", "nearest"), "met"]          # equal rates meet ">="
    for target in ("pose RMSE", "landmark RMSE"):
        assert not t.loc[(target, "nearest"), "met"]
        assert t.loc[(target, "cost_utility"), "met"]      # 0.05 m below cost-utility's
        assert not t.loc[(target, "em"), "met"]            # worse than EM: mean above zero
    assert not t.loc[("return", "nearest"), "met"] and t.loc[("return", "em"), "met"]
    md = markdown(t.reset_index())
    assert "**no**" in md and "bars missed" in md


def test_a_learner_that_never_succeeds_has_no_distance_ratio():
    every = {(m, s) for m in range(MAPS) for s in range(SEEDS)}
    t = _table(_episodes({"values": (0.0, 0.0, 0.0, 0.0), "fails": every}))
    row = t.loc[("distance at success", "nearest")]
    assert np.isnan(row["value"]) and not row["met"]
    assert t.loc[("success", "nearest"), "value"] == pytest.approx(0 - 29 / 30)
    assert "nan ×" in markdown(t.reset_index())


def test_without_a_learner_or_nearest_frontier_there_is_nothing_to_read():
    e = _episodes({"values": (0.0, 0.0, 0.0, 0.0), "fails": set()})
    assert target_table(e[e["method"] != "learned"], paired_differences(e, n_resamples=50)).empty
    assert target_table(e[e["method"] != "nearest"], paired_differences(e, n_resamples=50)).empty
    assert "no targets" in markdown(target_table(e[e["method"] != "learned"],
                                                 paired_differences(e, n_resamples=50)))
