"""The lookahead planner's labels as a network's lesson (`pipeline.lookahead_imitation`): the
decisions and their graphs, the candidates' Q-values, fine-tuning, the folds by map."""

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.agents.gcn_dqn import QNetwork, batch_graphs
from pipeline.agents.training import load_q, net_params, reward_params, weights_bytes
from pipeline.config import load_config
from pipeline.evaluation import grid
from pipeline.headroom import LookaheadParams, lookahead_episode
from pipeline.lookahead_choices import candidates_of, committed_script
from pipeline.lookahead_imitation import (ImitationParams, candidate_q, candidate_values,
                                          crossfit_picks, decision_graphs, episode_subset,
                                          fine_tune, label,
                                          labelled_decisions, map_folds, reference_picks,
                                          restricted_picks, split_label_agreement,
                                          unique_decisions)
from pipeline.sim.world import generate_maps

PARAMS = LookaheadParams(start=2, every=3, candidates=3, draws=2, score="rmse_pose")


@pytest.fixture(scope="module")
def decisions():
    """The labelled decisions of smoke lookahead episodes on two maps, and the network's params."""
    cfg = load_config("smoke", ["evaluate.methods=[nearest]", "evaluate.sweeps=[]",
                                "evaluate.map_sets=[]", "evaluate.seeds=1", "maps.count=2"])
    net = net_params(cfg)
    out = []
    for task in grid(cfg, {"main": generate_maps(cfg.maps)}, None, reward_params(cfg), net):
        ro = pd.DataFrame(lookahead_episode(task, PARAMS))
        ro = ro[ro["kind"] == "rollout"]
        graphs = decision_graphs(task, committed_script(ro, PARAMS.score), candidates_of(ro))
        ident = (task.map_set, task.map_index, task.seed_index)
        out += labelled_decisions("run", ro, {(*ident, k): g for k, g in graphs.items()}, net)
    return out, net


def test_each_lookahead_decision_has_its_graph_and_its_rollouts(decisions):
    ds, _ = decisions
    assert len({d.map for d in ds}) == 2 and len(ds) >= 4
    for d in ds:
        assert 2 <= len(d.candidates) <= 3
        assert d.returns.shape == d.rmse_pose.shape == (len(d.candidates), PARAMS.draws)
        allowed = d.graph.action_mask.numpy()
        assert allowed[d.candidates].all()       # the candidates are frontiers it may take
        assert label(d, "rmse_pose") == int(np.argmin(d.rmse_pose.mean(1)))
        assert label(d, "return") == int(np.argmax(candidate_values(d, "return")))
    agree, chance = split_label_agreement(ds, "rmse_pose")   # against a direct count
    even = [int(np.argmin(d.rmse_pose[:, 0])) for d in ds]    # 2 draws: draw 0 is "even"
    odd = [int(np.argmin(d.rmse_pose[:, 1])) for d in ds]
    assert agree == pytest.approx(np.mean(np.array(even) == np.array(odd)))
    assert chance == pytest.approx(sum(even.count(c) * odd.count(c) for c in range(3))
                                   / len(ds) ** 2)
    with pytest.raises(ValueError, match="target"):
        candidate_values(ds[0], "distance")
    assert unique_decisions(ds + ds[:2]) == ds   # a decision met twice counts once


def test_candidate_q_reads_each_graphs_frontier_rows(decisions):
    """Against the network's Q at each graph's own frontier vertices, one graph at a time."""
    ds, net = decisions
    torch.manual_seed(0)
    q = QNetwork(net).eval()
    b = batch_graphs([d.graph for d in ds])
    with torch.no_grad():
        got = candidate_q(q(b), b, ds)
        for i, d in enumerate(ds):
            own = q(d.graph)[d.graph.frontier_mask][d.candidates]
            assert torch.allclose(got[i, :len(d.candidates)], own, atol=1e-6)
            assert torch.isinf(got[i, len(d.candidates):]).all()
    assert (restricted_picks(q, ds) == got.argmax(1).numpy()).all()


def test_fine_tuning_teaches_the_labels(decisions):
    """A label the network did not rank first, learned: the copy ranks every training label
    first, and the given weights are left as they were."""
    ds, net = decisions
    torch.manual_seed(1)
    w = weights_bytes(QNetwork(net))
    target = "rmse_pose"
    before = restricted_picks(load_q(net, w), ds)
    labels = np.array([label(d, target) for d in ds])
    assert (before != labels).any()
    model = fine_tune(net, w, ds, target, ImitationParams(epochs=300, lr=3e-3))
    assert (restricted_picks(model, ds) == labels).all()
    assert (restricted_picks(load_q(net, w), ds) == before).all()


def test_crossfit_asks_each_map_a_network_not_trained_on_it(decisions):
    ds, net = decisions
    fold = map_folds(ds)
    for m in {d.map for d in ds}:                # a map's decisions share one fold
        assert len({f for d, f in zip(ds, fold) if d.map == m}) == 1
    assert set(fold) == {0, 1}
    torch.manual_seed(2)
    picks = crossfit_picks(net, {0: weights_bytes(QNetwork(net))}, ds, "return",
                           ImitationParams(epochs=1))
    for policy, p in picks.groupby("policy"):    # every decision once, a candidate
        assert len(p) == len(ds), policy
        assert p["candidate"].between(0, 2).all()
    half = episode_subset(ds, 0.5, np.random.default_rng(0))   # whole episodes, half of them
    episodes = {(d.map_set, d.map, d.seed) for d in ds}
    kept = {(d.map_set, d.map, d.seed) for d in half}
    assert len(kept) == round(len(episodes) / 2)
    assert half == [d for d in ds if (d.map_set, d.map, d.seed) in kept]
    assert episode_subset(ds, 1.0, np.random.default_rng(0)) == ds
    ref = reference_picks(ds, "return").set_index("policy")
    assert (ref.loc["always the second candidate", "candidate"] == 1).all()


def test_imitate_names_what_is_missing(tmp_path, monkeypatch, capsys):
    """No run named, or a key with no finished run: one line, exit 2, nothing written."""
    from pipeline.__main__ import main
    monkeypatch.chdir(tmp_path)
    assert main(["imitate", "--config", "smoke"]) == 2
    assert "--headroom KEY" in capsys.readouterr().err
    assert main(["imitate", "--config", "smoke", "--headroom", "0123456789abcdef"]) == 2
    assert "no finished run at results/headroom/0123456789abcdef" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())   # checked before any policy was trained


def test_imitate_reads_a_headroom_run_and_prints_both_targets(smoke_outputs, tmp_path, capsys):
    """The command on a smoke headroom run and the smoke policies: a table per target with each
    seed's network as trained and fine-tuned and the references; a run of another world refused."""
    import json
    import shutil

    from pipeline.cache import Pipeline
    from pipeline.config import ConfigError
    from pipeline.stages import STAGES
    from pipeline.stages import imitate
    root, _ = smoke_outputs
    shutil.copytree(root, tmp_path / "root")
    over = ["headroom.maps=2", "headroom.every=4", "headroom.start=2", "headroom.draws=2",
            "headroom.workers=1", "imitation.epochs=2"]
    cfg = load_config("smoke", over)
    pipe = Pipeline(STAGES, root=tmp_path / "root")
    key = pipe.ensure("headroom", cfg, log=lambda s: None).name
    assert imitate.main(cfg, pipe, [key]) == 0
    out = capsys.readouterr().out
    assert out.count("labels by ") == 2
    for s in cfg.train.seeds:
        assert f"| seed {s}, as trained |" in out and f"| seed {s}, fine-tuned on the labels |" in out
    assert "| always the second candidate |" in out
    other = load_config("smoke", over + ["sim.episode.max_steps=123"])
    manifest = json.loads((pipe.folder("headroom", cfg) / "manifest.json").read_text())
    with pytest.raises(ConfigError, match="another simulator"):
        imitate.run_config(other, manifest, key)
