"""Aggregation against hand-computed values, the diff, and every figure from smoke outputs."""

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.aggregate import (improvement_table, interval_stream, iqm, metrics_json,
                                         paired_differences,
                                         probability_of_improvement, stratified_bootstrap_ci,
                                         summarise, variant_table)
from pipeline.analysis.diffing import Tolerance, compare, format_rows


def _episodes():
    rows = []
    # two methods on three maps, two seeds each; "a" explores more on every map
    vals = {"a": [[0.9, 0.8], [0.7, 0.9], [0.6, 0.8]], "b": [[0.5, 0.6], [0.7, 0.4], [0.6, 0.5]]}
    for method, per_map in vals.items():
        for m, seeds in enumerate(per_map):
            for s, v in enumerate(seeds):
                rows.append({"method": method, "team_size": 3, "comm": "perfect",
                             "noise": "paper", "map_set": "main", "map": m, "seed": s, "exploration_ratio": v,
                             "rmse_pose": 1 - v, "rmse_landmark": 0.1, "distance_total": 100.0,
                             "distance_max": 40.0, "success": v >= 0.85, "failed": False,
                             "decision_ms": 1.0})
    rows.append({"method": "b", "team_size": 3, "comm": "perfect", "noise": "paper",
                 "map_set": "main", "map": 2,
                 "seed": 2, "success": False, "failed": True, "why": "error: boom"})
    return pd.DataFrame(rows)


def test_variant_table_pairs_each_variant_with_each_baseline():
    ep = _episodes()
    ep = ep[~ep["failed"]].assign(return_mean=lambda d: 100 * d["exploration_ratio"])
    # a variant that earns 5 more than "a" on every episode, from another run (a second
    # training seed of it averages in per episode)
    c = ep[ep["method"] == "a"].assign(method="a[other]", train_seed=0,
                                       return_mean=lambda d: d["return_mean"] + 5)
    c2 = c.assign(train_seed=1, return_mean=lambda d: d["return_mean"] + 2)
    t = variant_table(pd.concat([ep, c, c2]), ["a", "a[other]"], ["b"], n_resamples=200,
                      against=("return_mean",)).set_index("variant")
    a_minus_b = 100 * (np.array([0.9, 0.8, 0.7, 0.9, 0.6, 0.8]) -
                       np.array([0.5, 0.6, 0.7, 0.4, 0.6, 0.5])).mean()
    assert t.loc["a", "return_mean - b"].startswith(f"{a_minus_b:+.3f}")
    assert t.loc["a[other]", "return_mean - b"].startswith(f"{a_minus_b + 6:+.3f}")
    assert t.loc["a", "success_rate"].startswith("0.333")   # 0.9 twice of six


def test_iqm_is_the_25_percent_trimmed_mean():
    assert iqm(np.array([1.0, 2, 3, 4, 5, 6, 7, 100])) == pytest.approx(np.mean([3, 4, 5, 6]))


def test_summary_means_failures_and_interval():
    s = summarise(_episodes(), n_resamples=500)
    a = s[(s["method"] == "a") & (s["metric"] == "exploration_ratio")].iloc[0]
    assert a["mean"] == pytest.approx(np.mean([0.9, 0.8, 0.7, 0.9, 0.6, 0.8]))
    assert a["std"] == pytest.approx(np.std([0.9, 0.8, 0.7, 0.9, 0.6, 0.8], ddof=1))
    assert a["ci_lo"] <= a["mean"] <= a["ci_hi"] and a["ci_lo"] < a["ci_hi"]
    b_succ = s[(s["method"] == "b") & (s["metric"] == "success_rate")].iloc[0]
    # the crashed episode counts: 7 episodes, none successful; it is not a gap
    assert b_succ["n"] == 7 and b_succ["n_failed"] == 1 and b_succ["mean"] == 0.0
    a_succ = s[(s["method"] == "a") & (s["metric"] == "success_rate")].iloc[0]
    assert a_succ["mean"] == pytest.approx(2 / 6)


def test_an_interval_does_not_depend_on_the_other_methods_in_the_table():
    """Adding a method (a user's new planner) moves no other method's interval, in the summary
    or in the paired differences; a different tables seed does move them."""
    ep = _episodes()
    c = ep[ep["method"] == "a"].assign(method="aa", exploration_ratio=lambda d: d[
        "exploration_ratio"] - 0.1)
    cols = ["method", "metric", "ci_lo", "ci_hi"]
    alone = summarise(ep, n_resamples=300)[cols]
    more = summarise(pd.concat([ep, c]), n_resamples=300)[cols]
    pd.testing.assert_frame_equal(alone, more[more["method"] != "aa"].reset_index(drop=True))
    pc = ["method", "baseline", "metric", "ci_lo", "ci_hi"]
    p_alone = paired_differences(ep, n_resamples=300)[pc]
    p_more = paired_differences(pd.concat([ep, c]), n_resamples=300)[pc]
    keep = (p_more["method"] != "aa") & (p_more["baseline"] != "aa")
    pd.testing.assert_frame_equal(p_alone, p_more[keep].reset_index(drop=True))
    draw = lambda *a: interval_stream(*a).integers(0, 2**31, 4).tolist()  # noqa: E731
    assert draw(0, "a", 3, "rmse_pose") == draw(0, "a", 3, "rmse_pose")
    assert draw(0, "a", 3, "rmse_pose") != draw(1, "a", 3, "rmse_pose")
    assert draw(0, "a", 3, "rmse_pose") != draw(0, "aa", 3, "rmse_pose")


def test_stratified_bootstrap_resamples_within_maps():
    rng = np.random.default_rng(0)
    # each map's episodes are constant: resampling within maps cannot move the mean
    v = np.array([1.0, 1.0, 5.0, 5.0])
    lo, hi = stratified_bootstrap_ci(v, np.array([0, 0, 1, 1]), rng, 200)
    assert lo == hi == 3.0
    lo, hi = stratified_bootstrap_ci(v, np.array([0, 1, 2, 3]), rng, 200)  # one per map
    assert lo < 3.0 < hi


def test_probability_of_improvement_by_hand():
    e = _episodes()
    x, y = e[e["method"] == "a"], e[e["method"] == "b"]
    # map 0: a {0.9, 0.8} vs b {0.5, 0.6}: 4/4; map 1: {0.7, 0.9} vs {0.7, 0.4}: (0.5+1+1+1)/4;
    # map 2: {0.6, 0.8} vs {0.6, 0.5} (the failed b has no value): (0.5+1+1+1)/4
    expect = np.mean([1.0, 3.5 / 4, 3.5 / 4])
    assert probability_of_improvement(x, y, "exploration_ratio") == pytest.approx(expect)
    assert probability_of_improvement(x, y, "rmse_pose", higher_is_better=False) == \
        pytest.approx(expect)
    t = improvement_table(paired_differences(
        e.assign(method=e["method"].replace({"a": "learned"})), n_resamples=200))
    assert set(t["baseline"]) == {"b"}


def test_metrics_json_is_flat_and_sorted():
    m = metrics_json(summarise(_episodes(), n_resamples=200), team_size=3)
    assert list(m) == sorted(m)
    assert "a/exploration_ratio" in m and "a/exploration_ratio_lo" in m and \
        "b/success_rate_hi" in m
    assert all(isinstance(v, float) or v is None for v in m.values())


TOL = Tolerance(rtol=1e-6, atol=1e-9, learned_rtol=0.05, learned_atol=0.02,
                ignore=("decision_ms",))


def test_diff_flags_a_known_change_only():
    old = {"nearest/rmse_pose": 0.5, "learned/rmse_pose": 0.5, "em/decision_ms": 3.0,
           "nearest/exploration_ratio": 0.7}
    same = compare(old, dict(old), TOL)
    assert not any(r["flagged"] for r in same)
    assert "no metric beyond tolerance" in format_rows(same)
    new = dict(old, **{"nearest/rmse_pose": 0.6, "learned/rmse_pose": 0.51,
                       "em/decision_ms": 9.0})
    rows = {r["key"]: r for r in compare(old, new, TOL)}
    assert rows["nearest/rmse_pose"]["flagged"]
    assert rows["nearest/rmse_pose"]["delta"] == pytest.approx(0.1)
    assert rows["nearest/rmse_pose"]["rel"] == pytest.approx(0.2)
    assert not rows["learned/rmse_pose"]["flagged"]      # within the learned band
    assert not rows["em/decision_ms"]["flagged"]          # timings are never flagged
    text = format_rows(list(rows.values()))
    assert "CHANGED" in text and "1 metric(s) beyond tolerance" in text
    added = compare(old, dict(old, **{"em/rmse_pose": 0.3}), TOL)
    assert [r["key"] for r in added if r["flagged"]] == ["em/rmse_pose"]


def test_smoke_pipeline_end_to_end(smoke_outputs):
    root, cfg = smoke_outputs
    res = root / "results" / "smoke"
    for f in ("summary.csv", "summary.md", "summary.tex", "episodes.csv", "decisions.csv",
              "metrics.json", "improvement.csv", "paired.csv"):
        assert (res / f).is_file(), f
    eps = pd.read_csv(res / "episodes.csv")
    for col in ("method", "map", "seed", "team_size", "comm", "exploration_ratio", "rmse_pose",
                "rmse_landmark", "distance_total", "distance_max", "steps", "decisions",
                "success", "why"):
        assert col in eps.columns
    assert not eps["failed"].any()
    dec = pd.read_csv(res / "decisions.csv")
    for col in ("episode_id", "robot", "step", "eta", "rmse_pose", "rmse_landmark", "distance",
                "frontier_type", "ex", "ey", "etheta", "cxx", "cxy", "cyy", "ctt"):
        assert col in dec.columns
    m = json.loads((res / "metrics.json").read_text())
    for method in cfg.evaluate.methods:
        for metric in ("exploration_ratio", "rmse_pose", "rmse_landmark", "distance_total",
                       "success_rate", "decision_ms"):
            assert f"{method}/{metric}" in m and f"{method}/{metric}_lo" in m


FIGURES = ("fig3_virtual_map", "fig4_learning_curve", "fig5_revisit", "rmse_vs_distance",
           "eta_vs_distance", "final_metrics", "team_size_scaling", "comm_robustness")


@pytest.mark.parametrize("name", FIGURES)
def test_every_figure_builds_as_pdf_and_png(smoke_outputs, name):
    root, _ = smoke_outputs
    figs = root / "paper_figs" / "smoke"
    for ext in ("pdf", "png"):
        p = figs / f"{name}.{ext}"
        assert p.is_file() and p.stat().st_size > 1000, p


def test_the_sweep_figures_are_drawn_only_for_a_sweep():
    """The paper grid (base cell with learned_nocomm, map-size sweep) draws no team-size or
    communication figure; paper_sweeps' grid draws both, from its main-map cells."""
    from pipeline.stages.figures import sweep_cells
    base = [(m, 3, "perfect", "main") for m in ("learned", "nearest")] + \
        [("learned_nocomm", 3, "none", "main"), ("learned", 3, "perfect", "large")]
    cols = ["method", "team_size", "comm", "map_set"]
    assert sweep_cells(pd.DataFrame(base, columns=cols), 3) == (None, None)
    more = pd.DataFrame(base + [("nearest", 4, "perfect", "main"),
                                ("nearest", 3, "drop50", "main"),
                                ("nearest", 5, "drop50", "main")], columns=cols)
    sizes, comms = sweep_cells(more, 3)
    assert sorted(sizes["team_size"]) == [3, 3, 4]
    assert sorted(comms["comm"]) == ["drop50", "none", "perfect", "perfect"]


def test_select_keeps_the_best_validated_candidate(smoke_outputs):
    import torch
    root, cfg = smoke_outputs
    sel = next((root / "results" / "select").glob("*/selection.csv")).parent
    train = next((root / "results" / "train").glob("*/policy.pt")).parent
    table = pd.read_csv(sel / "selection.csv")
    snaps = sorted(p.stem for p in (train / "snapshots").glob("*.pt"))
    assert list(table["candidate"]) == snaps + ["final"]
    evidence = json.loads((sel / "heldout.json").read_text())
    best = table.loc[table["validation_return"].idxmax(), "candidate"]
    assert evidence["selected"] == best and evidence["criterion"] == cfg.select.criterion
    assert (table[["validation_rmse_pose", "validation_rmse_landmark"]] > 0).all().all()
    src = train / "policy.pt" if best == "final" else train / "snapshots" / f"{best}.pt"
    a, b = torch.load(src, weights_only=True), torch.load(sel / "policy.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
    lo, hi = evidence["heldout_diff_ci95"]
    assert lo <= evidence["heldout_diff_mean"] <= hi
    from pipeline.analysis.learning import window_gain
    log = pd.read_csv(train / "train_log.csv")
    assert evidence["episodes"] == len(log)
    assert evidence["curve"] == window_gain(log["return_mean"].to_numpy())


def test_window_gain_matches_the_normal_interval_of_a_difference_of_means():
    from pipeline.analysis.learning import window_gain
    rng = np.random.default_rng(11)
    r = np.r_[rng.normal(0.0, 1.0, 300), rng.normal(1.0, 3.0, 2400), rng.normal(2.0, 2.0, 300)]
    g = window_gain(r, 0.1)
    first, last = r[:300], r[-300:]
    assert g["n"] == 300 and g["first"] == pytest.approx(first.mean())
    assert g["diff"] == pytest.approx(last.mean() - first.mean())
    half = 1.96 * np.sqrt(first.var(ddof=1) / 300 + last.var(ddof=1) / 300)
    lo, hi = g["ci95"]
    assert lo == pytest.approx(g["diff"] - half, abs=0.1 * half)
    assert hi == pytest.approx(g["diff"] + half, abs=0.1 * half)
    assert window_gain(r, 0.1) == g            # seeded
    with pytest.raises(ValueError, match="fraction"):
        window_gain(r, 0.7)
    with pytest.raises(ValueError, match="too few"):
        window_gain(r[:1], 0.1)
