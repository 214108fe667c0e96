"""Communication: drops, delay, range."""

import dataclasses

import numpy as np

from pipeline.sim.comms import CommParams, Comms
from pipeline.sim.episode import TeamEnv
from tests.conftest import sim_with


def _run(n_steps, params, positions=None, n=3, seed=0):
    c = Comms(n, params, np.random.default_rng(seed))
    pos = np.zeros((n, 2)) if positions is None else positions
    for t in range(n_steps + 1):
        c.step(t, pos, [f"{r}@{t}" for r in range(n)])
    return c


def test_perfect_delivers_this_step():
    c = _run(5, CommParams(0, 0.0, 0))
    for r in range(3):
        assert {s: m.sent for s, m in c.known(r).items()} == {s: 5 for s in range(3) if s != r}


def test_drop_one_delivers_nothing():
    c = _run(50, CommParams(0, 1.0, 0))
    assert all(c.known(r) == {} for r in range(3))


def test_delay_makes_data_d_steps_old():
    for d in (1, 4):
        c = _run(20, CommParams(0, 0.0, d))
        for r in range(3):
            assert all(m.sent == 20 - d and m.payload == f"{s}@{20 - d}"
                       for s, m in c.known(r).items())


def test_drop_probability_is_respected():
    c = Comms(2, CommParams(0, 0.3, 0), np.random.default_rng(1))
    got = 0
    for t in range(4000):
        c.step(t, np.zeros((2, 2)), [0, 1])
        got += c.known(0).get(1) is not None and c.known(0)[1].sent == t
    assert abs(got / 4000 - 0.7) < 0.03


def test_range_limit():
    pos = np.array([[0.0, 0.0], [5.0, 0.0], [50.0, 0.0]])
    c = _run(3, CommParams(10.0, 0.0, 0), positions=pos)
    assert set(c.known(0)) == {1} and set(c.known(2)) == set()


def test_episode_knowledge_follows_comms(paper_world, paper_cfg):
    base = sim_with(paper_cfg.sim, max_steps=30, sigma_max=1e9)
    for drop, delay in ((1.0, 0), (0.0, 3), (0.0, 0)):
        sim = dataclasses.replace(base, comms=dataclasses.replace(base.comms, drop=drop,
                                                                  delay=delay))
        env = TeamEnv(paper_world, sim)
        ready, _ = env.reset(seed=1)
        goals = {r: paper_world.starts[r, :2] + [30.0, 0.0] for r in ready}
        goals = {r: np.clip(g, 6, 74) for r, g in goals.items()}
        while True:
            ready, term, trunc, _ = env.step(goals if False else
                                             {r: goals[r] + 0.5 for r in ready})
            if term or trunc:
                break
        for r in range(env.n):
            local = env.local_map(r)
            others = [s for s in range(env.n) if s != r]
            if drop == 1.0:
                # of a teammate r holds only the start the team shared (its own estimator)
                assert all(local.n_poses[s] == 1 for s in others) and local.goals == {}
                assert (local.landmarks == env.knowledge.seen[r]).all()
            else:
                # robot s had t - delay + 1 poses when it sent the newest message r holds
                assert all(local.n_poses[s] == env.t - delay + 1 for s in others)
