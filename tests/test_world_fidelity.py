"""The world as the authors simulate it: reward and success agree, the action mask acts,
decisions.csv is consistent in one frame, the EM planner's path prediction, noise settings in the
grid, and baselines that evaluate without training."""

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import methods
from pipeline.agents.baselines import CostUtility, NearestFrontier, RandomFrontier, task_penalty
from pipeline.agents.em import (EMPlanner, corrected, landmark_information, path_samples,
                               predicted_map_gain, propagate_straight)
from pipeline.cache import Pipeline
from pipeline.config import load_config
from pipeline.evaluation import grid, run_task
from pipeline.geometry import body_to_world, inv2
from pipeline.mapping.frontiers import EXPLORATION, RENDEZVOUS, REVISIT, Frontiers, action_mask
from pipeline.mapping.virtual_map import cell_covariance, covariance_intersection, jacobians
from pipeline.sim.episode import TeamEnv
from pipeline.sim.reward import RewardParams, explored, reward
from pipeline.sim.rollout import run_episode
from pipeline.sim.world import generate_map
from pipeline.stages import STAGES
from pipeline.agents.training import net_params, reward_params


# -- reward and success -----------------------------------------------------------------------
RP = RewardParams(r_step=-1, r_end=-100, r_goal=300, r_incre=10, sigma_max=1.0, eta_min=0.85,
                  alpha=-0.05, beta=0.02, delta_sigma_min=0.05)


def test_reward_pays_the_goal_exactly_at_the_threshold():
    assert explored(0.85, 0.85) and not explored(0.85 - 1e-12, 0.85)
    assert reward(RP, 0, 0, 0, 0, 0.5, 0.5, 0.85) == pytest.approx(-1 + 300)
    assert reward(RP, 0, 0, 0, 0, 0.5, 0.5, 0.849) == pytest.approx(-1)


def test_an_episode_ending_exactly_at_eta_min_is_a_success_with_its_goal_reward():
    """Run once to the step limit and note the team's exploration ratio at every check; pick a
    value reached at a check; rerun with eta_min set to it: the episode ends explored at exactly
    that ratio, counts as a success, and every robot's last transition pays r_goal."""
    cfg = load_config("smoke", ["sim.episode.max_steps=80"])
    world = generate_map(cfg.maps, 0)
    rp = reward_params(cfg)
    env = TeamEnv(world, dataclasses.replace(cfg.sim, episode=dataclasses.replace(
        cfg.sim.episode, eta_min=1.0, sigma_max=1e9)))
    seen = []
    check = env._check_end

    def spy():
        check()
        seen.append(env.exploration_ratio())

    env._check_end = spy
    run_episode(env, NearestFrontier(), seed=5, rp=rp)
    rising = [b for a, b in zip(seen, seen[1:]) if b > a]
    target = rising[len(rising) // 2]
    sim = dataclasses.replace(cfg.sim, episode=dataclasses.replace(
        cfg.sim.episode, eta_min=target, sigma_max=1e9))
    env = TeamEnv(world, sim)
    last = {}
    s = run_episode(env, NearestFrontier(), seed=5, rp=dataclasses.replace(rp, eta_min=target,
                                                                              sigma_max=1e9),
                    on_transition=lambda t: last.__setitem__(t.robot, t.reward))
    assert s.why == "explored" and s.eta == target
    assert sorted(last) == list(range(env.n))
    assert all(r > rp.r_goal - 50 for r in last.values()), last


# -- action mask ------------------------------------------------------------------------------
def test_action_mask_forbids_exploration_frontiers_a_teammate_is_heading_to():
    xy = np.array([[10.0, 10.0], [15.0, 10.0], [20.0, 10.0], [10.0, 10.5]])
    kind = np.array([EXPLORATION, EXPLORATION, EXPLORATION, RENDEZVOUS])
    mask = action_mask(xy, kind, {1: np.array([10.0, 11.0]), 2: np.full(2, np.nan)}, 4.0)
    np.testing.assert_array_equal(mask, [False, True, True, True])
    # everything forbidden -> everything allowed (a decision always has a choice)
    only = action_mask(xy[:1], kind[:1], {1: np.array([10.0, 11.0])}, 4.0)
    np.testing.assert_array_equal(only, [True])


def test_no_policy_picks_a_masked_frontier(paper_world, paper_cfg):
    env = TeamEnv(paper_world, paper_cfg.sim)
    env.reset(seed=0)
    o = env.observe(0)
    p = o.pose[:2]
    fr = Frontiers(xy=np.array([p + [3.0, 0.0], p + [9.0, 0.0], p + [0.0, 6.0]]),
                   kind=np.array([EXPLORATION, EXPLORATION, REVISIT]), owner=np.array([0, 1, 0]),
                   cov=np.tile(np.eye(2), (3, 1, 1)), allowed=np.array([False, True, True]))
    obs = dataclasses.replace(o, frontiers=fr)
    assert NearestFrontier().choose(obs) == 1          # not the nearer, masked one
    assert CostUtility().choose(obs) == 1
    rnd = RandomFrontier(0)
    rnd.reset(env.seed)
    assert {rnd.choose(obs) for _ in range(50)} == {1, 2}
    assert EMPlanner(w_task=0, w_distance=0).choose(obs) != 0
    # the graph carries the mask the frontiers computed
    np.testing.assert_array_equal(o.graph.action_mask, o.frontiers.allowed)


def test_the_mask_acts_in_a_real_episode(paper_world, paper_cfg):
    env = TeamEnv(paper_world, paper_cfg.sim)
    ready, _ = env.reset(seed=0)
    masked = 0
    for _ in range(12):
        goals = {}
        for r in ready:
            obs = env.observe(r)
            masked += int((~obs.frontiers.allowed).sum())
            goals[r] = obs.frontiers.xy[NearestFrontier().choose(obs)]
        ready, term, trunc, _ = env.step(goals)
        if term or trunc:
            break
    assert masked > 0


# -- decisions.csv in one frame ---------------------------------------------------------------
def test_nees_from_decisions_csv_is_within_a_chi2_band():
    """The position NEES a user computes from decisions.csv (world-frame error against the
    world-frame covariance) over many decisions has the mean of a chi-square with 2 degrees of
    freedom: within [1, 3.5] (decisions of one episode are correlated, so the band is wider
    than the 99.9 % band of independent draws, which the body-frame columns of old, mean
    ~17, fall far outside)."""
    cfg = load_config("smoke", ["sim.episode.max_steps=150", "evaluate.seeds=2",
                                "evaluate.methods=[nearest,random]", "evaluate.sweeps=[]",
                                "evaluate.map_sets=[]"])
    sets = {"main": [generate_map(cfg.maps, k) for k in range(cfg.maps.count)]}
    rows = [r for t in grid(cfg, sets, None, reward_params(cfg), net_params(cfg))
            for r in run_task(t)[1]]
    d = pd.DataFrame(rows)
    assert len(d) >= 100
    e = d[["ex", "ey"]].to_numpy()
    C = np.stack([np.column_stack([d.cxx, d.cxy]), np.column_stack([d.cxy, d.cyy])], axis=1)
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(C), e)
    assert 1.0 <= nees.mean() <= 3.5, nees.mean()
    # the covariance rotated back to the robot's body frame (with the estimated heading the
    # file carries) gives the body-frame marginal; against it the errors are not consistent
    th = d.theta_est.to_numpy()
    c, s = np.cos(th), np.sin(th)
    R = np.stack([np.column_stack([c, -s]), np.column_stack([s, c])], axis=1)
    body = np.swapaxes(R, 1, 2) @ C @ R
    nees_body = np.einsum("ki,kij,kj->k", e, np.linalg.inv(body), e)
    assert abs(np.log(nees_body.mean() / nees.mean())) > abs(np.log(nees.mean() / 2.0)), \
        (nees.mean(), nees_body.mean())


# -- the EM planner ---------------------------------------------------------------------------
def test_landmark_correction_matches_a_loop_over_poses_and_landmarks():
    rng = np.random.default_rng(0)
    K, L = 4, 6
    A = rng.normal(size=(K, 3, 3))
    P = A @ np.swapaxes(A, 1, 2) * 0.1 + np.eye(3) * 0.01
    poses = np.column_stack([rng.uniform(0, 10, (K, 2)), rng.uniform(-3, 3, K)])
    lms = rng.uniform(0, 10, (L, 2))
    B = rng.normal(size=(L, 2, 2))
    lcov = B @ np.swapaxes(B, 1, 2) * 0.01
    out = corrected(P, *landmark_information(poses, lms, lcov, 6.0, 0.004, 0.001))
    R = np.diag([0.004 ** 2, 0.001 ** 2])
    for k in range(K):
        info = np.linalg.inv(P[k])
        for j in range(L):
            d = np.linalg.norm(lms[j] - poses[k, :2])
            if 0.5 < d <= 6.0:
                hx, hl = jacobians(poses[k], lms[j:j + 1])
                S = R + hl[0] @ lcov[j] @ hl[0].T
                info = info + hx[0].T @ np.linalg.inv(S) @ hx[0]
        np.testing.assert_allclose(out[k], np.linalg.inv(info), rtol=1e-9, atol=1e-12)


def test_em_counts_the_cells_along_the_way(paper_world, paper_cfg):
    """Two goals at the same distance: the path to one crosses never-observed cells, the path to
    the other cells already mapped precisely. Only the cells on the way differ, and the first
    path gains more certainty (a goal-only prediction could not tell them apart)."""
    env = TeamEnv(paper_world, paper_cfg.sim)
    env.reset(seed=0)
    vm = env.knowledge.maps[0]
    start = np.array([40.0, 40.0, 0.0])
    goals = np.array([[40.0, 60.0], [40.0, 20.0]])
    vm.info[:] = vm.prior_info
    for j in range(1, 20):   # cells south of the start: mapped
        vm.info[vm.cells_in_range(np.array([40.0, 40.0 - j]))] = np.eye(2) * 1e4
    for g in goals:          # the surroundings of both goals alike
        vm.info[vm.cells_in_range(g)] = np.eye(2) * 1e4
    xy, valid, along, heading, dist = path_samples(start, goals, 5.0)
    P = np.tile(np.diag([0.01, 0.01, 1e-4]), (2, xy.shape[1], 1, 1))
    gain = predicted_map_gain(vm, xy, valid, heading, P, 0.004, 0.001)
    assert gain[0] < gain[1] - 10.0, gain
    assert (dist == 20.0).all() and valid.sum(axis=1).tolist() == [4, 4]


def _em_reference(em: EMPlanner, obs) -> np.ndarray:
    """EM's utilities one virtual pose at a time: each pose corrected by its landmarks after its
    propagation, each pose's cells looked up alone and folded in path order."""
    fr, pose = obs.frontiers, obs.pose
    xy, valid, along, heading, dist = path_samples(pose, fr.xy, em.path_step)
    K, S = valid.shape
    q = obs.noise.odometry_sigmas(obs.step_length)
    sig_b, sig_r = obs.noise.bearing_range_sigmas()
    R = np.diag([sig_b ** 2, sig_r ** 2])
    P = np.broadcast_to(body_to_world(obs.pose_cov, pose[2]), (K, 3, 3)).copy()
    covs, done = np.zeros((K, S, 3, 3)), np.zeros(K)
    lm, lm_cov = obs.landmark_xy, obs.landmark_cov
    L = len(lm)
    for j in range(S):
        n = np.where(valid[:, j], np.ceil((along[:, j] - done) / obs.step_length), 0.0)
        P = propagate_straight(P, heading, n, q[0], q[2], q[1])
        poses = np.column_stack([xy[:, j], heading])
        seen = (np.linalg.norm(lm[None] - poses[:, None, :2], axis=-1) <= obs.sensor_range) & \
            (np.linalg.norm(lm[None] - poses[:, None, :2], axis=-1) > 0.5) if L else None
        if L and seen.any():
            hx, hl = jacobians(np.repeat(poses, L, axis=0), np.tile(lm, (K, 1)))
            Sm = R + hl @ np.tile(lm_cov, (K, 1, 1)) @ np.swapaxes(hl, 1, 2)
            gain = (np.swapaxes(hx, 1, 2) @ inv2(Sm) @ hx).reshape(K, L, 3, 3)
            info = np.linalg.inv(P) + np.einsum("kl,klij->kij", seen.astype(float), gain)
            out = np.where(seen.any(axis=1)[:, None, None], np.linalg.inv(info), P)
            P = np.where(valid[:, j, None, None], out, P)
        covs[:, j] = P
        done = np.where(valid[:, j], along[:, j], done)
    vm = obs.virtual_map
    cells = [[vm.cells_in_range(xy[k, j]) if valid[k, j] else np.empty(0, int)
              for j in range(S)] for k in range(K)]
    union = [np.unique(np.concatenate(c)) for c in cells]
    offset = np.cumsum([0] + [len(u) for u in union])
    local = vm.info[np.concatenate(union)]
    before = local.copy()
    for j in range(S):
        for k in range(K):
            c = cells[k][j]
            if len(c):
                pos = offset[k] + np.searchsorted(union[k], c)
                o = inv2(cell_covariance(np.column_stack([xy[np.full(len(c), k), j],
                                                          np.full(len(c), heading[k])]),
                                         covs[np.full(len(c), k), j], vm.centres[c],
                                         sig_b, sig_r))
                local[pos] = covariance_intersection(local[pos], o)
    tr = np.einsum("kii->k", inv2(local)) - np.einsum("kii->k", inv2(before))
    u_map = np.array([tr[offset[k]:offset[k + 1]].sum() for k in range(K)])
    u_task = task_penalty(fr.xy, obs.teammate_goals, em.radius)
    return u_map + em.w_t * max(1.0 - obs.eta, 0.0) * u_task + em.w_d * obs.eta * dist


def test_em_utilities_are_the_one_pose_at_a_time_computation_bit_for_bit(paper_world,
                                                                           paper_cfg):
    """EM computes every virtual pose's landmark information and cells at once: the same
    utilities, bit for bit, as one pose at a time, at every decision of a real episode's start
    (paths near the map's edge, landmarks in and out of range)."""
    env = TeamEnv(paper_world, paper_cfg.sim)
    ready, _ = env.reset(seed=3)
    em = methods.build("em", params=methods.planner_params("em", paper_cfg.planners))
    checked = with_landmarks = 0
    for _ in range(15):
        goals = {}
        for r in ready:
            obs = env.observe(r)
            np.testing.assert_array_equal(em.utilities(obs), _em_reference(em, obs))
            checked += 1
            with_landmarks += len(obs.landmark_xy) > 0
            goals[r] = obs.frontiers.xy[em.choose(obs)]
        ready, term, trunc, _ = env.step(goals)
        if term or trunc:
            break
    assert checked >= 12 and with_landmarks >= 8, (checked, with_landmarks)


def test_planner_constants_come_from_the_config():
    cfg = load_config("paper", ["planners.em.w_task=7", "planners.cost_utility.w_task=3"])
    em = methods.build("em", params=methods.planner_params("em", cfg.planners))
    cu = methods.build("cost_utility",
                       params=methods.planner_params("cost_utility", cfg.planners))
    assert (em.w_t, em.w_d, em.path_step) == (7.0, 10.0, 5.0) and cu.w_t == 3.0
    assert methods.planner_params("nearest", cfg.planners) == {}


# -- the grid ---------------------------------------------------------------------------------
def test_noise_settings_enter_the_grid_paired():
    cfg = load_config("paper_sweeps")
    sets = {"main": [generate_map(cfg.maps, 0)], "small": [], "large": []}
    tasks = grid(cfg, sets, {0: b"", 1: b""}, reward_params(cfg), net_params(cfg))
    harsh = sorted((t for t in tasks if t.noise_name == "harsh"),
                   key=lambda t: t.method != "nearest")
    paper = [t for t in tasks if t.noise_name == "paper" and t.method == "nearest"
             and t.team_size == 3 and t.comm.name == "perfect"]
    assert {t.method for t in harsh} == {"learned", "nearest", "em"}
    # the base cell runs the learned method once per training seed on the same episode;
    # paper_sweeps' noise sweep the first training seed's policy
    base = [t for t in tasks if t.noise_name == "paper" and t.method == "learned"
            and t.team_size == 3 and t.comm.name == "perfect" and t.map_set == "main"
            and t.seed_index == 0]
    assert sorted(t.train_seed for t in base) == [0, 1]
    assert len({t.episode_seed for t in base}) == 1
    assert sorted(t.train_seed for t in harsh if t.method == "learned") == [0]
    assert harsh[0].episode_seed == paper[0].episode_seed
    assert harsh[0].episode_id.endswith("|harsh") and len({t.episode_id for t in tasks}) == \
        len(tasks)
    from pipeline.evaluation import sim_for
    sim = sim_for(harsh[0])
    assert (sim.noise.per_bound, sim.noise.clip, sim.noise.translation) == \
        (1.0, False, "isotropic")
    assert sim_for(paper[0]).noise == cfg.sim.noise


def test_baselines_alone_need_no_training(tmp_path):
    pipe = Pipeline(STAGES, root=Path(tmp_path))
    base = load_config("paper", ["evaluate.methods=[nearest,em]", "evaluate.sweeps=[]",
                                 "evaluate.map_sets=[]"])
    def reads(stage, cfg):
        return {k.split(":")[0] for k in pipe.input_keys(stage, cfg)} | \
            set(pipe.upstream(stage, cfg))
    for stage in ("evaluate", "tables", "figures"):
        assert not {"train", "select"} & reads(stage, base), stage
    full = load_config("paper")
    assert "select" in reads("evaluate", full) and {"train", "select"} <= reads("figures", full)
