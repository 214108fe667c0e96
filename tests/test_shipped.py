"""Shipped policies: a committed bundle per training seed stands in for training, gives the
trained evaluation's episodes, and is refused when edited or trained under another config."""

import dataclasses
import gzip
import json
import shutil

import pandas as pd
import pytest

from pipeline import config as config_module
from pipeline.cache import CacheError, Pipeline
from pipeline.config import ConfigError, load_config
from pipeline.stages import STAGES
from pipeline.stages.shipped import BUNDLE, FILES, bundle_dir, ship
from tests.test_reliability import _cli, _one_line


@pytest.fixture(scope="module")
def shipped_root(smoke_outputs, tmp_path_factory):
    """A copy of the smoke outputs with the smoke policy shipped into it."""
    root, cfg = smoke_outputs
    dst = tmp_path_factory.mktemp("shipped") / "root"
    shutil.copytree(root, dst)
    pipe = Pipeline(STAGES, root=dst)
    folders = ship(cfg, pipe, log=lambda s: None)
    return pipe, cfg, folders


def test_a_bundle_holds_the_selected_policy_and_its_training_log(shipped_root):
    pipe, cfg, (folder,) = shipped_root
    assert folder == bundle_dir(cfg, 0, pipe.root)
    bundle = json.loads((folder / BUNDLE).read_text())
    sel, train = pipe.folder("select", cfg), pipe.folder("train", cfg)
    assert bundle["select"]["key"] == sel.name and bundle["train"]["key"] == train.name
    assert (folder / "policy.pt").read_bytes() == (sel / "policy.pt").read_bytes()
    with gzip.open(folder / "train_log.csv.gz", "rb") as gz:
        assert gz.read() == (train / "train_log.csv").read_bytes()
    assert sorted(bundle["files"]) == sorted(FILES)
    # shipping again writes the same bytes (nothing time-dependent), so a reshipped policy
    # shows in git only when it changed
    before = {f: (folder / f).read_bytes() for f in (BUNDLE, *FILES)}
    ship(cfg, pipe, log=lambda s: None)
    assert before == {f: (folder / f).read_bytes() for f in (BUNDLE, *FILES)}


def test_shipped_policies_give_the_trained_evaluation(shipped_root):
    pipe, cfg, _ = shipped_root
    shipped_cfg = load_config("smoke", ["evaluate.policies=shipped"])
    out = pipe.ensure("figures", shipped_cfg, log=lambda s: None)
    assert not pipe.is_cached("train", load_config("smoke", ["train.decisions=301"]))
    trained = pd.read_csv(pipe.folder("evaluate", cfg) / "episodes.csv")
    shipped = pd.read_csv(pipe.folder("evaluate", shipped_cfg) / "episodes.csv")
    assert pipe.folder("evaluate", cfg) != pipe.folder("evaluate", shipped_cfg)
    timing = ["decision_ms"]
    pd.testing.assert_frame_equal(trained.drop(columns=timing), shipped.drop(columns=timing))
    used = json.loads((pipe.folder("evaluate", shipped_cfg) / "policies.json").read_text())
    assert [u["source"] for u in used] == ["shipped"]
    assert used[0]["sha256"] == json.loads((pipe.folder("evaluate", cfg) / "policies.json")
                                           .read_text())[0]["sha256"]
    assert (out / "fig4_learning_curve.png").is_file()
    assert "shipped/" in (pipe.folder("tables", shipped_cfg) / "summary.md").read_text()


def test_a_policy_trained_under_another_config_is_refused(shipped_root):
    pipe, _, _ = shipped_root
    proc = _cli(pipe.root, "evaluate", "--config", "smoke", "evaluate.policies=shipped",
                "train.dqn.lr=0.001", timeout=120)
    assert proc.returncode == 2
    line = _one_line(proc, "config error: evaluate.policies=shipped")
    assert "train.dqn.lr = 0.0005" in line and "0.001" in line


def test_an_edited_or_missing_shipped_policy_is_named(shipped_root, tmp_path):
    pipe, cfg, (folder,) = shipped_root
    root = tmp_path / "root"
    shutil.copytree(pipe.root, root, ignore=shutil.ignore_patterns("shipped", "evaluate"))
    policy = bundle_dir(cfg, 0, root) / "policy.pt"
    policy.write_bytes(policy.read_bytes()[:-1] + bytes([policy.read_bytes()[-1] ^ 1]))
    proc = _cli(root, "evaluate", "--config", "smoke", "evaluate.policies=shipped")
    assert proc.returncode == 2
    assert "policy.pt: differs from bundle.json" in _one_line(proc, "cache error:")
    shutil.rmtree(bundle_dir(cfg, 0, root))
    proc = _cli(root, "status", "--config", "smoke", "evaluate.policies=shipped")
    assert proc.returncode == 2
    assert "python -m pipeline ship --config smoke" in _one_line(proc, "cache error:")


def test_a_config_names_its_base_and_lists_only_what_differs(tmp_path, monkeypatch):
    plain, paper = load_config("paper_plain"), load_config("paper")
    frontiers = load_config("paper_all_frontiers")
    # the paper config's learner chooses among loops, told the time; paper_all_frontiers, the
    # base of the variants screened before, among every frontier
    assert (paper.train.net.actions, paper.train.net.features, paper.train.dqn.truncation) == \
        ("loops", "clock", "terminal")
    assert (frontiers.train.net.actions, frontiers.train.net.features,
            frontiers.train.dqn.truncation) == ("all", "paper", "bootstrap")
    assert (paper.train.dqn.explore_guide, frontiers.train.dqn.explore_guide) == (0.5, 1.0)
    assert plain.train.dqn.explore_guide == 0.0
    guided = load_config("paper_guided")
    assert (paper.train.dqn.margin_weight, frontiers.train.dqn.margin_weight,
            guided.train.dqn.margin_weight, plain.train.dqn.margin_weight) == (0.01, 0.1, 0.0, 0.0)
    assert guided.train.dqn.explore_guide == 1.0 and guided.train.decisions == 20000
    assert (plain.train.decisions, paper.train.decisions) == (40000, 40000)
    # the paper config offers revisiting frontiers only beyond the sonar range; the variants
    # screened before it, and the paper config before it (paper_all_landmarks), every landmark
    lands = load_config("paper_all_landmarks")
    assert (paper.sim.frontiers.revisit_min_distance, lands.sim.frontiers.revisit_min_distance,
            plain.sim.frontiers.revisit_min_distance,
            frontiers.sim.frontiers.revisit_min_distance,
            load_config("paper_half_margin").sim.frontiers.revisit_min_distance) == \
        (7.5, 0.0, 0.0, 0.0, 0.0)
    assert plain.sim == lands.sim and plain.evaluate.seeds == paper.evaluate.seeds
    assert dataclasses.replace(lands.sim, frontiers=paper.sim.frontiers) == paper.sim
    # the paper config's demonstrator is nearest_revisit; the config before it
    # (paper_nearest_demo) and every variant screened before, paper_all_landmarks's chain, follow
    # nearest frontier: the paper config's learner but for the demonstrator
    nearest_demo = load_config("paper_nearest_demo")
    assert (paper.train.dqn.demonstrator, nearest_demo.train.dqn.demonstrator,
            lands.train.dqn.demonstrator, frontiers.train.dqn.demonstrator,
            plain.train.dqn.demonstrator) == ("nearest_revisit", "nearest", "nearest", "nearest",
                                              "nearest")
    assert nearest_demo.sim == paper.sim and lands.train == nearest_demo.train
    assert nearest_demo.train == dataclasses.replace(
        paper.train, dqn=dataclasses.replace(paper.train.dqn, demonstrator="nearest"))
    assert nearest_demo.evaluate.methods == ["learned"] == lands.evaluate.methods
    assert plain.evaluate.methods == ["learned"] == frontiers.evaluate.methods
    # both learners are paid 5 x r_incre in training; paper_margin, the base of the variants
    # screened before that, the paper's reward
    margin = load_config("paper_margin")
    assert (paper.train.dqn.incre_scale, frontiers.train.dqn.incre_scale,
            margin.train.dqn.incre_scale) == (5.0, 5.0, 1.0)
    assert margin.train.dqn.margin_weight == 0.1 and margin.evaluate.seeds == paper.evaluate.seeds
    assert {load_config(n).train.dqn.incre_scale for n in ("paper_guided", "paper_plain",
                                                             "paper_revisit")} == {1.0}
    revisit = load_config("paper_revisit")
    assert revisit.train.dqn.demonstrator == "nearest_revisit"
    assert revisit.train.dqn.margin_weight == 0.1 and revisit.train.decisions == 40000
    (tmp_path / "a.yaml").write_text("base: b\nmaps: {count: 4}\n")
    (tmp_path / "b.yaml").write_text("base: a\n")
    (tmp_path / "c.yaml").write_text("base: nowhere\n")
    monkeypatch.setattr(config_module, "CONF_DIR", tmp_path)
    with pytest.raises(ConfigError, match="cycle"):
        load_config("a")
    with pytest.raises(ConfigError, match="base: nowhere: no such config"):
        load_config("c")


def test_status_without_shipped_policies_needs_none(tmp_path):
    """The trained path never reads the shipped folder."""
    pipe, per_seed = Pipeline(STAGES, root=tmp_path), ("train", "select", "shipped")
    listed = pipe.status(load_config("smoke"), only_as_variants=per_seed)
    assert all(not name.startswith("shipped") for name, *_ in listed)
    with pytest.raises(CacheError, match="no shipped policy"):
        pipe.status(load_config("smoke", ["evaluate.policies=shipped"]), only_as_variants=per_seed)


def test_an_ablation_needs_the_same_episodes(tmp_path):
    proc = _cli(tmp_path, "ablation", "--config", "smoke", "--against", "paper")
    assert proc.returncode == 2
    assert "paper differs from smoke in maps" in _one_line(proc, "config error: ablation:")
    assert list(tmp_path.iterdir()) == []


def test_a_key_added_after_shipping_matches_at_its_default():
    from pipeline.stages.shipped import _first_difference
    default = {"train": {"lr": 1.0, "new_knob": 0.0}}
    shipped = {"train": {"lr": 1.0}}
    assert _first_difference(shipped, {"train": {"lr": 1.0, "new_knob": 0.0}}, default) is None
    assert _first_difference(shipped, {"train": {"lr": 1.0, "new_knob": 0.5}}, default) == \
        ("train.new_knob", "(absent)", 0.5)
    assert _first_difference(shipped, {"train": {"lr": 2.0, "new_knob": 0.0}}, default) == \
        ("train.lr", 1.0, 2.0)
    # a key the running schema no longer has is a difference
    assert _first_difference({"train": {"lr": 1.0, "old": 3}}, {"train": {"lr": 1.0}},
                             default) == ("train.old", 3, "(absent)")


def test_every_committed_bundle_serves_the_config_of_its_name():
    """What `make shipped` and the ablation read: each config with a folder under
    results/reference/policies/ has a bundle for every training seed, intact and trained with
    the config that name now loads (the shipped stage's own check)."""
    from pathlib import Path

    from pipeline.config import with_seed
    from pipeline.stages.shipped import check_bundle
    root = Path(__file__).resolve().parents[1]
    names = sorted(p.name for p in (root / "results/reference/policies").iterdir())
    assert {"paper", "paper_nearest_demo", "paper_all_landmarks", "paper_all_frontiers",
            "paper_guided", "paper_plain", "paper_revisit"} <= set(names)
    for name in names:
        cfg = load_config(name)
        for s in cfg.train.seeds:
            d = bundle_dir(cfg, s, root)
            bundle = json.loads((d / BUNDLE).read_text())
            assert bundle["seed"] == s and bundle["config_name"] == name
            check_bundle(with_seed(cfg, s), d)


def _reads_papers_bundles(name: str):
    """Config `name` (shipped) reads paper's bundles, checked, and its training, selection and
    shipped stages have paper's keys for every seed; returns (paper, name)'s configs."""
    from pathlib import Path

    from pipeline.config import with_seed
    from pipeline.stages.shipped import check_bundle
    root = Path(__file__).resolve().parents[1]
    paper = load_config("paper", ["evaluate.policies=shipped"])
    other = load_config(name, ["evaluate.policies=shipped"])
    pipe = Pipeline(STAGES, root=root)
    for s in paper.train.seeds:
        assert bundle_dir(other, s, root) == bundle_dir(paper, s, root)
        check_bundle(with_seed(other, s), bundle_dir(other, s, root))
        for stage in ("train", "select", "shipped"):
            assert pipe.key(stage, with_seed(other, s)) == pipe.key(stage, with_seed(paper, s))
    return paper, other


def test_paper_sweeps_runs_papers_policies_and_grid_and_adds_only_sweeps():
    """`make shipped CONFIG=paper_sweeps` reads paper's bundles (evaluate.shipped_config), its
    training and selection have paper's keys, and its grid is paper's with more cells, each of
    paper's cells at paper's extent: the same base cell and map-size sweep."""
    from pipeline.evaluation import extents
    paper, sweeps = _reads_papers_bundles("paper_sweeps")
    mine, more = extents(paper), extents(sweeps)
    assert {c: more[c] for c in mine} == mine
    assert {c[1] for c in more} - {c[1] for c in mine} == {2, 4, 5}
    assert {c[2] for c in more} - {c[2] for c in mine} == {"range20", "drop50", "delay10"}
    assert {c[4] for c in more} - {c[4] for c in mine} == {"mid", "harsh"}
    with pytest.raises(ConfigError, match="evaluate.shipped_config = nope: allowed values"):
        load_config("paper", ["evaluate.shipped_config=nope"])


@pytest.mark.parametrize("name", ["paper_confirm", "paper_confirm_9400"])
def test_paper_confirm_runs_papers_policies_on_episodes_of_its_own(name):
    """`make shipped CONFIG=paper_confirm` (and its fresh twin) reads paper's bundles with
    paper's keys, runs the learned team, its seeds as one team and the three classic planners on
    40 episode seeds per paper map drawn from a base seed no other config uses, and leaves the
    paper's figures alone."""
    from pipeline.config import available_configs
    _, confirm = _reads_papers_bundles(name)
    ev = confirm.evaluate
    assert set(ev.methods) == {"learned", "learned_ensemble", "nearest", "cost_utility", "em"}
    assert ev.seeds * confirm.maps.count == 800 and not ev.sweeps and not ev.map_sets
    assert not confirm.figures.docs
    others = [n for n in available_configs() if n != name]
    assert ev.base_seed not in [load_config(n).evaluate.base_seed for n in others]
