"""The lookahead planner's rows (`pipeline.headroom`) as one table: how far one step of policy
improvement over nearest frontier moves the metrics, per episode and per lookahead decision.

Rows of the table (`headroom_table`), each in the team's mean return and the final pose RMSE:

- "lookahead − nearest, per episode": the committed episodes against nearest frontier's on the
  same episodes (paired; interval: maps resampled, probability that lookahead is better);
- "best candidate − nearest's choice, per decision (held-out draws)": at each lookahead decision,
  the candidate of best mean on the even draws, scored on the odd draws against nearest
  frontier's choice on those draws: what knowing the better frontier at that decision is worth,
  free of the selection's luck (needs ≥ 2 draws);
- "best in hindsight − nearest's choice, per decision (all draws)": the same choice and score on
  all draws: optimistic, the selection's luck included;
- "noise: std over draws of nearest's choice": how much the rest of the episode's noise alone
  moves the metric once the decision is made.
"""

import numpy as np
import pandas as pd

from pipeline.analysis.aggregate import interval_stream, stratified_bootstrap_ci

EPISODE = ["map_set", "map", "seed"]
DECISION = EPISODE + ["decision"]
# (column, label, +1 where higher is better)
METRICS = (("return_mean", "return", +1), ("rmse_pose", "pose RMSE (m)", -1))


def _interval(values: np.ndarray, strata: np.ndarray, seed: int, n_resamples: int,
              *labels) -> str:
    values = np.asarray(values, float)
    if not np.isfinite(values).any():
        return "n/a"
    lo, hi = stratified_bootstrap_ci(values, strata, interval_stream(seed, *labels),
                                     n_resamples=n_resamples)
    return f"{np.nanmean(values):+.3f} [{lo:+.3f}, {hi:+.3f}]"


def episode_differences(rows: pd.DataFrame) -> pd.DataFrame:
    """Per episode: lookahead's metrics minus nearest frontier's (columns of METRICS, success,
    distance_total), with the lookahead's departures."""
    cols = [m for m, _, _ in METRICS] + ["success", "distance_total"]
    la = rows[rows["kind"] == "lookahead"].set_index(EPISODE)
    nn = rows[rows["kind"] == "nearest"].set_index(EPISODE)
    diff = la[cols].astype(float) - nn.loc[la.index, cols].astype(float)
    diff["departures"] = la["departures"]
    return diff.reset_index()


def decision_gains(rows: pd.DataFrame) -> pd.DataFrame:
    """Per lookahead decision and metric (signed so that positive is better): the held-out gain
    of the best candidate over nearest frontier's choice, the in-hindsight gain, and the noise
    (std over draws of nearest's choice); no rows when no decision was looked ahead."""
    ro = rows[rows["kind"] == "rollout"]
    if ro.empty:   # every episode ended before headroom.start (or failed)
        return pd.DataFrame(columns=DECISION + [f"{col}_{what}" for col, _, _ in METRICS
                                                for what in ("hindsight", "heldout", "noise")])
    out = []
    for key, g in ro.groupby(DECISION, sort=True):
        rec = dict(zip(DECISION, key))
        for col, _, sign in METRICS:
            wide = g.pivot_table(index="draw", columns="candidate", values=col) * sign
            even, odd = wide[wide.index % 2 == 0], wide[wide.index % 2 == 1]
            best_all = wide.mean().idxmax()
            rec[f"{col}_hindsight"] = float((wide[best_all] - wide[0]).mean())
            if len(odd):
                best = even.mean().idxmax()
                rec[f"{col}_heldout"] = float((odd[best] - odd[0]).mean())
            else:
                rec[f"{col}_heldout"] = np.nan
            rec[f"{col}_noise"] = float(wide[0].std(ddof=1)) if len(wide) > 1 else np.nan
        out.append(rec)
    return pd.DataFrame(out)


def headroom_table(rows: pd.DataFrame, seed: int = 0, n_resamples: int = 2000) -> pd.DataFrame:
    """The table of the module's docstring; gains signed so that positive is better for return
    and negative is better for pose RMSE (as the metrics themselves)."""
    ep = episode_differences(rows)
    dec = decision_gains(rows)
    table = []
    n_ep, n_dec = len(ep), len(dec)
    line = {"quantity": f"lookahead − nearest, per episode (n = {n_ep})"}
    for col, label, sign in METRICS:
        line[label] = _interval(ep[col], ep["map"], seed, n_resamples, "episode", col)
    table.append(line)
    for what, title in (("heldout", "best candidate − nearest's choice, per decision "
                                    "(held-out draws)"),
                        ("hindsight", "best in hindsight − nearest's choice, per decision "
                                      "(all draws)")):
        line = {"quantity": f"{title} (n = {n_dec})"}
        for col, label, sign in METRICS:
            line[label] = _interval(sign * dec[f"{col}_{what}"], dec["map"], seed, n_resamples,
                                    what, col)
        table.append(line)
    line = {"quantity": "noise: std over draws of nearest's choice, per decision (mean)"}
    for col, label, _ in METRICS:
        line[label] = f"{dec[f'{col}_noise'].mean():.3f}" if n_dec else "n/a"
    table.append(line)
    return pd.DataFrame(table)


def probability_better(rows: pd.DataFrame) -> dict[str, float]:
    """Per metric: the share of episodes where lookahead beats nearest frontier (ties half)."""
    ep = episode_differences(rows)
    out = {}
    for col, label, sign in METRICS:
        d = sign * ep[col].to_numpy(float)
        out[label] = float(((d > 0) + 0.5 * (d == 0)).mean()) if len(d) else float("nan")
    return out
