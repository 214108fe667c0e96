"""imitate: can each training seed's network learn the lookahead planner's choices?
(`python -m pipeline imitate --config NAME --headroom KEY [--headroom KEY ...] [key=value ...]`)

Pools the looked-ahead decisions of the finished headroom runs named by key (their rows under
results/headroom/KEY/, checked against their manifests; runs of one episode seed share decisions,
counted once), replays each committed episode for the graphs the deciding robot saw
(`pipeline.lookahead_imitation`), and for each target (the planner's two scores) fine-tunes a
copy of every seed's network (`evaluate.policies`: selected or shipped) on one half of the maps'
labels and asks it on the other. Prints, per target, `pipeline.analysis.choices.choices_table`
of the picks scored by the rollouts: each network as trained, fine-tuned, the planner's own pick
(in hindsight) and the constant second candidate, and how often each agrees with the label. A
command, not a cached stage: the headroom runs it reads are named, not derived from the config
(each takes 13-33 minutes on 2 cores), and it writes nothing.
"""

import dataclasses
import json
import sys

import pandas as pd

from pipeline.agents.training import net_params
from pipeline.analysis.choices import choices_table, pick_worth
from pipeline.cache import Pipeline, stage_config
from pipeline.config import Config, ConfigError, params_from
from pipeline.lookahead_imitation import (TARGETS, ImitationParams, crossfit_picks,
                                          decision_graphs, label, labelled_decisions,
                                          reference_picks, split_label_agreement,
                                          unique_decisions)
from pipeline.parallel import LocalExecutor
from pipeline.stages import evaluate as evaluate_stage
from pipeline.stages import headroom as headroom_stage
from pipeline.stages import maps as maps_stage
from pipeline.stages.choices import jobs
from pipeline.stages.tables import markdown


def run_config(cfg: Config, manifest: dict, key: str) -> Config:
    """The config the headroom run `key` was made with: the running config with its headroom
    section and base seed. A run whose simulator, reward or tables differ from the running
    config's is refused; its config's name may differ (the variants of one world share runs)."""
    rec = manifest.get("config", {})
    if manifest.get("stage") != "headroom" or "headroom" not in rec:
        raise ConfigError(f"--headroom {key}: not a headroom run")
    # the run's headroom section as recorded (workers stay out of it); a field the schema no
    # longer has is left to the comparison below
    h = {k: v for k, v in rec["headroom"].items() if hasattr(cfg.headroom, k)}
    rc = dataclasses.replace(
        cfg, headroom=dataclasses.replace(cfg.headroom, **h),
        evaluate=dataclasses.replace(cfg.evaluate, base_seed=rec["evaluate.base_seed"]))
    if json.loads(json.dumps(stage_config(headroom_stage.STAGE, rc))) != rec:
        raise ConfigError(f"--headroom {key}: made with another simulator, reward or tables "
                          f"section than config {cfg.name}'s (config "
                          f"{manifest.get('config_name')})")
    return rc


def _graphs(job):
    task, script, candidates = job
    ident = (task.map_set, task.map_index, task.seed_index)
    return {(*ident, k): g for k, g in decision_graphs(task, script, candidates).items()}


def main(cfg: Config, pipe: Pipeline, keys: list[str]) -> int:
    if not keys:
        raise ConfigError("imitate needs --headroom KEY (a finished run under results/headroom/)")
    if not evaluate_stage.needs_policy(cfg):
        raise ConfigError("imitate needs a learned method in evaluate.methods (its policies)")
    runs = {}   # every named run checked before any policy is trained or replay started
    for key in keys:
        folder = pipe.root / "results" / "headroom" / key
        if not (folder / "manifest.json").is_file():
            raise ConfigError(f"--headroom {key}: no finished run at "
                              f"{folder.relative_to(pipe.root)}")
        pipe.verify(folder)
        runs[key] = (folder, run_config(cfg, json.loads((folder / "manifest.json").read_text()),
                                        key))
    net = net_params(cfg)
    inputs = {label_: pipe.ensure(st, vcfg)
              for label_, (st, vcfg) in evaluate_stage.policy_configs(cfg).items()}
    weights = evaluate_stage.policies(cfg, inputs)
    decisions, rollouts = [], {}
    for key, (folder, rc) in runs.items():
        rows = pd.read_csv(folder / "rows.csv")
        todo = jobs(rc, maps_stage.load(pipe.ensure("maps", rc)), rows)
        with LocalExecutor(cfg.headroom.workers) as ex:
            parts = ex.map(_graphs, todo, progress=f"imitate {key}")
        graphs = {k: g for part in parts for k, g in part.items()}
        rollouts[key] = rows[rows["kind"] == "rollout"]
        decisions += labelled_decisions(key, rollouts[key], graphs, net)
    decisions = unique_decisions(decisions)
    print(f"imitate: {len(decisions)} lookahead decisions of {len(keys)} headroom runs, "
          f"{len({d.map for d in decisions})} maps, {len(weights)} networks", file=sys.stderr)
    p = params_from(ImitationParams, cfg.imitation)
    for target in TARGETS:
        picks = pd.concat([crossfit_picks(net, weights, decisions, target, p),
                           reference_picks(decisions, target)])
        # per run: decisions of different base seeds share (map, seed, decision)
        worth = pd.concat([pick_worth(rollouts[run], picks[picks["run"] == run]
                                      .drop(columns=["run", "candidate"])).assign(run=run)
                           for run in dict.fromkeys(picks["run"])])
        labels = {(d.run, d.map_set, d.map, d.seed, d.decision): label(d, target)
                  for d in decisions}
        worth["agrees"] = [labels[k] == r for k, r in zip(
            zip(worth["run"], worth["map_set"], worth["map"], worth["seed"], worth["decision"]),
            worth["rank"])]
        table = choices_table(worth, cfg.tables.seed, cfg.tables.bootstrap)
        table.insert(2, "agrees with the label",
                     [f"{worth[worth['policy'] == q]['agrees'].mean():.2f}"
                      for q in table["policy"]])
        agree, chance = split_label_agreement(decisions, target)
        print(f"\nlabels by {target}: the candidate of best mean over the draws (the even and the "
              f"odd draws' labels agree at {agree:.2f}, chance {chance:.2f}); every "
              f"network's picks at a map's decisions come from a copy never trained on that map "
              f"({p.epochs} epochs, lr {p.lr}, the labels of {p.fraction:.0%} of the other maps' "
              f"episodes, 2 folds of maps)\n")
        print(markdown(table), end="")
    return 0
