"""tables: summary tables and metrics from the evaluation episodes.

Writes summary.csv (one row per cell x metric: n, failures, mean, std, IQM, 95 % interval),
summary.md and summary.tex (the headline view), improvement.csv (probability that the learned
policy improves on each baseline), paired.csv (every pair of methods of a cell: the paired mean
difference of each metric over the episodes both ran, its interval and the probability of
improvement), metrics.json (the contract's flat metrics of the base cell), targets.csv and
targets.md (the claim's bars for each learned team of the base cell against the classic
planners, `pipeline/analysis/targets.py`), and copies of episodes.csv, decisions.csv and
policies.json (which weights the learned rows used: the select or shipped artifact of each
training seed and the SHA-256 of its policy). Published to results/<config>/.
"""

import json
import shutil
from pathlib import Path

import pandas as pd

from pipeline.analysis.aggregate import (CELL, base_cell, improvement_table, metrics_json,
                                         paired_differences, summarise)
from pipeline.analysis.targets import markdown as targets_markdown
from pipeline.analysis.targets import COLUMNS as TARGET_COLUMNS
from pipeline.analysis.targets import target_table
from pipeline.cache import Stage
from pipeline.config import Config

HEADLINE = ["exploration_ratio", "success_rate", "rmse_pose", "rmse_landmark", "distance_total",
            "decision_ms"]


def headline(summary: pd.DataFrame) -> pd.DataFrame:
    """Cells x headline metrics, each as 'mean [lo, hi]'."""
    s = summary[summary["metric"].isin(HEADLINE)].copy()
    s["cell"] = s.apply(lambda r: f"{r['mean']:.3f} [{r['ci_lo']:.3f}, {r['ci_hi']:.3f}]",
                        axis=1)
    wide = s.pivot_table(index=CELL + ["n"], columns="metric", values="cell", aggfunc="first")
    return wide[[m for m in HEADLINE if m in wide.columns]].reset_index()


def run(cfg: Config, inputs: dict, out: Path) -> None:
    ev = Path(inputs["evaluate"])
    episodes = pd.read_csv(ev / "episodes.csv")
    summary = summarise(episodes, seed=cfg.tables.seed, n_resamples=cfg.tables.bootstrap)
    summary.to_csv(out / "summary.csv", index=False)
    head = headline(summary)
    used = json.loads((ev / "policies.json").read_text())
    (out / "summary.md").write_text(markdown(head) + "".join(
        f"\nlearned, training seed {p['train_seed']}: {p['artifact']} (policy.pt sha256 "
        f"{p['sha256'][:16]})\n" for p in used))
    (out / "summary.tex").write_text(head.to_latex(index=False, escape=True))
    paired = paired_differences(episodes, seed=cfg.tables.seed, n_resamples=cfg.tables.bootstrap)
    paired.to_csv(out / "paired.csv", index=False)
    improvement_table(paired).to_csv(out / "improvement.csv", index=False)
    metrics = metrics_json(summary, cfg.sim.team_size)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1, sort_keys=True) + "\n")
    targets = base_targets(episodes, paired, cfg.sim.team_size)
    targets.to_csv(out / "targets.csv", index=False)
    (out / "targets.md").write_text(targets_markdown(targets))
    for f in ("episodes.csv", "decisions.csv", "policies.json"):
        shutil.copyfile(ev / f, out / f)


def base_targets(episodes: pd.DataFrame, paired: pd.DataFrame, team_size: int) -> pd.DataFrame:
    """The claim's bars in the base cell (perfect communication) for every learned team there."""
    cell, rows = (base_cell(df, team_size) for df in (episodes, paired))
    cell, rows = cell[cell["comm"] == "perfect"], rows[rows["comm"] == "perfect"]
    learners = sorted(m for m in cell["method"].unique() if m.startswith("learned"))
    tables = [t for t in (target_table(cell, rows, learner) for learner in learners) if not t.empty]
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=TARGET_COLUMNS)


def markdown(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(map(str, cols)) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        lines.append("| " + " | ".join(str(r[c]) for c in cols) + " |")
    return "\n".join(lines) + "\n"


STAGE = Stage(name="tables", area="results", sections=("tables", "sim.team_size"),
              inputs=("evaluate",),
              code=("stages/tables.py", "analysis/aggregate.py", "analysis/targets.py"), run=run,
              publish="results")
