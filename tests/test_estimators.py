"""Per-robot SLAM estimators under imperfect communication: each robot's graph holds exactly what
it measured and what its teammates' messages brought it."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from pipeline.agents.training import net_params, reward_params
from pipeline.config import load_config
from pipeline.evaluation import grid, run_task
from pipeline.mapping.slam import TeamSlam
from pipeline.sim.episode import TeamEnv
from pipeline.sim.estimators import ODOMETRY, RENDEZVOUS, RobotEstimators
from pipeline.sim.world import generate_map
from tests.conftest import sim_with


def _sim(cfg, drop=0.0, delay=0, range_m=0.0, steps=80):
    sim = sim_with(cfg.sim, max_steps=steps, sigma_max=1e9)
    return dataclasses.replace(sim, comms=dataclasses.replace(sim.comms, drop=drop,
                                                              delay=delay, range=range_m))


def _drive(env, seed, steps, goal_offsets=((30.0, 5.0), (5.0, 30.0), (-20.0, 25.0))):
    """Fixed goals (clipped into the map), renewed when reached, for `steps` team steps."""
    ready, _ = env.reset(seed=seed)
    starts = env.world.starts[:env.n, :2]
    goals = {r: np.clip(starts[r] + goal_offsets[r % 3], 6, env.world.size - 6) for r in ready}
    while env.t < steps:
        ready, term, trunc, _ = env.step({r: goals[r] for r in ready})
        for r in ready:
            goals[r] = np.clip(starts[r] - goal_offsets[r % 3], 6, env.world.size - 6)
        if term or trunc:
            break
    return env


@pytest.fixture(scope="module")
def cfg(paper_cfg):
    return paper_cfg


@pytest.fixture(scope="module")
def world(paper_cfg):
    return generate_map(paper_cfg.maps, 3)


def test_with_nothing_lost_every_robot_estimator_is_the_joint_graph(cfg, world):
    sim = _sim(cfg)
    joint = _drive(TeamEnv(world, sim), 5, 60)
    per = _drive(TeamEnv(world, sim, estimation="per_robot"), 5, 60)
    assert per.knowledge.per_robot and not joint.knowledge.per_robot and per.t == joint.t
    jp, jl = joint.knowledge.slam.estimate()
    for r in range(per.n):
        slam = per.knowledge.estimator(r)
        assert slam.n_poses == joint.knowledge.slam.n_poses
        pp, pl = slam.estimate()
        for a, b in zip(pp, jp):
            np.testing.assert_allclose(a, b, atol=1e-9)
        assert sorted(pl) == sorted(jl)
        np.testing.assert_allclose([pl[j] for j in sorted(pl)], [jl[j] for j in sorted(jl)],
                                   atol=1e-9)
        np.testing.assert_allclose(slam.current_cov[r], joint.knowledge.slam.current_cov[r],
                                   atol=1e-12)
    ej, ep = joint.errors(), per.errors()
    np.testing.assert_allclose(ep["sigma"], ej["sigma"], atol=1e-9)
    np.testing.assert_allclose(ep["rmse_pose"], ej["rmse_pose"], atol=1e-9)


def test_without_communication_a_robot_estimates_from_its_own_measurements_alone(
        cfg, world, monkeypatch):
    """drop = 1: robot r's graph equals a SLAM of r's own log (and the shared start), built
    here record by record; its rendezvous observations of teammates never enter it."""
    env = TeamEnv(world, _sim(cfg, drop=1.0))
    start = {}
    real = RobotEstimators.initialize

    def keep(self, *args):
        start["args"] = args
        real(self, *args)

    monkeypatch.setattr(RobotEstimators, "initialize", keep)
    _drive(env, 2, 70)
    est = env.knowledge.estimators
    for r in range(env.n):
        solo = TeamSlam(env.n, env.noise, env.slam_params, own=r)
        solo.initialize(*start["args"])
        log = est.logs[r]
        for t in range(env.t + 1):
            for rec in (x for x in log if x.t == t and x.kind != RENDEZVOUS):
                (solo.add_odometry if rec.kind == ODOMETRY else solo.add_landmarks)(r, *rec.data)
            solo.update()
        mine, theirs = solo.estimate(), est.slams[r].estimate()
        for a, b in zip(mine[0], theirs[0]):
            np.testing.assert_allclose(a, b, atol=1e-9)
        assert sorted(mine[1]) == sorted(theirs[1])
        assert est.slams[r].n_poses[r] == env.t + 1
        assert all(est.slams[r].n_poses[s] == 1 for s in range(env.n) if s != r)
        assert not est.cursor[r, np.arange(env.n) != r].any()
    made = [rec for log in est.logs for rec in log if rec.kind == RENDEZVOUS]
    assert made, "the team started together: some rendezvous was observed"
    assert sum(len(p) for p in est.pending) == len(made)   # each still waits for its teammate


def test_with_a_delay_a_robot_holds_its_teammates_records_up_to_t_minus_d(cfg, world):
    d = 4
    env = _drive(TeamEnv(world, _sim(cfg, delay=d)), 1, 50)
    est, t = env.knowledge.estimators, env.t
    for r in range(env.n):
        for s in range(env.n):
            if s == r:
                continue
            upto = sum(1 for rec in est.logs[s] if rec.t <= t - d)
            assert est.cursor[r, s] == upto
            assert est.slams[r].n_poses[s] == t - d + 1
            assert env.local_map(r).n_poses[s] == t - d + 1


def test_a_rendezvous_waits_for_the_teammates_poses_then_ties_the_graphs(cfg, world):
    """Delay d: robot a's observation of b at step t cannot enter a's graph until b's poses of
    step t arrive at t + d; then it is added, and a's graph holds it."""
    d = 3
    env = TeamEnv(world, _sim(cfg, delay=d, steps=40))
    env.reset(seed=4)
    est = env.knowledge.estimators
    seen_waiting = False
    while env.t < 35:
        env.step({r: env.world.starts[r, :2] + [0.5 * (r + 1), 0.5] for r in range(env.n)})
        for a in range(env.n):
            for rec in est.pending[a]:
                b, _, ia, ib = rec.data
                seen_waiting |= rec.robot == a
                # it waits exactly while b's pose ib is not in a's graph
                assert est.slams[a].n_poses[b] <= ib or est.slams[a].n_poses[rec.robot] <= ia
    assert seen_waiting
    made = [rec for log in est.logs for rec in log if rec.kind == RENDEZVOUS and rec.t <= env.t - d]
    assert made and not any(rec in est.pending[rec.robot] for rec in made)


def test_a_no_communication_robot_pose_is_consistent():
    """NEES of each robot's own pose in its own estimator, from decisions.csv, with no
    communication (drop = 1): the mean of a chi-square with 2 degrees of freedom, within the
    band the joint-graph test uses."""
    cfg = load_config("smoke", [
        "sim.episode.max_steps=150", "evaluate.seeds=2", "evaluate.methods=[nearest]",
        "evaluate.comm_settings=[{name: alone, drop: 1.0}]",
        "evaluate.sweeps=[{name: c, methods: [nearest, random], comms: [alone]}]",
        "evaluate.map_sets=[]"])
    sets = {"main": [generate_map(cfg.maps, k) for k in range(cfg.maps.count)]}
    tasks = [t for t in grid(cfg, sets, None, reward_params(cfg), net_params(cfg))
             if t.comm.name == "alone"]
    d = pd.DataFrame([r for t in tasks for r in run_task(t)[1]])
    assert len(d) >= 100
    e = d[["ex", "ey"]].to_numpy()
    C = np.stack([np.column_stack([d.cxx, d.cxy]), np.column_stack([d.cxy, d.cyy])], axis=1)
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(C), e)
    assert 1.0 <= nees.mean() <= 3.5, nees.mean()
