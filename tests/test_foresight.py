"""How well a recorded number foretells a sigma_max end (`pipeline.analysis.foresight`), on
hand-made tables."""

import itertools

import numpy as np
import pandas as pd

from pipeline.analysis.foresight import auc, before_failure, foresight_table


def test_auc_is_the_share_of_correctly_ordered_pairs():
    rng = np.random.default_rng(3)
    s = rng.integers(0, 6, 40).astype(float)   # with ties
    y = rng.random(40) < 0.3
    pairs = [(1.0 if a > b else 0.5 if a == b else 0.0)
             for a, b in itertools.product(s[y], s[~y])]
    assert np.isclose(auc(s, y), np.mean(pairs))
    assert auc(s, np.zeros(40, bool)) != auc(s, np.zeros(40, bool))   # NaN: no positives


def _tables():
    episodes = pd.DataFrame({"episode_id": ["a", "b", "c"], "why": ["sigma_max", "explored",
                                                                    "max_steps"],
                             "steps": [100, 120, 300]})
    decisions = pd.DataFrame({
        "episode_id": ["a"] * 4 + ["b"] * 3 + ["c"] * 3,
        "method": ["m"] * 10,
        "step": [0, 40, 60, 90, 0, 50, 110, 0, 250, 295],
        "sigma": [0.1, 0.3, 0.8, 0.9, 0.1, 0.2, 0.3, 0.1, 0.2, 0.2],
        "cxx": [0.01, 0.1, 0.3, 0.4, 0.01, 0.2, 0.5, 0.01, 0.1, 0.1],
        "cyy": [0.01, 0.1, 0.3, 0.4, 0.01, 0.2, 0.5, 0.01, 0.1, 0.1],
        "ex": [0.0, 0.3, 1.0, 2.0, 0.0, 0.1, 0.2, 0.0, 0.1, 0.1],
        "ey": [0.0, 0.4, 0.0, 0.0, 0.0, 0.1, 0.2, 0.0, 0.1, 0.1]})
    return decisions, episodes


def test_before_failure_marks_the_last_steps_of_sigma_max_episodes_only():
    d, e = _tables()
    np.testing.assert_array_equal(before_failure(d, e, 50),
                                  [False, False, True, True] + [False] * 6)
    assert before_failure(d, e, 100)[:4].all() and not before_failure(d, e, 1000)[4:].any()


def test_the_table_by_hand():
    d, e = _tables()
    t = foresight_table(d, e, 50).set_index("column")
    # sigma: the two pre-failure decisions (0.8, 0.9) above every other one
    assert t.loc["sigma", "auc"] == 1.0 and t.loc["sigma", "before"] == 2
    assert np.isclose(t.loc["sigma", "threshold"], 0.85)
    assert np.isclose(t.loc["sigma", "flagged"], 0.1) and t.loc["sigma", "precision"] == 1.0
    # the pose sd: sqrt(0.6), sqrt(0.8) before the failure; episode b's sqrt(1.0) lies above both
    assert np.isclose(t.loc["sd_pose", "auc"], (7 + 7) / 16)
    assert np.isclose(t.loc["sd_pose", "flagged"], 0.2) and t.loc["sd_pose", "precision"] == 0.5
    # the true error: 1.0 and 2.0 before it, every other below
    assert t.loc["err_pose", "auc"] == 1.0
