"""The paper's claim as bars: a learned team against the classic planners on one cell's episodes.

Each bar is the one the project's claim states (README, "Headline results"): success at least the
best planner's; pose and landmark RMSE below nearest frontier's and cost-utility's (the paired
interval below zero and a probability of improvement of at least `p_min`) and not worse than EM's
(a paired mean difference of at most zero); the paper's return above every planner's (the paired
interval above zero); the team distance at the end of a successful episode at most
`distance_ratio` times nearest frontier's. The paired rows are `paired_differences`'s, so every
interval and probability is the tables' own.
"""

import numpy as np
import pandas as pd

PLANNERS = ("nearest", "cost_utility", "em")
# the planners whose accuracy a learned team must beat (interval and P); against the others
# (EM) it must only not be worse
BEAT_ACCURACY = ("nearest", "cost_utility")
COLUMNS = ["learner", "target", "baseline", "value", "ci_lo", "ci_hi", "p_improvement", "bar",
           "met"]


def target_table(episodes: pd.DataFrame, paired: pd.DataFrame, learner: str = "learned",
                 planners=PLANNERS, p_min: float = 0.6,
                 distance_ratio: float = 1.15) -> pd.DataFrame:
    """One row per bar for `learner` against the `planners` present in `episodes` (one cell) and
    `paired` (that cell's rows of `paired_differences`); empty when the learner or nearest
    frontier did not run. `value` is the paired mean difference (learner − planner), but for
    success the learner's rate less the best planner's and for distance the ratio."""
    ran = set(episodes["method"])
    planners = [p for p in planners if p in ran]
    if learner not in ran or "nearest" not in planners:
        return pd.DataFrame(columns=COLUMNS)
    pair = paired[paired["method"] == learner].set_index(["baseline", "metric"])
    rate = episodes.groupby("method")["success"].mean()
    rows = []

    def add(target, baseline, value, lo, hi, p, bar, met):
        rows.append(dict(zip(COLUMNS, (learner, target, baseline, float(value), float(lo),
                                       float(hi), float(p), bar, bool(met)))))

    best = max(planners, key=lambda p: (rate[p], p))
    r = pair.loc[(best, "success_rate")]
    add("success", best, rate[learner] - rate[best], r["ci_lo"], r["ci_hi"], r["p_improvement"],
        "learner's rate >= the best planner's", rate[learner] >= rate[best])
    for metric, target in (("rmse_pose", "pose RMSE"), ("rmse_landmark", "landmark RMSE")):
        for b in planners:
            r = pair.loc[(b, metric)]
            if b in BEAT_ACCURACY:
                bar, met = f"interval < 0 and P >= {p_min}", \
                    r["ci_hi"] < 0 and r["p_improvement"] >= p_min
            else:
                bar, met = "mean <= 0", r["mean_diff"] <= 0
            add(target, b, r["mean_diff"], r["ci_lo"], r["ci_hi"], r["p_improvement"], bar, met)
    for b in planners:
        r = pair.loc[(b, "return_mean")]
        add("return", b, r["mean_diff"], r["ci_lo"], r["ci_hi"], r["p_improvement"],
            "interval > 0", r["ci_lo"] > 0)
    # (no ratio, and the bar not met, where the learner or nearest frontier never succeeded)
    at_success = episodes[episodes["success"].astype(bool)].groupby("method")["distance_total"]
    at_success = at_success.mean()
    ratio = at_success.get(learner, np.nan) / at_success.get("nearest", np.nan)
    add("distance at success", "nearest", ratio, np.nan, np.nan, np.nan,
        f"ratio <= {distance_ratio}", ratio <= distance_ratio)
    return pd.DataFrame(rows, columns=COLUMNS)


def markdown(table: pd.DataFrame) -> str:
    """The bars as a markdown table, with one line per learner saying whether all were met."""
    if table.empty:
        return "no learned team and nearest frontier in this cell: no targets to read\n"
    lines = ["| learner | target | against | value [95 %] (P) | bar | met |",
             "| --- | --- | --- | --- | --- | --- |"]
    for _, r in table.iterrows():
        if r["target"] == "distance at success":
            value = f"{r['value']:.3f} ×"
        else:
            digits = 1 if r["target"] == "return" else 3
            value = f"{r['value']:+.{digits}f} [{r['ci_lo']:+.{digits}f}, {r['ci_hi']:+.{digits}f}]"
            if r["target"].endswith("RMSE"):
                value += f" (P {r['p_improvement']:.2f})"
        lines.append(f"| {r['learner']} | {r['target']} | {r['baseline']} | {value} | "
                     f"{r['bar']} | {'yes' if r['met'] else '**no**'} |")
    lines.append("")
    for learner, g in table.groupby("learner", sort=False):
        missed = g[~g["met"]]
        lines.append(f"{learner}: every bar met" if missed.empty else
                     f"{learner}: {len(missed)} of {len(g)} bars missed")
    return "\n".join(lines) + "\n"
