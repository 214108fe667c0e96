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
    steps = np.linalg.norm(np.diff(env.true_world.truth[:, :env.t + 1, :2], axis=1),
                           axis=-1).sum(axis=1)
    np.testing.assert_allclose(env.distance, steps, atol=1e-9)


def test_same_seed_same_everything(paper_world, paper_cfg):
    sim = sim_with(paper_cfg.sim, max_steps=80, sigma_max=1e9)
    a, ea, *_ = _rollout(paper_world, sim, seed=5)
    b, eb, *_ = _rollout(paper_world, sim, seed=5)
    c, *_ = _rollout(paper_world, sim, seed=6)
    assert ea == eb
    np.testing.assert_array_equal(a.true_world.truth, b.true_world.truth)
    np.testing.assert_array_equal(a.knowledge.slam.current, b.knowledge.slam.current)
    pa, la = a.knowledge.slam.estimate()
    pb, lb = b.knowledge.slam.estimate()
    for x, y in zip(pa, pb):
        np.testing.assert_array_equal(x, y)
    assert a.errors()["rmse_pose"] == b.errors()["rmse_pose"]
    assert not np.array_equal(a.knowledge.slam.current, c.knowledge.slam.current)


def test_errors_are_consistent(paper_world, paper_cfg):
    env, *_ = _rollout(paper_world, sim_with(paper_cfg.sim, max_steps=50, sigma_max=1e9), 3)
    e = env.errors()
    assert e["rmse_pose"] > 0 and np.isfinite(e["rmse_pose"])
    # with perfect comms every robot knows the whole team map: equal local RMSE
    assert np.allclose(e["sigma"], e["sigma"][0])
    assert e["current_cov"].shape == (env.n, 3, 3)
    assert np.all(np.linalg.eigvalsh(e["current_cov"]) > 0)


def test_transitions_carry_their_simulation_steps_and_discount_per_step(paper_world, paper_cfg):
    """Each robot's transitions chain from its first decision (t = 0) to the episode's end, so
    their steps add up to the episode length; under per-step discounting a transition of k steps
    is discounted gamma^k and an n-step merge of them gamma^(their total steps)."""
    import dataclasses

    from pipeline.agents.baselines import RandomFrontier
    from pipeline.agents.gcn_dqn import NStep, Transition
    from pipeline.agents.training import dqn_params, reward_params, transition_discount
    from pipeline.sim.rollout import run_episode

    env = TeamEnv(paper_world, sim_with(paper_cfg.sim, max_steps=80, sigma_max=1e9))
    got = []
    s = run_episode(env, RandomFrontier(seed=3), seed=1, rp=reward_params(paper_cfg),
                    on_transition=got.append)
    assert s.truncated and s.steps == 80
    per_robot = {r: [t.steps for t in got if t.robot == r] for r in range(env.n)}
    assert all(sum(k) == 80 and min(k) >= 1 for k in per_robot.values())
    assert max(len(k) for k in per_robot.values()) >= 2

    p = dqn_params(paper_cfg)
    assert transition_discount(dataclasses.replace(p, discount="decision", gamma=0.9), 7) == 0.9
    step = dataclasses.replace(p, discount="step", gamma=0.99, n_step=3)
    assert transition_discount(step, 7) == pytest.approx(0.99 ** 7)
    k = per_robot[0][:3]
    acc, out = NStep(3), []
    for i, steps in enumerate(k):
        out += acc.push(0, Transition(f"s{i}", 0, 1.0, f"s{i + 1}", False,
                                      transition_discount(step, steps)))
    if len(k) == 3:
        (merged,) = out
    else:
        (merged,) = acc.flush()[:1]
    assert merged.gamma == pytest.approx(0.99 ** sum(k))
    assert merged.reward == pytest.approx(sum(0.99 ** sum(k[:i]) for i in range(len(k))))
