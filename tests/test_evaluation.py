"""Evaluation: paired episodes, baseline behaviour, failures as rows, executors agree."""

import dataclasses
from collections import Counter

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.agents.baselines import CostUtility, NearestFrontier
from pipeline.agents.em import EMPlanner, NearestEM, propagate_straight
from pipeline.agents.gcn_dqn import QNetwork
from pipeline.agents.training import GreedyPolicy, net_params, reward_params, weights_bytes
from pipeline.config import load_config
from pipeline.evaluation import cells, grid, make_policy, run_task
from pipeline.mapping.frontiers import EXPLORATION, REVISIT, Frontiers
from pipeline.parallel import DaskExecutor, LocalExecutor
from pipeline.geometry import between1, wrap
from pipeline.sim.episode import TeamEnv
from pipeline.sim.world import generate_maps


@pytest.fixture(scope="module")
def smoke():
    return load_config("smoke", ["evaluate.methods=[nearest,random,cost_utility,em]",
                                 "evaluate.sweeps=[]"])


@pytest.fixture(scope="module")
def tasks(smoke):
    sets = {"main": generate_maps(smoke.maps)}
    return grid(smoke, sets, None, reward_params(smoke), net_params(smoke))


def test_grid_is_the_product_without_duplicates(paper_cfg):
    cfg = load_config("paper")
    c = cells(cfg)
    assert len(c) == len(set(c))
    assert {m for m, *_ in c} == set(cfg.evaluate.methods)


def test_a_sweep_runs_the_episode_and_training_seeds_it_asks_for(smoke):
    cfg = load_config("smoke", [
        "train.seeds=[4,2,7]", "evaluate.seeds=2", "evaluate.methods=[learned,nearest]",
        "evaluate.sweeps=[{name: a, methods: [learned, nearest], team_sizes: [2], seeds: 1,"
        " train_seeds: 2}, {name: b, methods: [learned], team_sizes: [2], seeds: 3}]"])
    sets = {"main": generate_maps(cfg.maps)}
    weights = {s: bytes([s]) for s in (2, 4, 7)}
    count = Counter((t.method, t.team_size, t.train_seed)
                    for t in grid(cfg, sets, weights, reward_params(cfg), net_params(cfg)))
    maps = cfg.maps.count
    # the base cell: every episode seed and every policy
    assert {count[("learned", 3, s)] for s in (4, 2, 7)} == {2 * maps}
    assert count[("nearest", 3, None)] == 2 * maps
    # sweep a alone would run the first two training seeds on one episode seed; sweep b names
    # the learned cell too, with three episode seeds and all training seeds: the most of both
    assert [count[("learned", 2, s)] for s in (4, 2, 7)] == [3 * maps] * 3
    assert count[("nearest", 2, None)] == 1 * maps
    one = load_config("smoke", ["train.seeds=[4,2,7]", "evaluate.methods=[nearest]",
                                "evaluate.sweeps=[{name: a, methods: [learned], seeds: 1,"
                                " train_seeds: 2, team_sizes: [2]}]"])
    seeds = {t.train_seed for t in grid(one, sets, weights, reward_params(one), net_params(one))
             if t.method == "learned"}
    assert seeds == {4, 2}   # the first two of train.seeds, in its order


def test_an_ensemble_runs_once_per_episode_with_every_seeds_weights(smoke):
    cfg = load_config("smoke", ["train.seeds=[4,2,7]", "evaluate.seeds=2", "evaluate.sweeps=[]",
                                "evaluate.methods=[learned,learned_ensemble]"])
    sets = {"main": generate_maps(cfg.maps)}
    weights = {s: bytes([s]) for s in (2, 4, 7)}
    ens = [t for t in grid(cfg, sets, weights, reward_params(cfg), net_params(cfg))
           if t.method == "learned_ensemble"]
    assert len(ens) == 2 * cfg.maps.count
    assert {t.train_seed for t in ens} == {None}
    assert {t.weights for t in ens} == {(bytes([4]), bytes([2]), bytes([7]))}   # seeds' order


def test_the_ensemble_takes_the_argmax_of_the_mean_q(env):
    import torch
    from pipeline.agents.training import EnsemblePolicy
    p = net_params(load_config("paper_all_frontiers"))
    torch.manual_seed(0)
    qs = [QNetwork(p).eval() for _ in range(3)]
    obs = env.observe(0)
    chosen = EnsemblePolicy(qs).choose(obs)
    # the networks disagree here, so a policy of one of them would not pass
    assert len({GreedyPolicy(q).choose(obs) for q in qs}) == 3
    assert EnsemblePolicy(qs[:1]).choose(obs) == GreedyPolicy(qs[0]).choose(obs)

    class MeanNet(torch.nn.Module):   # one network whose output is the three networks' mean
        def __init__(self):
            super().__init__()
            self.p = p

        def forward(self, graph):
            return (qs[0](graph) + qs[1](graph) + qs[2](graph)) / 3

    assert chosen == GreedyPolicy(MeanNet()).choose(obs)
    with pytest.raises(ValueError, match="at least one"):
        EnsemblePolicy([])


def _fixed_q(p, g, values: dict):
    """A stand-in Q-network of NetParams `p`: Q 0 at every vertex but the frontiers of prepared
    graph `g` given in `values` ({frontier index: Q})."""
    rows = torch.nonzero(g.frontier_mask).flatten()

    class Fixed(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.p = p

        def forward(self, graph):
            q = torch.zeros(graph.num_nodes)
            for k, v in values.items():
                q[rows[k]] = v
            return q

    return Fixed()


def test_the_cautious_policy_departs_from_nearest_only_by_more_than_its_advantage(env):
    import torch
    from pipeline.agents.gcn_dqn import prepare
    from pipeline.agents.training import CautiousPolicy
    p = net_params(load_config("paper_all_frontiers"))
    obs = env.observe(0)
    g = prepare(obs.graph, p)
    allowed = np.flatnonzero(g.action_mask.numpy())
    nearest = NearestFrontier().choose(obs)
    other = int(next(k for k in allowed if k != nearest))
    lead = _fixed_q(p, g, {other: 0.25})   # Q 0 everywhere, but `other` frontier leads by 0.25
    assert CautiousPolicy(lead, 0.125).choose(obs) == other
    assert CautiousPolicy(lead, 0.25).choose(obs) == nearest   # by more than, not as much as
    assert CautiousPolicy(lead, 0.5).choose(obs) == nearest
    # random networks: 0 is the greedy policy, a large advantage is nearest frontier
    torch.manual_seed(0)
    qs = [QNetwork(p).eval() for _ in range(3)]
    assert any(GreedyPolicy(q).choose(obs) != nearest for q in qs)
    for q in qs:
        assert CautiousPolicy(q, 0.0).choose(obs) == GreedyPolicy(q).choose(obs)
        assert CautiousPolicy(q, 1e9).choose(obs) == nearest


def _observations_with_a_loop(paper_world, paper_cfg, n=6):
    """Observations of a nearest-frontier episode on a paper map where some loop frontier
    (revisit or rendezvous) is allowed."""
    env = TeamEnv(paper_world, paper_cfg.sim)
    ready, _ = env.reset(seed=3)
    found = []
    for _ in range(200):
        goals = {}
        for r in ready:
            obs = env.observe(r)
            if (obs.frontiers.allowed & (obs.graph.frontier_kind != EXPLORATION)).any():
                found.append(obs)
            goals[r] = obs.frontiers.xy[NearestFrontier().choose(obs)]
        if len(found) >= n:
            break
        ready, terminated, truncated, _ = env.step(goals)
        if terminated or truncated:
            break
    assert len(found) >= n, "the episode should offer loops"
    return found


def test_the_loops_policy_takes_nearest_frontiers_goal_or_a_loop(paper_world, paper_cfg):
    from pipeline.agents.gcn_dqn import prepare
    from pipeline.agents.training import LoopsPolicy
    p = net_params(load_config("paper_all_frontiers"))
    torch.manual_seed(0)
    qs = [QNetwork(p).eval() for _ in range(3)]
    seen_other, led = False, 0
    for obs in _observations_with_a_loop(paper_world, paper_cfg):
        kind, allowed = obs.graph.frontier_kind, obs.frontiers.allowed
        nearest = NearestFrontier().choose(obs)
        for q in qs:
            greedy, pick = GreedyPolicy(q).choose(obs), LoopsPolicy(q).choose(obs)
            assert allowed[pick] and (pick == nearest or kind[pick] != EXPLORATION)
            if greedy == nearest or kind[greedy] != EXPLORATION:
                assert pick == greedy       # the greedy choice, where it is allowed one
            else:
                seen_other = True
        # a network that prefers another exploration frontier gets nearest's choice, or a loop
        # it values above nearest's
        g = prepare(obs.graph, p)
        loop = int(np.flatnonzero(allowed & (kind != EXPLORATION))[0])
        others = np.flatnonzero(allowed & (kind == EXPLORATION) & (np.arange(len(kind)) != nearest))

        def net(values):
            return _fixed_q(p, g, values)

        if len(others):
            far = int(others[0])
            assert LoopsPolicy(net({far: 0.5, nearest: 0.1, loop: -0.1})).choose(obs) == nearest
            assert GreedyPolicy(net({far: 0.5, nearest: 0.1, loop: -0.1})).choose(obs) == far
            assert LoopsPolicy(net({far: 0.5, nearest: 0.1, loop: 0.25})).choose(obs) == loop
            led += 1
    assert seen_other, "some random network should prefer another exploration frontier"
    assert led, "some observation should offer another exploration frontier too"


def test_the_loops_policy_takes_its_best_loop_only_by_more_than_its_advantage(paper_world,
                                                                              paper_cfg):
    """planners.learned_loops.advantage: the best loop (by Q) where it leads nearest's choice by
    more than the advantage (negative: trailing by less than its size), nearest's otherwise; a
    network's other exploration frontiers never count; 0 is the plain LoopsPolicy."""
    from pipeline.agents.gcn_dqn import prepare
    from pipeline.agents.training import LoopsPolicy
    p = net_params(load_config("paper_all_frontiers"))
    torch.manual_seed(1)
    qs = [QNetwork(p).eval() for _ in range(3)]
    for obs in _observations_with_a_loop(paper_world, paper_cfg, n=3):
        kind, allowed = obs.graph.frontier_kind, obs.frontiers.allowed
        nearest = NearestFrontier().choose(obs)
        loops = np.flatnonzero(allowed & (kind != EXPLORATION))
        loops = loops[loops != nearest]
        g = prepare(obs.graph, p)
        others = np.flatnonzero(allowed & (kind == EXPLORATION) & (np.arange(len(kind)) != nearest))
        values = {nearest: 0.2, int(loops[0]): 0.1}
        if len(loops) > 1:
            values[int(loops[1])] = 0.15                 # the best loop trails nearest by 0.05
        best = int(loops[1]) if len(loops) > 1 else int(loops[0])
        if len(others):
            values[int(others[0])] = 1.0                 # never a choice of learned_loops
        net = _fixed_q(p, g, values)
        gap = 0.05 if len(loops) > 1 else 0.1
        assert LoopsPolicy(net, 0.0).choose(obs) == nearest
        assert LoopsPolicy(net, -gap - 0.01).choose(obs) == best
        assert LoopsPolicy(net, -gap + 0.01).choose(obs) == nearest
        assert LoopsPolicy(net, 0.5).choose(obs) == nearest
        lead = _fixed_q(p, g, {nearest: 0.0, best: 0.25})
        assert LoopsPolicy(lead, 0.125).choose(obs) == best
        assert LoopsPolicy(lead, 0.25).choose(obs) == nearest   # by more than, not as much as
        for q in qs:
            assert LoopsPolicy(q, -1.0).choose(obs) in set(loops.tolist()) | {nearest}
            assert LoopsPolicy(q, 1.0).choose(obs) in set(loops.tolist()) | {nearest}


def test_a_network_of_loops_acts_and_explores_only_among_nearests_goal_and_the_loops(
        paper_world, paper_cfg):
    """`train.net.actions=loops`: the prepared action mask is nearest frontier's choice and the
    allowed loops (computed here from the observation), the greedy choice is `learned_loops`'s
    with the same weights, and an exploratory decision draws from that set, all of it."""
    from pipeline.agents.gcn_dqn import epsilon_greedy, loops_mask, prepare
    from pipeline.agents.training import LoopsPolicy
    p_all = net_params(load_config("paper_all_frontiers"))
    p = net_params(load_config("paper_all_frontiers", ["train.net.actions=loops"]))
    assert p.actions == "loops" and p_all.actions == "all"
    torch.manual_seed(1)
    q_all = QNetwork(p_all).eval()
    q = QNetwork(p).eval()
    q.load_state_dict(q_all.state_dict())
    rng = np.random.default_rng(0)
    narrowed = 0
    for obs in _observations_with_a_loop(paper_world, paper_cfg):
        kind, allowed = obs.graph.frontier_kind, obs.frontiers.allowed
        nearest = NearestFrontier().choose(obs)
        expected = allowed & ((kind != EXPLORATION) | (np.arange(len(kind)) == nearest))
        assert np.array_equal(loops_mask(obs.graph), expected)
        g = prepare(obs.graph, p)
        assert np.array_equal(g.action_mask.numpy(), expected)
        assert np.array_equal(prepare(obs.graph, p_all).action_mask.numpy(), allowed)
        assert GreedyPolicy(q).choose(obs) == LoopsPolicy(q_all).choose(obs)
        drawn = {epsilon_greedy(q, g, 1.0, rng) for _ in range(200)}
        assert drawn == set(np.flatnonzero(expected).tolist())
        narrowed += int(expected.sum() < allowed.sum())
    assert narrowed, "some observation should offer another exploration frontier"


def test_the_cautious_policy_gets_its_advantage_from_the_config():
    cfg = load_config("smoke", ["evaluate.methods=[learned_cautious]", "evaluate.sweeps=[]",
                                "planners.learned_cautious.advantage=0.25"])
    net = net_params(cfg)
    w = weights_bytes(QNetwork(net))
    tasks = grid(cfg, {"main": generate_maps(cfg.maps)}, {s: w for s in cfg.train.seeds},
                 reward_params(cfg), net)
    assert tasks and {t.params for t in tasks} == {(("advantage", 0.25),)}
    assert make_policy(tasks[0]).advantage == 0.25


def test_episodes_leave_nothing_alive_and_share_only_the_read_only_network():
    """An evaluation worker runs hundreds of episodes in one process: after each, no simulator,
    SLAM or virtual map of it is left alive (nothing but the garbage collector needed); each
    policy's network is built once per process and shared, and an episode run again with the
    shared network gives the same row."""
    import gc
    from pipeline.evaluation import evaluation_network
    from pipeline.mapping.slam import TeamSlam
    from pipeline.mapping.virtual_map import VirtualMap
    cfg = load_config("smoke", ["evaluate.methods=[learned,nearest]", "evaluate.sweeps=[]",
                                "evaluate.map_sets=[]", "evaluate.seeds=1"])
    net = net_params(cfg)
    torch.manual_seed(0)
    weights = {s: weights_bytes(QNetwork(net)) for s in cfg.train.seeds}
    tasks = grid(cfg, {"main": generate_maps(cfg.maps)}, weights, reward_params(cfg), net)
    learned = [t for t in tasks if t.method == "learned"][:2]
    evaluation_network.cache_clear()

    def alive():
        gc.collect()
        return sum(type(o) in (TeamEnv, TeamSlam, VirtualMap) for o in gc.get_objects())

    assert alive() == 0
    rows = []
    for task in [*learned, learned[0], next(t for t in tasks if t.method == "nearest")]:
        row, recs = run_task(task)
        assert not row["failed"] and recs, row["why"]
        rows.append({k: v for k, v in row.items() if k != "decision_ms"})
        del recs
        assert alive() == 0, "an episode's simulator outlived it"
    assert rows[2] == rows[0]
    info = evaluation_network.cache_info()
    assert info.currsize == len({t.weights for t in learned}) and info.hits >= 1
    assert evaluation_network(net, learned[0].weights) is make_policy(learned[0]).q


def test_paired_methods_see_the_same_start_and_noise(tasks):
    a = next(t for t in tasks if t.method == "nearest" and t.map_index == 1)
    b = next(t for t in tasks if t.method == "random" and t.map_index == 1)
    assert a.episode_seed == b.episode_seed and a.world is b.world
    noises = []
    for task, goal in ((a, np.array([30.0, 30.0])), (b, np.array([8.0, 30.0]))):
        env = TeamEnv(task.world, task.sim)
        env.reset(seed=task.episode_seed)
        start = env.knowledge.slam.current.copy()
        tw, noise = env.true_world, []
        for _ in range(5):   # different goals, so different motion: the same noise
            prev = tw.poses.copy()
            measured = tw.drive(env.knowledge.slam.current, np.tile(goal, (3, 1)))
            # the noise realised: measured odometry minus the true motion
            noise += [z - between1(prev[r], tw.poses[r]) for r, (z, _) in enumerate(measured)]
        noises.append((start, np.array(noise)))
    np.testing.assert_array_equal(noises[0][0], noises[1][0])
    (_, na), (_, nb) = noises
    # the gyro's draw on the heading, and the accelerometer's along the heading (its size: the
    # direction follows the motion)
    np.testing.assert_allclose(wrap(na[:, 2]), wrap(nb[:, 2]), atol=1e-9)
    np.testing.assert_allclose(np.hypot(na[:, 0], na[:, 1]), np.hypot(nb[:, 0], nb[:, 1]),
                               atol=1e-9)
    assert np.abs(na[:, 2]).max() > 0 and not np.allclose(na[:, :2], nb[:, :2])


def _obs(env, xy, kind, owner, pose_cov=None):
    fr = Frontiers(xy=np.asarray(xy, float), kind=np.asarray(kind), owner=np.asarray(owner),
                   cov=np.tile(np.eye(2), (len(xy), 1, 1)), allowed=np.ones(len(xy), bool))
    o = env.observe(0)
    return dataclasses.replace(o, frontiers=fr, pose=o.pose.copy(),
                               pose_cov=o.pose_cov if pose_cov is None else pose_cov)


@pytest.fixture
def env(paper_world, paper_cfg):
    e = TeamEnv(paper_world, paper_cfg.sim)
    e.reset(seed=0)
    return e


def test_nearest_picks_the_nearest(env):
    p = env.knowledge.slam.current[0, :2]
    obs = _obs(env, [p + [10, 0], p + [0, 4], p + [-3, 0]], [EXPLORATION, EXPLORATION, REVISIT],
               [0, 1, 2])
    assert NearestFrontier().choose(obs) == 1   # nearest exploration frontier


def test_nearest_revisit_revisits_only_while_uncertain():
    """The nearest allowed revisiting frontier above the trace threshold, the nearest exploration
    frontier below it or when no revisit is allowed."""
    from pipeline.agents.baselines import revisit_when_uncertain
    kind = np.array([EXPLORATION, REVISIT, EXPLORATION, REVISIT])
    dist = np.array([3.0, 9.0, 1.0, 6.0])
    allowed = np.array([True, True, True, True])
    assert revisit_when_uncertain(allowed, kind, dist, 0.7, 0.6) == 3
    assert revisit_when_uncertain(allowed, kind, dist, 0.5, 0.6) == 2
    allowed[3] = False
    assert revisit_when_uncertain(allowed, kind, dist, 0.7, 0.6) == 1
    allowed[1] = False
    assert revisit_when_uncertain(allowed, kind, dist, 0.7, 0.6) == 2


def test_nearest_revisit_radius_limits_the_revisits():
    """With a radius only revisiting frontiers that near count; radius 0 is any distance."""
    from pipeline.agents.baselines import revisit_when_uncertain
    kind = np.array([EXPLORATION, REVISIT, EXPLORATION, REVISIT])
    dist = np.array([3.0, 9.0, 1.0, 6.0])
    allowed = np.ones(4, bool)
    assert revisit_when_uncertain(allowed, kind, dist, 0.7, 0.6, radius=0.0) == 3
    assert revisit_when_uncertain(allowed, kind, dist, 0.7, 0.6, radius=6.0) == 3
    assert revisit_when_uncertain(allowed, kind, dist, 0.7, 0.6, radius=5.0) == 2
    allowed[3] = False
    assert revisit_when_uncertain(allowed, kind, dist, 0.7, 0.6, radius=10.0) == 1
    assert revisit_when_uncertain(allowed, kind, dist, 0.7, 0.6, radius=8.0) == 2


def test_nearest_periodic_revisits_on_its_schedule_only():
    """At decisions start, start + every, ... of the team the nearest allowed revisiting frontier
    (nearest frontier's choice when none is allowed), nearest frontier's at every other; reset
    restarts the count."""
    from types import SimpleNamespace

    from pipeline import methods
    from pipeline.agents.baselines import NearestPeriodic
    xy = np.array([[3.0, 0.0], [9.0, 0.0], [1.0, 0.0], [0.0, 6.0]])
    kind = np.array([EXPLORATION, REVISIT, EXPLORATION, REVISIT])
    obs = SimpleNamespace(frontiers=SimpleNamespace(xy=xy, kind=kind, allowed=np.ones(4, bool)),
                          pose=np.zeros(3))
    policy = NearestPeriodic(every=3, start=1)
    assert [policy.choose(obs) for _ in range(8)] == [2, 3, 2, 2, 3, 2, 2, 3]
    policy.reset(7)
    assert [policy.choose(obs) for _ in range(2)] == [2, 3]
    obs.frontiers.allowed[3] = False      # the nearer revisit forbidden: the other one
    assert [policy.choose(obs) for _ in range(3)] == [2, 2, 1]
    obs.frontiers.allowed[1] = False      # none allowed: nearest frontier's choice
    assert [policy.choose(obs) for _ in range(3)] == [2, 2, 2]
    built = methods.build("nearest_periodic", params=methods.planner_params(
        "nearest_periodic", load_config("paper").planners))
    assert (built.every, built.start) == (12, 3)


def test_cost_utility_avoids_a_teammates_goal(env):
    p = env.knowledge.slam.current[0, :2]
    env.knowledge.comms.latest[0][1].payload.goal[:] = p + [5.0, 0.0]  # teammate 1 heads there
    obs = _obs(env, [p + [5.0, 0.5], p + [-7.0, 0.0]], [EXPLORATION, EXPLORATION], [0, 1])
    assert NearestFrontier().choose(obs) == 0
    assert CostUtility().choose(obs) == 1


def test_em_prefers_a_revisit_when_the_pose_is_uncertain(env):
    """Constructed case: the robot is 15 m from a mapped landmark whose surroundings were mapped
    with a mediocre pose (cell covariance I), and can explore fresh ground (prior cells)
    instead. With a large pose covariance only the revisit, whose landmark observation shrinks
    the pose covariance, can improve the map; with a certain pose, fresh ground wins."""
    w = env.world
    target = w.landmarks[np.argmin(np.linalg.norm(w.landmarks - w.starts[0, :2], axis=1))]
    ready = [0, 1, 2]
    while not env.knowledge.slam.landmarks:  # drive toward the nearest landmark until it is mapped
        ready, *_ = env.step({r: target + [2.5, 0.0] for r in ready})
    lm_id = next(iter(env.knowledge.slam.landmarks))
    env.observe(0)
    lm = env.knowledge.landmark_xy[0][lm_id]
    vm = env.knowledge.maps[0]
    away = np.array([1.0, 0.0]) if lm[0] < 40 else np.array([-1.0, 0.0])
    here = lm + 15.0 * away
    revisit = lm + 3.0 * away
    explore = here + 8.0 * np.array([0.0, 1.0 if lm[1] < 40 else -1.0])
    near = vm.cells_in_range(np.r_[revisit, 0.0])
    vm.info[near] = np.eye(2)          # mapped earlier, with a mediocre pose
    fresh = vm.cells_in_range(np.r_[explore, 0.0])
    vm.info[np.setdiff1d(fresh, near)] = vm.prior_info
    em = EMPlanner(w_distance=0.0, w_task=0.0)

    def pick(pose_cov):
        obs = _obs(env, [explore, revisit], [EXPLORATION, REVISIT], [0, lm_id],
                   pose_cov=pose_cov)
        obs.pose[:] = [*here, 0.0]
        return em.choose(obs)

    assert pick(np.diag([4.0, 4.0, 0.05])) == 1
    assert pick(np.diag([1e-4, 1e-4, 1e-6])) == 0
    # nearest_em hands the uncertain robot to EM (the revisit) and keeps the nearest exploration
    # frontier otherwise, where nearest frontier itself takes the exploration frontier both times
    em = NearestEM(trace=0.6, w_distance=0.0, w_task=0.0)
    assert pick(np.diag([4.0, 4.0, 0.05])) == 1 and pick(np.diag([0.2, 0.2, 0.05])) == 0
    em = NearestFrontier()
    assert pick(np.diag([4.0, 4.0, 0.05])) == 0


def test_em_closed_form_propagation_matches_the_step_recursion():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    P0 = A @ A.T
    th = np.array([0.3, -1.2])
    n = np.array([7, 12])
    P = propagate_straight(P0, th, n, 0.05, 0.01)
    for k in range(2):
        c, s = np.cos(th[k]), np.sin(th[k])
        F = np.array([[1, 0, -s], [0, 1, c], [0, 0, 1]])
        G = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        Q = np.diag([0.05 ** 2, 0.05 ** 2, 0.01 ** 2])
        R = P0.copy()
        for _ in range(n[k]):
            R = F @ R @ F.T + G @ Q @ G.T
        np.testing.assert_allclose(P[k], R, rtol=1e-10, atol=1e-12)


class _Crash:
    def choose(self, obs):
        raise RuntimeError("policy exploded")


def test_a_crashing_policy_gives_an_error_row(tasks):
    row, records = run_task(tasks[0], policy_factory=lambda t: _Crash())
    assert row["failed"] and row["why"].startswith("error: RuntimeError: policy exploded")
    assert records == []


class _GtsamLikeCrash:
    def choose(self, obs):
        raise RuntimeError("\nIndeterminate linear system detected while working near\n"
                           "variable 7061644215716937884 (Symbol: b156).\n\nThrown when ...")


def test_an_error_row_says_why_on_one_line(tasks):
    """gtsam's messages span lines; episodes.csv keeps one line per episode (as training's log)."""
    row, _ = run_task(tasks[0], policy_factory=lambda t: _GtsamLikeCrash())
    assert row["why"].startswith("error: RuntimeError: Indeterminate linear system detected "
                                 "while working near variable 7061644215716937884 (Symbol: b156). "
                                 "Thrown when ... (")
    assert "\n" not in row["why"]


def _summarise(results):
    eps = pd.DataFrame([r for r, _ in results])
    dec = pd.DataFrame([d for _, recs in results for d in recs])
    return eps.drop(columns=["decision_ms"]), dec.drop(columns=["decision_ms"])


def test_one_and_two_workers_and_dask_agree(tasks):
    sub = tasks[:6]
    one = _summarise(LocalExecutor(1).map(run_task, sub))
    two = _summarise(LocalExecutor(2).map(run_task, sub))
    pd.testing.assert_frame_equal(one[0], two[0])
    pd.testing.assert_frame_equal(one[1], two[1])
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        dask = _summarise(DaskExecutor(client).map(run_task, sub))
    pd.testing.assert_frame_equal(one[0], dask[0])
    pd.testing.assert_frame_equal(one[1], dask[1])


def test_decisions_say_whether_nearest_frontier_would_choose_the_same(tasks):
    """`nearest_choice` compares each decision with nearest frontier's on the same observation:
    always true for nearest itself, false somewhere for random frontier."""
    def decisions_of(method):
        task = next(t for t in tasks if t.method == method)
        return pd.DataFrame(run_task(task)[1])
    near, rand = decisions_of("nearest"), decisions_of("random")
    assert len(near) and near["nearest_choice"].all()
    assert len(rand) and not rand["nearest_choice"].all()
