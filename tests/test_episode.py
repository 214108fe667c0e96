"""The episode runner: its shape, its limits, determinism."""

import numpy as np
import pytest

from pipeline.sim.episode import TeamEnv
from tests.conftest import sim_with


def _rollout(world, sim, seed, goal_seed=0):
    env = TeamEnv(world, sim)
    rng = np.random.default_rng(goal_seed)
    ready, info = env.reset(seed=seed)
    assert ready == list(range(env.n)) and info["t"] == 0
    events = []
    while True:
        ready, term, trunc, info = env.step({r: rng.uniform(6, 74, 2) for r in ready})
        events.append((info["t"], dict(info["events"])))
        if term or trunc:
            return env, events, term, trunc


def test_truncates_at_max_steps(paper_world, paper_cfg):
    env, events, term, trunc = _rollout(paper_world, sim_with(paper_cfg.sim, max_steps=60,
                                                              sigma_max=1e9), seed=0)
    assert trunc and not term and env.t == 60 and env.why == "max_steps"
    assert np.all(env.distance <= 60 + 1e-9) and np.all(env.distance > 30)
    with pytest.raises(RuntimeError):
        env.step({})


def test_terminates_on_sigma_max(paper_world, paper_cfg):
    env, _, term, trunc = _rollout(paper_world, sim_with(paper_cfg.sim, max_steps=300,
                                                         sigma_max=0.2), seed=0)
    assert term and env.why == "sigma_max"
    assert env.last_errors["sigma"].max() > 0.2


def test_distance_from_ground_truth(paper_world, paper_cfg):
    env, *_ = _rollout(paper_world, sim_with(paper_cfg.sim, max_steps=40, sigma_max=1e9), 2)
    steps = np.linalg.norm(np.diff(env.truth[:, :env.t + 1, :2], axis=1), axis=-1).sum(axis=1)
    np.testing.assert_allclose(env.distance, steps, atol=1e-9)


def test_same_seed_same_everything(paper_world, paper_cfg):
    sim = sim_with(paper_cfg.sim, max_steps=80, sigma_max=1e9)
    a, ea, *_ = _rollout(paper_world, sim, seed=5)
    b, eb, *_ = _rollout(paper_world, sim, seed=5)
    c, *_ = _rollout(paper_world, sim, seed=6)
    assert ea == eb
    np.testing.assert_array_equal(a.truth, b.truth)
    np.testing.assert_array_equal(a.slam.current, b.slam.current)
    pa, la = a.slam.estimate()
    pb, lb = b.slam.estimate()
    for x, y in zip(pa, pb):
        np.testing.assert_array_equal(x, y)
    assert a.errors()["rmse_pose"] == b.errors()["rmse_pose"]
    assert not np.array_equal(a.slam.current, c.slam.current)


def test_errors_are_consistent(paper_world, paper_cfg):
    env, *_ = _rollout(paper_world, sim_with(paper_cfg.sim, max_steps=50, sigma_max=1e9), 3)
    e = env.errors()
    assert e["rmse_pose"] > 0 and np.isfinite(e["rmse_pose"])
    # with perfect comms every robot knows the whole team map: equal local RMSE
    assert np.allclose(e["sigma"], e["sigma"][0])
    assert e["current_cov"].shape == (env.n, 3, 3)
    assert np.all(np.linalg.eigvalsh(e["current_cov"]) > 0)
