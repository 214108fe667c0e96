"""The select stage's rules and its validation episodes (pipeline/agents/selection.py)."""

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.agents import selection, training
from pipeline.agents.gcn_dqn import QNetwork
from pipeline.config import ConfigError, load_config


def _table(returns, poses):
    return pd.DataFrame({"candidate": [f"c{i}" for i in range(len(returns))],
                         "validation_return": returns, "validation_rmse_pose": poses})


def test_return_rule_takes_the_highest_return_and_the_earlier_of_a_tie():
    t = _table([300.0, 310.0, 310.0, np.nan], [0.3, 0.5, 0.2, 0.1])
    assert selection.choose(t, "return") == 1
    assert selection.choose(t, "return", tolerance=50.0) == 1   # the rule ignores it


def test_return_pose_rule_takes_the_most_accurate_within_the_tolerance():
    t = _table([300.0, 310.0, 305.0, 250.0, np.nan], [0.35, 0.50, 0.40, 0.10, 0.05])
    # within 10 of 310: candidates 0 (300), 1, 2; the most accurate of them is 0
    assert selection.choose(t, "return_pose", tolerance=10.0) == 0
    assert selection.choose(t, "return_pose", tolerance=5.0) == 2
    # no tolerance: the highest return alone (the pose RMSE only breaks exact ties)
    assert selection.choose(t, "return_pose", tolerance=0.0) == 1
    # a far less successful candidate does not win by its accuracy; a failed one never does
    assert selection.choose(t, "return_pose", tolerance=59.0) == 0
    assert selection.choose(t, "return_pose", tolerance=60.0) == 3
    tie = _table([310.0, 310.0], [0.4, 0.3])
    assert selection.choose(tie, "return") == 0 and selection.choose(tie, "return_pose") == 1


def test_rules_refuse_what_they_cannot_choose_from():
    with pytest.raises(ValueError, match="no candidate finished"):
        selection.choose(_table([np.nan, np.nan], [np.nan, np.nan]), "return_pose")
    with pytest.raises(ValueError, match="one of return, return_pose"):
        selection.choose(_table([1.0], [0.1]), "rmse")
    with pytest.raises(ConfigError, match="select.criterion"):
        load_config("smoke", ["select.criterion=pose"])


def test_validation_row_measures_what_the_return_only_selection_measured():
    """The row's return is the mean `heldout_returns` gives on the same episodes (the rule
    "return" selects as before, bit for bit), and its RMSEs are those of the episodes' ends."""
    cfg = load_config("smoke", ["select.validation_maps=1", "select.validation_seeds=2"])
    torch.manual_seed(3)
    weights = training.weights_bytes(QNetwork(training.net_params(cfg)))
    row = selection.validation_row(cfg, "c", weights)
    r = training.heldout_returns(cfg, weights, 1, 2, base_seed=cfg.select.validation_base_seed,
                                 seed_offset=20_000)
    assert row["validation_return"] == float(np.nanmean(r))
    assert row["validation_failed"] == 0
    task = training.HeldoutTask(cfg, weights, 0, cfg.select.validation_base_seed, 0, 20_001)
    ret, pose, lm = selection.validation_episode(task)
    assert ret == r[0, 1] and 0.0 < pose < 5.0 and 0.0 < lm < 5.0
    ep2 = selection.validation_episode(training.HeldoutTask(
        cfg, weights, 0, cfg.select.validation_base_seed, 0, 20_000))
    assert row["validation_rmse_pose"] == pytest.approx((ep2[1] + pose) / 2, rel=1e-12)
