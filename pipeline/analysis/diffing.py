"""Comparing two flat metrics files (`results/NAME/metrics.json`): old, new, delta, flagged."""

import math
from dataclasses import dataclass

SUFFIXES = ("_lo", "_hi")


@dataclass(frozen=True)
class Tolerance:
    rtol: float
    atol: float
    learned_rtol: float
    learned_atol: float
    ignore: tuple[str, ...]     # metric names shown but never flagged (timings)


def _metric(key: str) -> tuple[str, str]:
    method, _, metric = key.partition("/")
    for s in SUFFIXES:
        if metric.endswith(s):
            metric = metric[: -len(s)]
    return method, metric


def compare(old: dict, new: dict, tol: Tolerance) -> list[dict]:
    """One row per key of either file: old, new, delta, relative delta, allowed band, flagged."""
    rows = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        method, metric = _metric(key)
        learned = method.startswith("learned")
        rtol, atol = (tol.learned_rtol, tol.learned_atol) if learned else (tol.rtol, tol.atol)
        ignored = metric in tol.ignore
        if a is None or b is None:
            delta = rel = None
            flagged = not ignored and not (a is None and b is None)
            note = "added" if a is None else "removed"
            if a is None and b is None:
                note = ""
        else:
            delta = b - a
            rel = delta / abs(a) if a != 0 else (0.0 if delta == 0 else math.inf)
            flagged = not ignored and abs(delta) > atol + rtol * abs(a)
            note = "ignored" if ignored else ""
        rows.append({"key": key, "old": a, "new": b, "delta": delta, "rel": rel,
                     "allowed": None if ignored else atol + rtol * abs(a or 0.0),
                     "flagged": flagged, "note": note})
    return rows


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return f"{v:.6g}"


def format_rows(rows: list[dict], only_changed: bool = False) -> str:
    lines = [f"{'metric':<42} {'old':>12} {'new':>12} {'delta':>12} {'rel':>9}  flag",
             "-" * 96]
    for r in rows:
        if only_changed and not r["flagged"] and (r["delta"] in (None, 0, 0.0)):
            continue
        rel = "-" if r["rel"] is None else ("inf" if math.isinf(r["rel"]) else
                                              f"{100 * r['rel']:+.2f}%")
        flag = "CHANGED" if r["flagged"] else r["note"]
        lines.append(f"{r['key']:<42} {_fmt(r['old']):>12} {_fmt(r['new']):>12} "
                     f"{_fmt(r['delta']):>12} {rel:>9}  {flag}")
    n = sum(r["flagged"] for r in rows)
    lines.append(f"{n} metric(s) beyond tolerance" if n else "no metric beyond tolerance")
    return "\n".join(lines)
