"""Can a decision-maker see a sigma_max failure coming? How well one number recorded at each
decision (`decisions.csv`) tells the decisions shortly before an episode's sigma_max end from all
the others: the area under the ROC curve, and what a threshold catching half of them would flag.

A column a policy can read (the robot's pose covariance) against one only the simulator knows
(the true local-map RMSE sigma, the true pose error): the gap between them is what the failures
owe to luck no observation shows.
"""

import numpy as np
import pandas as pd
from scipy.stats import rankdata

# columns derived from decisions.csv: the robot's pose standard deviation (what it knows) and its
# true position error (what only the simulator knows), m
DERIVED = {"sd_pose": lambda d: np.sqrt(d["cxx"] + d["cyy"]),
           "err_pose": lambda d: np.hypot(d["ex"], d["ey"])}


def auc(score: np.ndarray, positive: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties counted half (Mann-Whitney)."""
    s, y = np.asarray(score, float), np.asarray(positive, bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(s)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def before_failure(decisions: pd.DataFrame, episodes: pd.DataFrame, horizon: int) -> np.ndarray:
    """Per decision row: True where its episode ended on sigma_max within `horizon` steps."""
    ep = episodes.set_index("episode_id")
    why = decisions["episode_id"].map(ep["why"])
    steps = decisions["episode_id"].map(ep["steps"])
    return ((why == "sigma_max") & (steps - decisions["step"] <= horizon)).to_numpy()


def foresight_table(decisions: pd.DataFrame, episodes: pd.DataFrame, horizon: int,
                    columns: tuple[str, ...] = ("sd_pose", "err_pose", "sigma")) -> pd.DataFrame:
    """Per method and column: decisions, those within `horizon` steps of a sigma_max end, the
    AUC, and at the threshold that catches half of those (their median), the share of all
    decisions it flags and the share of flagged ones that are before a failure."""
    d = decisions.copy()
    for name, f in DERIVED.items():
        if name in columns:
            d[name] = f(d)
    d["_before"] = before_failure(d, episodes, horizon)
    rows = []
    for method, g in d.groupby("method", sort=True):
        y = g["_before"].to_numpy()
        for c in columns:
            s = g[c].to_numpy(float)
            row = {"method": method, "column": c, "decisions": len(g), "before": int(y.sum()),
                   "auc": auc(s, y), "threshold": np.nan, "flagged": np.nan, "precision": np.nan}
            if y.any():
                t = float(np.median(s[y]))
                flag = s >= t
                row.update(threshold=t, flagged=float(flag.mean()), precision=float(y[flag].mean()))
            rows.append(row)
    return pd.DataFrame(rows)
