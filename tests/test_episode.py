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


def test_expected_map_rmse_weights_each_robots_vertices_by_its_poses():
    """Hand-made covariances: robot 0 knows 10 poses (vertex traces 1, 3 and its newest pose
    5: mean 3), robot 1 4 poses (vertex trace 2), two landmarks (0.5, 1.5), robot 2 none:
    (10 * 3 + 4 * 2 + 2) / 16."""
    from pipeline.sim.observation import expected_map_rmse

    def covs(*traces):
        return np.array([np.diag([t / 2, t / 2, 9.0]) for t in traces]).reshape(-1, 3, 3)

    got = expected_map_rmse(np.array([10, 4, 0]), {0: covs(1, 3), 1: covs(2)}, 0,
                            covs(5)[0], np.array([np.eye(2) * 0.25, np.eye(2) * 0.75]))
    assert got == pytest.approx(np.sqrt(40 / 16))
    assert np.isnan(expected_map_rmse(np.zeros(3, int), {}, 0, np.eye(3), np.empty((0, 2, 2))))


def test_map_sd_is_the_rms_position_sd_over_every_pose_and_landmark_it_knows(paper_world,
                                                                            paper_cfg):
    """With a keyframe at every pose (and no covariance cached across updates) the observation's
    expected map RMSE is sqrt of the mean position-covariance trace over every pose and landmark
    of the robot's local map, each covariance from a gtsam Marginals over the whole graph (which
    linearises at the current estimate, iSAM2's marginals at its own linearisation point: within
    a percent)."""
    import dataclasses

    from pipeline.agents.baselines import NearestFrontier
    from pipeline.agents.training import reward_params
    from pipeline.mapping.slam import landmark_key, pose_key
    from pipeline.sim.rollout import run_episode

    sim = sim_with(paper_cfg.sim, max_steps=60, sigma_max=1e9)
    sim = dataclasses.replace(sim, mapping=dataclasses.replace(sim.mapping, keyframe_every=1,
                                                               refresh_rtol=0.0))
    checked = []

    def check(env, obs, action, k):
        kn = env.knowledge
        m, local = kn.slam.marginals(), kn.local_map(obs.robot)
        tr = [np.trace(m.marginalCovariance(pose_key(s, i))[:2, :2])
              for s in range(env.n) for i in range(int(local.n_poses[s]))]
        tr += [np.trace(m.marginalCovariance(landmark_key(j)))
               for j in sorted(kn.slam.landmarks) if local.landmarks[j]]
        checked.append((obs.map_sd, np.sqrt(np.mean(tr))))

    run_episode(TeamEnv(paper_world, sim), NearestFrontier(), seed=4,
                rp=reward_params(paper_cfg), on_decision=check)
    got, want = np.array(checked).T
    assert len(got) >= 6 and want.max() > 5 * want.min()
    np.testing.assert_allclose(got, want, rtol=1e-2)
    assert np.abs(got / want - 1).mean() < 2e-3
