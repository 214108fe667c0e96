"""Aggregation of evaluation episodes: means, IQM, stratified bootstrap intervals, probability of
improvement (rliable conventions: a task is a map, a run is an evaluation seed).

Failed (crashed) episodes are never dropped: they count as unsuccessful in `success_rate` and in
`n_failed`; the continuous metrics of a cell are over its episodes that produced them.

Every interval draws its resamples from a generator of its own, seeded by the tables' seed and
the interval's labels (cell, method or pair, metric; `interval_stream`): an interval never
depends on which other methods, cells or metrics the table holds, so adding a planner to the
evaluation moves no other method's interval.
"""

import hashlib

import numpy as np
import pandas as pd
from scipy.stats import trim_mean

METRICS = ("exploration_ratio", "rmse_pose", "rmse_landmark", "distance_total", "distance_max",
           "success_rate", "decision_ms")
HIGHER_IS_BETTER = {"exploration_ratio": True, "success_rate": True, "rmse_pose": False,
                    "rmse_landmark": False, "distance_total": False, "distance_max": False,
                    "decision_ms": False, "return_mean": True}
CELL = ["method", "team_size", "comm", "map_set", "noise"]
# The base cell's communication: perfect, or none for the methods that run without it.
BASE_COMMS = ("perfect", "none")


def iqm(x: np.ndarray) -> float:
    """Interquartile mean: the 25 % trimmed mean."""
    x = np.asarray(x, float)
    return float(trim_mean(x, 0.25)) if len(x) else float("nan")


def interval_stream(seed: int, *labels) -> np.random.Generator:
    """The bootstrap generator of one interval: SeedSequence([seed, hash of each label's text])
    (BLAKE2b, stable across processes and Python versions)."""
    words = [int.from_bytes(hashlib.blake2b(str(x).encode(), digest_size=4).digest(), "little")
             for x in labels]
    return np.random.default_rng([seed, *words])


def stratified_bootstrap_ci(values: np.ndarray, strata: np.ndarray, rng: np.random.Generator,
                            n_resamples: int = 2000, level: float = 0.95,
                            stat=np.mean) -> tuple[float, float]:
    """Percentile interval of `stat` with episodes resampled within each stratum (map).

    A stratum with a single episode cannot be resampled within itself; when every stratum has
    one episode (one seed per map) the maps themselves are resampled instead."""
    values = np.asarray(values, float)
    strata = np.asarray(strata)
    ok = np.isfinite(values)
    values, strata = values[ok], strata[ok]
    if len(values) == 0:
        return float("nan"), float("nan")
    groups = [np.flatnonzero(strata == s) for s in np.unique(strata)]
    if all(len(g) == 1 for g in groups):
        groups = [np.arange(len(values))]
    idx = np.concatenate([g[rng.integers(0, len(g), size=(n_resamples, len(g)))] for g in groups],
                         axis=1)
    stats = np.apply_along_axis(stat, 1, values[idx]) if stat is not np.mean else \
        values[idx].mean(axis=1)
    a = (1.0 - level) / 2.0
    return float(np.quantile(stats, a)), float(np.quantile(stats, 1.0 - a))


def probability_of_improvement(x: pd.DataFrame, y: pd.DataFrame, metric: str,
                               higher_is_better: bool = True) -> float:
    """P(X beats Y), averaged over the maps both were run on: within a map, the share of
    (x, y) episode pairs where x is better, ties counting half."""
    probs = []
    for m in sorted(set(x["map"]) & set(y["map"])):
        a = x.loc[x["map"] == m, metric].to_numpy(float)
        b = y.loc[y["map"] == m, metric].to_numpy(float)
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if len(a) == 0 or len(b) == 0:
            continue
        diff = a[:, None] - b[None, :]
        if not higher_is_better:
            diff = -diff
        probs.append(float(np.mean((diff > 0) + 0.5 * (diff == 0))))
    return float(np.mean(probs)) if probs else float("nan")


def _metric_values(group: pd.DataFrame, metric: str) -> np.ndarray:
    if metric == "success_rate":
        return group["success"].astype(float).to_numpy()
    col = group[metric] if metric in group else pd.Series(np.nan, index=group.index)
    return col.to_numpy(float)


def summarise(episodes: pd.DataFrame, seed: int = 0, n_resamples: int = 2000) -> pd.DataFrame:
    """One row per cell (method x team size x comm x map set x noise) and metric."""
    rows = []
    for key, g in episodes.groupby(CELL, sort=True):
        for metric in METRICS:
            v = _metric_values(g, metric)
            fin = v[np.isfinite(v)]
            lo, hi = stratified_bootstrap_ci(v, g["map"].to_numpy(),
                                             interval_stream(seed, *key, metric), n_resamples)
            rows.append({**dict(zip(CELL, key)), "metric": metric, "n": len(g),
                         "n_failed": int(g["failed"].sum()),
                         "mean": float(fin.mean()) if len(fin) else float("nan"),
                         "std": float(fin.std(ddof=1)) if len(fin) > 1 else float("nan"),
                         "iqm": iqm(fin), "ci_lo": lo, "ci_hi": hi})
    return pd.DataFrame(rows)


def improvement_table(paired: pd.DataFrame, learner: str = "learned",
                      metrics=("exploration_ratio", "rmse_pose")) -> pd.DataFrame:
    """P(learned improves on each baseline) per cell the learner ran in: the rows of
    `paired_differences` with the learner first."""
    keep = (paired["method"] == learner) & paired["metric"].isin(metrics)
    cols = ["team_size", "comm", "map_set", "noise", "baseline", "metric", "p_improvement"]
    return paired.loc[keep, cols].reset_index(drop=True)


def metrics_json(summary: pd.DataFrame, team_size: int) -> dict:
    """The flat metrics of the base cell: {"<method>/<metric>": mean, ..._lo, ..._hi}."""
    base = summary[(summary["team_size"] == team_size) & summary["comm"].isin(BASE_COMMS) &
                   (summary["map_set"] == "main") & (summary["noise"] == "paper")]
    out = {}
    for _, r in base.iterrows():
        k = f"{r['method']}/{r['metric']}"
        out[k] = _num(r["mean"])
        out[k + "_lo"] = _num(r["ci_lo"])
        out[k + "_hi"] = _num(r["ci_hi"])
    return dict(sorted(out.items()))


def _num(v) -> float | None:
    v = float(v)
    return round(v, 10) if np.isfinite(v) else None


PAIRED_METRICS = ("exploration_ratio", "success_rate", "rmse_pose", "rmse_landmark",
                  "distance_total", "return_mean")


def paired_differences(episodes: pd.DataFrame, seed: int = 0, n_resamples: int = 2000,
                       metrics=PAIRED_METRICS) -> pd.DataFrame:
    """For every ordered pair of methods (a, b) of each cell (team size x comm x map set x
    noise), the mean over the episodes both ran (same map and seed) of metric(a) - metric(b),
    its stratified bootstrap 95 % interval, and the probability of improvement of a over b. A
    method run by several training seeds enters each episode with its mean over the seeds."""
    rows = []
    keys = ["team_size", "comm", "map_set", "noise"]
    data = episodes.assign(success_rate=episodes["success"].astype(float))
    for key, g in data.groupby(keys, sort=True):
        cols = [m for m in metrics if m in g]
        g = g.groupby(["method", "map", "seed"], as_index=False)[cols].mean()
        names = sorted(g["method"].unique())
        wide = {m: g[g["method"] == m].set_index(["map", "seed"]) for m in names}
        for a in names:
            for b in names:
                if a == b:
                    continue
                both = wide[a].index.intersection(wide[b].index)
                for metric in metrics:
                    if metric not in g:
                        continue
                    d = (wide[a].loc[both, metric].astype(float) -
                         wide[b].loc[both, metric].astype(float)).dropna()
                    maps = d.index.get_level_values("map").to_numpy()
                    lo, hi = stratified_bootstrap_ci(
                        d.to_numpy(), maps, interval_stream(seed, *key, a, b, metric),
                        n_resamples)
                    better = HIGHER_IS_BETTER.get(metric, True)
                    rows.append({**dict(zip(keys, key)), "method": a, "baseline": b,
                                 "metric": metric, "n": len(d),
                                 "mean_diff": float(d.mean()) if len(d) else float("nan"),
                                 "ci_lo": lo, "ci_hi": hi,
                                 "p_improvement": probability_of_improvement(
                                     wide[a].loc[both].reset_index(),
                                     wide[b].loc[both].reset_index(), metric, better)})
    # (a grid of one method has no pairs: the columns still say what the table holds)
    return pd.DataFrame(rows, columns=keys + ["method", "baseline", "metric", "n", "mean_diff",
                                             "ci_lo", "ci_hi", "p_improvement"])


def base_cell(episodes: pd.DataFrame, team_size: int) -> pd.DataFrame:
    """The base cell's episodes: the main map set, the default team size, perfect communication
    (or none, for the methods without it) and the sim section's noise."""
    keep = (episodes["map_set"] == "main") & (episodes["team_size"] == team_size) & \
        episodes["comm"].isin(BASE_COMMS) & (episodes["noise"] == "paper")
    return episodes[keep]


def variant_table(episodes: pd.DataFrame, variants: list[str], baselines: list[str],
                  seed: int = 0, n_resamples: int = 2000,
                  against=("return_mean", "rmse_pose", "success_rate")) -> pd.DataFrame:
    """One row per variant (a method of `episodes`, which holds one cell): the mean [95 %] of
    the headline metrics, and for each baseline and metric in `against` the paired mean
    difference [95 %] (probability of improvement) over the episodes both ran."""
    summary = summarise(episodes, seed, n_resamples).set_index(["method", "metric"])
    paired = paired_differences(episodes, seed, n_resamples, metrics=against)
    paired = paired.set_index(["method", "baseline", "metric"])
    rows = []
    for v in variants:
        row = {"variant": v}
        for m in ("success_rate", "exploration_ratio", "rmse_pose", "rmse_landmark",
                  "distance_total"):
            s = summary.loc[(v, m)]
            row[m] = f"{s['mean']:.3f} [{s['ci_lo']:.3f}, {s['ci_hi']:.3f}]"
        ret = episodes.loc[episodes["method"] == v, "return_mean"]
        row["return"] = f"{ret.mean():.1f}"
        for b in baselines:
            for m in against:
                p = paired.loc[(v, b, m)]
                row[f"{m} - {b}"] = (f"{p['mean_diff']:+.3f} [{p['ci_lo']:+.3f}, "
                                     f"{p['ci_hi']:+.3f}] P={p['p_improvement']:.2f}")
        rows.append(row)
    return pd.DataFrame(rows)
