"""`make diff [BASE=<rev>]`: the working tree's metrics against those of a commit.

new: the tables stage of the working tree (run as needed, cached).
old: with --reference, `results/reference/<config>.json` as committed at BASE; otherwise the same
config run in a clean worktree of BASE kept under `.cache/diff/<sha>/` (its own stage cache, so
a repeated diff against the same commit reruns nothing).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

from pipeline.analysis.diffing import Tolerance, compare, format_rows
from pipeline.config import Config


def tolerance(cfg: Config) -> Tolerance:
    d = cfg.diff
    return Tolerance(d.rtol, d.atol, d.learned_rtol, d.learned_atol, tuple(d.ignore))


def _git(*args, cwd: Path) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True,
                          text=True).stdout


def reference_at(root: Path, rev: str, name: str) -> dict:
    try:
        text = _git("show", f"{rev}:results/reference/{name}.json", cwd=root)
    except subprocess.CalledProcessError:
        raise SystemExit(f"diff: no results/reference/{name}.json at {rev}") from None
    return json.loads(text)


def resolve(root: Path, rev: str) -> str:
    """The commit `rev` names, or a one-line exit when it names none."""
    try:
        return _git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}", cwd=root).strip()
    except (subprocess.CalledProcessError, OSError):
        raise SystemExit(f"diff: --base {rev}: not a commit of this repository") from None


def metrics_at(root: Path, rev: str, cfg: Config, overrides: list[str]) -> dict:
    sha = resolve(root, rev)
    wt = root / ".cache" / "diff" / sha
    if not wt.exists():
        wt.parent.mkdir(parents=True, exist_ok=True)
        _git("worktree", "add", "--detach", str(wt), sha, cwd=root)
    print(f"diff: running config {cfg.name} at {rev} ({sha[:10]}) in {wt.relative_to(root)}",
          file=sys.stderr)
    proc = subprocess.run([sys.executable, "-m", "pipeline", "tables", "--config", cfg.name,
                           *overrides], cwd=wt, env=dict(os.environ, PYTHONPATH=str(wt)))
    if proc.returncode != 0:
        raise SystemExit(f"diff: config {cfg.name} failed at {rev} (exit {proc.returncode}); "
                         f"try --reference")
    path = wt / "results" / cfg.name / "metrics.json"
    if not path.is_file():
        raise SystemExit(f"diff: {rev} produced no results/{cfg.name}/metrics.json")
    return json.loads(path.read_text())


def main(cfg: Config, pipe, base: str, reference: bool, check: bool,
         overrides: list[str]) -> int:
    root = pipe.root
    # BASE first: a mistyped one must not cost a whole pipeline run
    old = reference_at(root, base, cfg.name) if reference else None
    if not reference:
        resolve(root, base)
    pipe.ensure("tables", cfg, log=lambda s: print(s, file=sys.stderr))
    new = json.loads((root / "results" / cfg.name / "metrics.json").read_text())
    if old is None:
        old = metrics_at(root, base, cfg, overrides)
    rows = compare(old, new, tolerance(cfg))
    source = f"results/reference/{cfg.name}.json at {base}" if reference else f"{base}"
    print(f"metrics of config {cfg.name}: {source} (old) vs working tree (new)")
    print(format_rows(rows))
    return 1 if check and any(r["flagged"] for r in rows) else 0
