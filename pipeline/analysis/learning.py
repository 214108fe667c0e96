"""The training curve's early-against-late comparison: mean return of the first and the last
share of training episodes, and a bootstrap 95 % interval of their difference (episodes resampled
within each window, the windows independently)."""

import numpy as np
from scipy.stats import bootstrap


def window_gain(returns: np.ndarray, fraction: float = 0.1, seed: int = 0,
                n_resamples: int = 10_000) -> dict:
    """{first, last, diff, ci95, n}: means of the first and last `fraction` of `returns` (in
    episode order, at least one episode each), last - first, and the interval of that difference."""
    r = np.asarray(returns, float)
    if not 0 < fraction <= 0.5:
        raise ValueError(f"fraction must lie in (0, 0.5], got {fraction}")
    n = max(1, int(len(r) * fraction))
    if len(r) < 2 * n:
        raise ValueError(f"{len(r)} episodes are too few for two windows of {n}")
    first, last = r[:n], r[-n:]
    diff = float(last.mean() - first.mean())
    lo = hi = diff
    if n >= 2 and (np.ptp(first) > 0 or np.ptp(last) > 0):
        ci = bootstrap((last, first), lambda a, b, axis=-1: a.mean(axis) - b.mean(axis),
                       confidence_level=0.95, n_resamples=n_resamples, vectorized=True,
                       rng=np.random.default_rng(seed)).confidence_interval
        lo, hi = float(ci.low), float(ci.high)
    return {"first": float(first.mean()), "last": float(last.mean()), "diff": diff,
            "ci95": [lo, hi], "n": n}


def curve_evidence(log: list[dict]) -> dict:
    """{episodes, decisions, curve}: the size of a training log (rows of `train_log.csv`) and the
    `window_gain` of its mean returns (None below two episodes)."""
    returns = np.array([row["return_mean"] for row in log], float)
    returns = returns[~np.isnan(returns)]     # episodes the simulator could not finish
    return {"episodes": len(log), "decisions": int(log[-1]["decisions_total"]) if log else 0,
            "curve": window_gain(returns) if len(returns) >= 2 else None}
