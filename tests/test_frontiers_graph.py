"""Frontier and exploration-graph invariants, the exploration ratio along an episode, the plot."""

import dataclasses

import numpy as np
import pytest

from pipeline.agents.baselines import nearest_exploration
from pipeline.analysis.plots import virtual_map_figure
from pipeline.mapping.frontiers import EXPLORATION, RENDEZVOUS, REVISIT, find_frontiers
from pipeline.mapping.graph import (EDGE_EXPLORE, EDGE_POSE_LANDMARK, EDGE_POSE_POSE,
                                    EDGE_RENDEZVOUS, EDGE_REVISIT, TYPE_CURRENT, TYPE_FRONTIER,
                                    TYPE_OTHER)
from pipeline.sim.episode import TeamEnv
from tests.conftest import sim_with


@pytest.fixture(scope="module")
def nf_run(paper_world, paper_cfg):
    """A full 3-robot nearest-frontier episode on paper map 0, every observation kept."""
    env = TeamEnv(paper_world, paper_cfg.sim)
    ready, _ = env.reset(seed=0)
    observations, etas = [], [env.exploration_ratio()]
    while True:
        goals = {}
        for r in ready:
            obs = env.observe(r)
            observations.append(obs)
            goals[r] = obs.frontiers.xy[nearest_exploration(obs.frontiers, obs.pose)]
        ready, term, trunc, info = env.step(goals)
        etas.append(env.exploration_ratio())
        if term or trunc:
            return env, observations, etas


def test_episode_ends_by_a_limit(nf_run, paper_cfg):
    env, obs, etas = nf_run
    ep = paper_cfg.sim.episode
    if env.why == "explored":
        assert etas[-1] >= ep.eta_min
    elif env.why == "sigma_max":
        assert env.last_errors["sigma"].max() > ep.sigma_max
    else:
        assert env.why == "max_steps" and env.t == ep.max_steps, (env.why, env.t)
    assert len(obs) > 10


def test_eta_monotone_non_decreasing(nf_run):
    _, _, etas = nf_run
    assert np.all(np.diff(etas) >= 0) and etas[-1] > etas[0] > 0


def test_frontier_invariants(nf_run, paper_world, paper_cfg):
    env, observations, _ = nf_run
    band, f = paper_world.boundary_band, paper_cfg.sim.frontiers
    seen_kinds = set()
    for obs in observations:
        fr = obs.frontiers
        assert len(fr) >= 1
        assert set(np.unique(fr.kind)) <= {EXPLORATION, REVISIT, RENDEZVOUS}
        seen_kinds |= set(np.unique(fr.kind).tolist())
        assert np.all((fr.xy >= band) & (fr.xy <= paper_world.size - band))
        # clear of the obstacles as estimated when the robot decided
        if len(obs.landmark_xy):
            d = np.linalg.norm(fr.xy[:, None] - obs.landmark_xy[None], axis=-1).min(axis=1)
            assert np.all(d >= paper_world.landmark_radius + f.clearance - 1e-9)
        assert np.all(np.linalg.norm(fr.xy - obs.pose[:2], axis=1) >= f.min_distance - 1e-9)
        assert (fr.kind == EXPLORATION).sum() <= f.max_exploration
        assert (fr.kind == REVISIT).sum() <= f.max_revisit
        assert fr.cov.shape == (len(fr), 2, 2) and np.all(np.linalg.eigvalsh(fr.cov) > 0)
    assert {EXPLORATION, REVISIT, RENDEZVOUS} <= seen_kinds


def test_graph_invariants(nf_run):
    _, observations, _ = nf_run
    for obs in observations:
        g = obs.graph
        x = g.x
        assert np.isfinite(x).all()
        assert x[0, 2] == TYPE_CURRENT and (x[:, 2] == TYPE_CURRENT).sum() == 1
        fm = g.frontier_mask
        assert np.all(x[fm, 2] == TYPE_FRONTIER) and np.all(x[~fm, 2] != TYPE_FRONTIER)
        assert set(np.unique(x[:, 2])) <= {TYPE_CURRENT, TYPE_FRONTIER, TYPE_OTHER}
        assert fm.sum() == len(obs.frontiers) == len(g.action_mask) == len(g.frontier_kind)
        # the landmark rows: the known landmarks' estimates, between the poses and the frontiers
        lm = np.flatnonzero(g.landmark_mask)
        assert len(lm) == len(obs.landmark_xy) and not (g.landmark_mask & fm).any()
        if len(lm):
            assert lm.tolist() == list(range(lm[0], lm[0] + len(lm))) and lm[-1] + 1 == fm.argmax()
            np.testing.assert_allclose(g.pos[lm], obs.landmark_xy, atol=1e-4)
        np.testing.assert_allclose(g.pos[fm], obs.frontiers.xy, atol=1e-4)
        # features: distance to the current pose, covariance trace > 0
        np.testing.assert_allclose(x[:, 0], np.linalg.norm(g.pos - g.pos[0],
                                                           axis=1), atol=1e-3)
        assert np.all(x[:, 1] > 0)
        # edges: weights are the distances between their ends, both directions present
        s, d = g.edge_index
        w = np.linalg.norm(g.pos[s] - g.pos[d], axis=1)
        np.testing.assert_allclose(g.edge_weight, w, rtol=1e-4, atol=1e-4)
        pairs = set(zip(s.tolist(), d.tolist()))
        assert all((b, a) in pairs for a, b in pairs)
        et = g.edge_type
        ft = {EDGE_EXPLORE: EXPLORATION, EDGE_REVISIT: REVISIT, EDGE_RENDEZVOUS: RENDEZVOUS}
        kinds = obs.frontiers.kind
        fr_rows = np.flatnonzero(fm)
        for t, kind in ft.items():
            # every frontier of this kind has exactly one edge of this type (two directions)
            sel = (et == t) & fm[s]
            assert sorted(s[sel].tolist()) == sorted(fr_rows[kinds == kind].tolist())
        # exploration and rendezvous frontiers hang on the current pose; revisits on landmarks
        assert np.all(d[(et == EDGE_EXPLORE) & fm[s]] == 0)
        assert np.all(d[(et == EDGE_RENDEZVOUS) & fm[s]] == 0)
        assert np.all(x[d[(et == EDGE_REVISIT) & fm[s]], 2] == TYPE_OTHER)
        assert np.all(~fm[s[(et == EDGE_POSE_POSE) | (et == EDGE_POSE_LANDMARK)]])


def test_graph_grows_with_history(nf_run):
    _, observations, _ = nf_run
    n0, n1 = observations[0].graph.num_nodes, observations[-1].graph.num_nodes
    assert n1 > n0


def test_decentralised_maps_differ_and_centralised_coincide(paper_world, paper_cfg):
    import dataclasses
    env = TeamEnv(paper_world, paper_cfg.sim)
    assert all(m is env.knowledge.team_map for m in (env.reset(seed=0) and env.knowledge.maps))
    sim = sim_with(paper_cfg.sim, max_steps=60, sigma_max=1e9)
    sim = dataclasses.replace(sim, comms=dataclasses.replace(sim.comms, drop=1.0))
    env = TeamEnv(paper_world, sim)
    ready, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    while True:
        ready, term, trunc, _ = env.step({r: rng.uniform(8, 72, 2) for r in ready})
        if term or trunc:
            break
    own = [m.explored() for m in env.knowledge.maps]
    assert not np.array_equal(own[0], own[1])
    team = env.knowledge.team_map.explored()
    assert np.array_equal(team, np.logical_or.reduce(own))
    obs = env.observe(0)
    assert not (obs.frontiers.kind == RENDEZVOUS).any()


def test_plot_function_draws_the_episode(nf_run):
    env, observations, _ = nf_run
    poses, lms = env.knowledge.slam.estimate()
    last = observations[-1]
    fig = virtual_map_figure(env.knowledge.maps[last.robot], np.array(list(lms.values())),
                             [p[:, :2] for p in poses], last.pose, last.frontiers.xy[0])
    ax = fig.axes[0]
    assert len(ax.collections) >= 1 and len(ax.lines) >= 3 + 3
    fig.canvas.draw()


def expected_revisits(robot, lms, ids, p, size):
    """The revisiting frontiers (xy (k, 2), landmark ids) by their definition, point by point:
    for the known landmarks at least revisit_min_distance from the robot, in order of distance,
    the first of the 8 directions (facing the robot, then +-45, +-90, +-135, 180 degrees) whose
    point revisit_distance away is inside the band, clear of every known landmark and not too
    near the robot; landmarks with no such point are skipped, and at most max_revisit taken."""
    turns = np.deg2rad([0, 45, -45, 90, -90, 135, -135, 180])
    want_xy, want_id = [], []
    for k in np.argsort(np.hypot(*(lms - robot).T), kind="stable"):
        if len(want_id) == p.max_revisit:
            break
        if np.hypot(*(lms[k] - robot)) < p.revisit_min_distance:
            continue
        facing = np.arctan2(robot[1] - lms[k, 1], robot[0] - lms[k, 0])
        for turn in turns:
            q = lms[k] + p.revisit_distance * np.array([np.cos(facing + turn),
                                                        np.sin(facing + turn)])
            if (np.all((q >= p.boundary_band) & (q <= size - p.boundary_band))
                    and np.hypot(*(lms - q).T).min() >= p.landmark_radius + p.clearance
                    and np.hypot(*(q - robot)) >= p.min_distance):
                want_xy.append(q)
                want_id.append(int(ids[k]))
                break
    return np.reshape(want_xy, (-1, 2)), want_id


def test_revisit_frontiers_are_the_first_free_direction_of_the_nearest_landmarks(nf_run):
    """Each decision's revisiting frontiers are `expected_revisits` under the paper config's
    rule: only the landmarks beyond the sonar range (revisit_min_distance 7.5 m)."""
    env, observations, _ = nf_run
    p = env.knowledge.frontier_params
    assert p.revisit_min_distance == 7.5
    checked = 0
    for obs in observations:
        want_xy, want_id = expected_revisits(obs.pose[:2], obs.landmark_xy, obs.landmark_ids, p,
                                             env.world.size)
        got = obs.frontiers.kind == REVISIT
        np.testing.assert_array_equal(obs.frontiers.owner[got], want_id)
        np.testing.assert_allclose(obs.frontiers.xy[got], want_xy, rtol=0, atol=1e-9)
        d = np.hypot(*(obs.landmark_xy[np.searchsorted(obs.landmark_ids,
                                                       obs.frontiers.owner[got])]
                       - obs.pose[:2]).T)
        assert np.all(d >= 7.5)
        checked += int(got.sum())
    assert checked > 50


def test_revisit_frontiers_at_revisit_min_distance_0_are_every_landmarks(nf_run):
    """With revisit_min_distance 0 (paper_all_landmarks), the same decisions' robot poses and
    known landmarks give `expected_revisits` of every known landmark, and the landmarks the
    paper config's rule skips are ones these decisions would have had (the rule bites)."""
    env, observations, _ = nf_run
    p = dataclasses.replace(env.knowledge.frontier_params, revisit_min_distance=0.0)
    vm, goals = env.knowledge.maps[0], {}
    checked = dropped = 0
    for obs in observations:
        fr = find_frontiers(vm, obs.pose, obs.landmark_ids, obs.landmark_xy, goals, p)
        want_xy, want_id = expected_revisits(obs.pose[:2], obs.landmark_xy, obs.landmark_ids, p,
                                             env.world.size)
        got = fr.kind == REVISIT
        np.testing.assert_array_equal(fr.owner[got], want_id)
        np.testing.assert_allclose(fr.xy[got], want_xy, rtol=0, atol=1e-9)
        ruled = obs.frontiers.owner[obs.frontiers.kind == REVISIT]
        dropped += len(set(fr.owner[got].tolist()) - set(ruled.tolist()))
        checked += int(got.sum())
    assert checked > 50 and dropped > 20


def test_pose_landmark_edges_link_each_known_observation_to_its_nearest_kept_row():
    """Random observation logs, known poses, kept rows (a lone row included) and known
    landmarks: each observation of a known landmark by a known pose is linked to its nearest
    kept row (the earlier one on a tie), once per (trajectory, row, landmark), in that order."""
    from pipeline.sim.knowledge import LocalMap, TeamKnowledge
    rng = np.random.default_rng(7)

    def brute_force(kn, local, traj_idx, rows_of, lm_ids):
        return sorted({(t_i, int(np.argmin(np.abs(rows_of[s] - p))),
                        int(np.searchsorted(lm_ids, j)))
                       for t_i, s in enumerate(traj_idx) for p, j in zip(*kn.lm_obs[s])
                       if p < local.n_poses[s] and local.landmarks[j]})

    for trial in range(200):
        n, L = 3, int(rng.integers(1, 12))
        kn = object.__new__(TeamKnowledge)   # the method reads the observation logs only
        kn.lm_obs = [(rng.integers(0, 60, size=m), rng.integers(0, L, size=m))
                     for m in rng.integers(0, 40, size=n)]
        n_poses = rng.integers(0, 60, size=n)
        rows_of = [np.unique(rng.choice(int(k), size=int(rng.integers(1, 6)))) if k
                   else np.empty(0, int) for k in n_poses]
        traj_idx = [s for s in range(n) if len(rows_of[s])]
        known = rng.random(L) < 0.7
        lm_ids = np.flatnonzero(known)
        local = LocalMap(n_poses=n_poses, landmarks=known)
        for _ in range(2):   # and again once every log has grown by an observation
            got = kn._pose_landmark_edges(local, traj_idx, rows_of, lm_ids)
            want = brute_force(kn, local, traj_idx, rows_of, lm_ids)
            assert [tuple(e) for e in got.tolist()] == want, trial
            kn.lm_obs = [(np.r_[pidx, rng.integers(0, 60)], np.r_[lid, rng.integers(0, L)])
                         for pidx, lid in kn.lm_obs]
