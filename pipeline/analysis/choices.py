"""What policies' picks at the lookahead planner's decisions are worth, scored by its rollouts.

`pick_worth` gives, per lookahead decision and policy, the pick's rank among the planner's
candidates (0: nearest frontier's choice, -1: not a candidate, so unscored) and, for a candidate,
its mean return and final pose RMSE over the rollouts' draws minus nearest frontier's choice's.
`choices_table` summarises them per policy: how often the pick is nearest's choice, another
candidate or none, and the mean worth per decision (unscored picks count as nearest's choice:
0, the reading that favours neither) with a bootstrap interval over decisions, maps as strata,
and the mean worth of the picks of another candidate alone.
"""

import numpy as np
import pandas as pd

from pipeline.analysis.aggregate import interval_stream, stratified_bootstrap_ci

DECISION = ["map_set", "map", "seed", "decision"]
METRICS = (("return_mean", "return"), ("rmse_pose", "pose RMSE (m)"))


def pick_worth(rollouts: pd.DataFrame, picks: pd.DataFrame) -> pd.DataFrame:
    """`picks` (DECISION, policy, frontier) with rank and, per metric, `d_<metric>`: the pick's
    mean over the draws minus nearest frontier's choice's (NaN for a pick that is no candidate)."""
    rollouts = rollouts.astype({"decision": int, "candidate": int, "frontier": int})
    picks = picks.astype({"decision": int, "frontier": int})
    means = (rollouts.groupby([*DECISION, "candidate", "frontier"], sort=True)
             [[m for m, _ in METRICS]].mean().reset_index())
    nearest = means[means["candidate"] == 0].set_index(DECISION)
    out = picks.merge(means, on=[*DECISION, "frontier"], how="left")
    out["rank"] = out["candidate"].fillna(-1).astype(int)
    base = nearest.loc[pd.MultiIndex.from_frame(out[DECISION])]
    for m, _ in METRICS:
        out[f"d_{m}"] = out[m].to_numpy(float) - base[m].to_numpy(float)
    return out.drop(columns=["candidate", *(m for m, _ in METRICS)])


def choices_table(worth: pd.DataFrame, seed: int = 0, n_resamples: int = 2000) -> pd.DataFrame:
    """One row per policy (in the order they first appear): decisions, the share of picks that
    are nearest's choice / another candidate / no candidate, the mean worth per decision, and
    per pick of another candidate."""
    table = []
    for policy in dict.fromkeys(worth["policy"]):
        w = worth[worth["policy"] == policy]
        line = {"policy": policy, "decisions": len(w),
                "nearest's choice": f"{(w['rank'] == 0).mean():.2f}",
                "another candidate": f"{(w['rank'] > 0).mean():.2f}",
                "no candidate": f"{(w['rank'] < 0).mean():.2f}"}
        for m, label in METRICS:
            d = w[f"d_{m}"].fillna(0.0).to_numpy(float)
            lo, hi = stratified_bootstrap_ci(d, w["map"].to_numpy(), interval_stream(
                seed, "choices", policy, m), n_resamples=n_resamples)
            line[f"{label} − nearest's choice"] = f"{d.mean():+.3f} [{lo:+.3f}, {hi:+.3f}]"
        away = w[w["rank"] > 0]
        for m, label in METRICS:
            line[f"{label}, per pick of another candidate"] = \
                f"{away[f'd_{m}'].mean():+.3f}" if len(away) else "n/a"
        table.append(line)
    return pd.DataFrame(table)
