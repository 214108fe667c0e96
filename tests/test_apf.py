"""The APF planner: never into an obstacle or out of the area; unreachable goals end as stuck."""

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.sim.apf import ProgressMonitor, plan
from pipeline.sim.episode import TeamEnv, sim_params
from pipeline.sim.world import generate_maps
from tests.conftest import sim_with


@pytest.fixture(scope="module")
def cfg():
    return load_config("paper")


def test_turn_limit_respected(cfg):
    *_, p, _ = sim_params(cfg.sim)
    rng = np.random.default_rng(0)
    for _ in range(200):
        pose = np.array([*rng.uniform(10, 70, 2), rng.uniform(-np.pi, np.pi)])
        turn, dist = plan(pose, rng.uniform(5, 75, 2), np.empty((0, 2)), 0.5, 80.0,
                          np.empty((0, 2)), p)
        assert abs(turn) <= p.max_turn + 1e-12 and dist in (0.0, p.step_length)


def test_random_goals_on_all_paper_maps_stay_safe(cfg):
    sim = sim_with(cfg.sim, max_steps=80, sigma_max=1e9)
    margin = cfg.sim.apf.safety_margin
    for world in generate_maps(cfg.maps):
        env = TeamEnv(world, sim)
        rng = np.random.default_rng(world.index)
        ready, _ = env.reset(seed=world.index)
        while True:
            ready, term, trunc, _ = env.step({r: rng.uniform(0, 80, 2) for r in ready})
            if term or trunc:
                break
        xy = env.true_world.truth[:, :env.t + 1, :2].reshape(-1, 2)
        assert world.inside(xy, margin=margin - 1e-9).all(), f"map {world.index} left the area"
        assert (world.obstacle_clearance(xy) >= margin - 1e-9).all(), \
            f"map {world.index}: a robot entered an obstacle"


@pytest.mark.parametrize("where", ["landmark", "outside"])
def test_unreachable_goal_ends_as_stuck(cfg, paper_world, where):
    import dataclasses
    sim = sim_with(cfg.sim, max_steps=200, sigma_max=1e9)
    # a goal radius smaller than the obstacle radius plus the safety margin: never reachable
    sim = dataclasses.replace(sim, apf=dataclasses.replace(sim.apf, goal_radius=0.5))
    env = TeamEnv(paper_world, sim, team_size=1)
    ready, _ = env.reset(seed=0)
    start = paper_world.starts[0, :2]
    if where == "landmark":
        goal = paper_world.landmarks[np.argmin(np.linalg.norm(paper_world.landmarks - start,
                                                              axis=1))]
    else:
        goal = np.array([-10.0, start[1]])
    ready, term, trunc, info = env.step({0: goal})
    assert info["events"] == {0: "stuck"}, info
    assert not trunc and env.t < 150


def test_progress_monitor():
    m = ProgressMonitor(stuck_steps=3, progress_min=0.5)
    m.reset(10.0)
    assert [m.update(d) for d in (9.0, 8.9, 8.8, 8.7)] == [False, False, False, True]
    m.reset(10.0)
    assert not any(m.update(d) for d in (9.0, 8.0, 7.0, 6.0, 5.0))
