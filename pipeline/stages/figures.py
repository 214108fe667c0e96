"""figures: the paper's figures and the comparisons beyond it, each as PDF and PNG.

  fig3_virtual_map      a virtual map of a learned-policy evaluation episode (main map 0)
  fig4_learning_curve   mean return per training episode against training decisions
  fig5_revisit          the revisit decision with the largest drop in map uncertainty, and the
                        map at that robot's next decision
  rmse_vs_distance, eta_vs_distance, final_metrics, team_size_scaling, comm_robustness

Episodes are replayed deterministically from their evaluation task to draw the maps. Published
to paper_figs/<config>/.
"""

import json
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

from pipeline.agents.training import net_params, reward_params
from pipeline.analysis import plots
from pipeline.cache import Stage
from pipeline.config import Config
from pipeline.evaluation import PAPER_NOISE, grid, replay
from pipeline.mapping.frontiers import TYPE_NAMES
from pipeline.stages import maps as maps_stage
from pipeline.stages.evaluate import (EXECUTION_KEYS, NOT_READ, needs_policy, policies,
                                      policy_configs, policy_stage)


def _save(fig, out: Path, name: str, dpi: int) -> None:
    fig.savefig(out / f"{name}.pdf")
    fig.savefig(out / f"{name}.png", dpi=dpi)
    plt.close(fig)


def pick_revisit(decisions: pd.DataFrame) -> tuple[str, int, int] | None:
    """(episode id, decision, next decision of the same robot) of the revisiting decision whose
    robot's map uncertainty (mean cell covariance trace) dropped most by its next decision."""
    d = decisions.sort_values(["episode_id", "decision"]).copy()
    d["next_decision"] = d.groupby(["episode_id", "robot"])["decision"].shift(-1)
    d["next_aopt"] = d.groupby(["episode_id", "robot"])["map_aopt"].shift(-1)
    d = d[(d["frontier_type"] == TYPE_NAMES[1]) & d["next_decision"].notna()]
    if d.empty:
        return None
    best = d.loc[(d["map_aopt"] - d["next_aopt"]).idxmax()]
    return str(best["episode_id"]), int(best["decision"]), int(best["next_decision"])


def run(cfg: Config, inputs: dict, out: Path) -> None:
    dpi = cfg.figures.dpi
    tab = Path(inputs["tables"])
    summary = pd.read_csv(tab / "summary.csv")
    decisions = pd.read_csv(tab / "decisions.csv")
    episodes = pd.read_csv(tab / "episodes.csv")
    trained = needs_policy(cfg)
    sets = {"main": maps_stage.load(inputs["maps"])}
    tasks = {t.episode_id: t for t in grid(cfg, sets | {k: [] for k in _extra_sets(cfg)},
                                           policies(cfg, inputs), reward_params(cfg),
                                           net_params(cfg))}
    # the noise sweep has its own figure; every other figure shows the sim section's noise
    noise_sweep, summary = summary, summary[summary["noise"] == PAPER_NOISE]
    episodes = episodes[episodes["noise"] == PAPER_NOISE]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a figure that warns is a bug
        base = summary[(summary["team_size"] == cfg.sim.team_size) &
                       (summary["comm"].isin(["perfect", "none"])) &
                       (summary["map_set"] == "main")]
        in_base = (episodes["map_set"] == "main") & (episodes["comm"] == "perfect") & \
            (episodes["team_size"] == cfg.sim.team_size)
        learned = episodes[in_base & (episodes["method"] == "learned")]
        if len(learned):   # the first training seed's episodes
            learned = learned[learned["train_seed"] == cfg.train.seeds[0]]
        # Fig. 3: the map of robot 0 half-way through the learned episode on main map 0 (the
        # first method's, when no policy was trained)
        shown = learned if len(learned) else episodes[in_base & (episodes["method"] ==
                                                                 cfg.evaluate.methods[0])]
        eid = shown.sort_values(["map", "seed"])["episode_id"].iloc[0]
        n_dec = int((decisions["episode_id"] == eid).sum())
        snap = replay(tasks[eid], {n_dec // 2})[n_dec // 2]
        _save(plots.virtual_map_figure(snap.vm, snap.landmarks, snap.trajectories, snap.pose,
                                       snap.goal, title=f"virtual map, step {snap.step}"),
              out, "fig3_virtual_map", dpi)
        if trained:
            # every seed's curve and their mean; with one seed, the curve's first/last windows
            # as the train stage's evidence states them
            runs = [Path(inputs[f"{policy_stage(cfg, 'train')}:{s}"]) for s in cfg.train.seeds]
            log = pd.concat([pd.read_csv(r / "train_log.csv").assign(seed=s)
                             for s, r in zip(cfg.train.seeds, runs)], ignore_index=True)
            gain = json.loads((runs[0] / "heldout.json").read_text())["curve"] \
                if len(runs) == 1 else None
            _save(plots.learning_curve(log, cfg.figures.smooth, gain), out,
                  "fig4_learning_curve", dpi)
        base_ids = episodes[(episodes["team_size"] == cfg.sim.team_size) &
                            (episodes["comm"].isin(["perfect", "none"])) &
                            (episodes["map_set"] == "main")]["episode_id"]
        # Fig. 5 from the learned policy's revisits, any training seed's (a policy that
        # revisits rarely may not in the first seed's episodes); if it made none, any method's
        every_seed = episodes[in_base & (episodes["method"] == "learned")]["episode_id"]
        pick = pick_revisit(decisions[decisions["episode_id"].isin(every_seed)]) or \
            pick_revisit(decisions[decisions["episode_id"].isin(base_ids)])
        if pick is None:
            raise RuntimeError("no revisiting decision in the evaluation: Fig. 5 has nothing "
                               "to show")
        eid, a, b = pick
        snaps = replay(tasks[eid], {a, b})
        who = eid.split("|")[0]
        if trained and who == "learned" and len(cfg.train.seeds) > 1:
            who += f", training seed {eid.rsplit('|t', 1)[1]}"
        _save(plots.revisit_before_after(snaps[a], snaps[b], who), out, "fig5_revisit", dpi)
        bd = decisions[decisions["episode_id"].isin(base_ids)]
        _save(plots.metric_vs_distance(bd, "rmse_pose", "pose RMSE (m)",
                                       cfg.figures.distance_bin), out, "rmse_vs_distance", dpi)
        _save(plots.metric_vs_distance(bd, "eta", "exploration ratio",
                                       cfg.figures.distance_bin), out, "eta_vs_distance", dpi)
        _save(plots.final_metrics(base), out, "final_metrics", dpi)
        sizes, comms = sweep_cells(summary, cfg.sim.team_size)
        if sizes is not None:
            _save(plots.metric_by(sizes, "team_size", "exploration_ratio", "exploration ratio",
                                  "team size"), out, "team_size_scaling", dpi)
        if comms is not None:
            _save(plots.metric_by(comms, "comm", "exploration_ratio", "exploration ratio",
                                  "communication"), out, "comm_robustness", dpi)
        noisy = noise_sweep[(noise_sweep["team_size"] == cfg.sim.team_size) &
                            (noise_sweep["comm"] == "perfect") &
                            (noise_sweep["map_set"] == "main")]
        if noisy["noise"].nunique() > 1:
            per_bound = {PAPER_NOISE: cfg.sim.noise.per_bound,
                         **{n.name: n.per_bound for n in cfg.evaluate.noise_settings}}
            gyro = {k: cfg.sim.odometry.gyro_bound_deg / v for k, v in per_bound.items()}
            _save(plots.noise_sweep(noisy, gyro), out, "noise_sweep", dpi)



def sweep_cells(summary: pd.DataFrame, team_size: int):
    """The summary rows of the team-size and communication figures (main maps), each None where
    the grid has no such sweep: one team size only, or no communication beside perfect and none
    (learned_nocomm's)."""
    sizes = summary[(summary["comm"] == "perfect") & (summary["map_set"] == "main")]
    comms = summary[(summary["team_size"] == team_size) & (summary["map_set"] == "main")]
    return (sizes if sizes["team_size"].nunique() > 1 else None,
            comms if set(comms["comm"]) - {"perfect", "none"} else None)


def figures_variants(cfg: Config) -> dict:
    """Fig. 4 and the learned episodes need every seed's training and selected policy;
    baselines alone need none."""
    return {**policy_configs(cfg, "train"), **policy_configs(cfg, "select")}


def _extra_sets(cfg: Config) -> list[str]:
    return [m.name for m in cfg.evaluate.map_sets]


STAGE = Stage(name="figures", area="results", sections=("figures", "sim", "evaluate",
                                                        "planners",
                                                        "train.reward", "train.net"),
              inputs=("maps", "tables"), variants=figures_variants,
              code=("stages/figures.py", "analysis/plots.py", "analysis/style.py", "evaluation.py",
                    "methods.py", "agents", "sim", "mapping", "noise.py", "geometry.py"),
              run=run, exclude=EXECUTION_KEYS + NOT_READ,
              publish="paper_figs")
