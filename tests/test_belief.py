"""A ground truth drawn from the team's belief (`pipeline.belief`), checked against gtsam's own
marginals, and the lookahead planner's rollouts that start from it."""

import gtsam
import numpy as np
import pandas as pd
import pytest

from pipeline.belief import posterior_information, resample_truth, tangent_draws
from pipeline.evaluation import sim_for
from pipeline.headroom import LookaheadParams, Scripted, lookahead_episode
from pipeline.lookahead_choices import committed_script
from pipeline.mapping.slam import landmark_key, pose_key
from pipeline.sim.episode import TeamEnv
from pipeline.sim.rollout import run_episode


def _env_at(task, decision: int) -> TeamEnv:
    """`task`'s nearest-frontier episode stopped at `decision` (the env in that state)."""
    env = TeamEnv(task.world, sim_for(task))
    state = {}

    class Stop(Exception):
        pass

    def hook(env_, _obs, _a, k):
        if k == decision:
            state["env"] = env_
            raise Stop

    with pytest.raises(Stop):
        run_episode(env, Scripted({}), seed=task.episode_seed, rp=task.reward, on_decision=hook)
    return state["env"]


@pytest.fixture(scope="module")
def env_mid(smoke_tasks):
    return _env_at(smoke_tasks[0], 6)


def test_information_inverse_is_gtsams_joint_marginal_covariance(env_mid):
    slam = env_mid.knowledge.slam
    info, keys, dims = posterior_information(slam)
    assert info.shape == (sum(dims), sum(dims)) and len(slam.landmarks) > 0
    cov = np.linalg.inv(info)
    starts = np.concatenate([[0], np.cumsum(dims)])
    marginals = slam.marginals()
    last = [pose_key(r, slam.n_poses[r] - 1) for r in range(slam.n)]
    some_lm = landmark_key(sorted(slam.landmarks)[-1])
    for key in last + [some_lm]:
        i = keys.index(key)
        block = cov[starts[i]:starts[i + 1], starts[i]:starts[i + 1]]
        np.testing.assert_allclose(block, marginals.marginalCovariance(key), rtol=1e-6,
                                   atol=1e-12)
    # a cross-covariance between two robots' newest poses, from gtsam's joint marginal
    a, b = keys.index(last[0]), keys.index(last[1])
    joint = marginals.jointMarginalCovariance(gtsam.KeyVector([last[0], last[1]]))
    np.testing.assert_allclose(cov[starts[a]:starts[a + 1], starts[b]:starts[b + 1]],
                               joint.at(last[0], last[1]), rtol=1e-6, atol=1e-12)


def test_tangent_draws_have_the_posterior_covariance(env_mid):
    info, _, _ = posterior_information(env_mid.knowledge.slam)
    xi = tangent_draws(info, np.random.default_rng(0), 40_000)
    cov = np.linalg.inv(info)
    sd = np.sqrt(np.diag(cov))
    emp = np.cov(xi.T)
    # 40 000 draws: a correlation's standard error is ~0.005, a variance's relative one ~0.007
    np.testing.assert_allclose(np.diag(emp) / np.diag(cov), 1.0, atol=0.05)
    np.testing.assert_allclose(emp / np.outer(sd, sd), cov / np.outer(sd, sd), atol=0.03)
    np.testing.assert_allclose(xi.mean(axis=0) / sd, 0.0, atol=0.03)


def test_resample_truth_moves_the_truth_not_the_estimate(smoke_tasks):
    task = smoke_tasks[0]
    env = _env_at(task, 6)
    tw, slam = env.true_world, env.knowledge.slam
    before_truth, before_lm = tw.truth.copy(), tw.world.landmarks.copy()
    before_est = [p.copy() for p in slam.estimate()[0]]
    resample_truth(env, np.random.default_rng(1))
    t = tw.t
    assert not np.allclose(tw.truth[:, :t + 1], before_truth[:, :t + 1])
    np.testing.assert_array_equal(tw.truth[:, t + 1:], before_truth[:, t + 1:])
    seen = sorted(slam.landmarks)
    unseen = np.setdiff1d(np.arange(len(before_lm)), seen)
    assert len(unseen) and not np.allclose(tw.world.landmarks[seen], before_lm[seen])
    np.testing.assert_array_equal(tw.world.landmarks[unseen], before_lm[unseen])
    after, _ = slam.estimate()
    for a, b in zip(after, before_est):
        np.testing.assert_array_equal(a, b)
    # the errors the episode measures are now those of the drawn truth
    np.testing.assert_allclose(env.last_errors["current_error"][:, :2],
                               np.array([p[-1, :2] for p in after]) - tw.truth[:, t, :2],
                               atol=1e-12)
    # the same generator gives the same truth
    again = _env_at(task, 6)
    resample_truth(again, np.random.default_rng(1))
    np.testing.assert_array_equal(again.true_world.truth, tw.truth)


def test_drawn_errors_are_as_large_as_the_covariances_say(smoke_tasks):
    env = _env_at(smoke_tasks[0], 6)
    cov = env.knowledge.slam.current_cov
    sq = []
    for m in range(300):
        resample_truth(env, np.random.default_rng(m))
        sq.append(np.sum(env.last_errors["current_error"][:, :2] ** 2, axis=1))
    # E|e|^2 = trace of the position covariance; 300 draws of a 2-d chi-square: ~6 % error
    ratio = np.mean(sq, axis=0) / (cov[:, 0, 0] + cov[:, 1, 1])
    assert np.all(np.abs(ratio - 1.0) < 0.2), ratio


def test_belief_lookahead_commits_and_replays_on_the_episodes_own_truth(smoke_tasks):
    t = smoke_tasks[2]
    base = dict(start=3, every=7, candidates=3, draws=2, score="rmse_pose")
    belief = pd.DataFrame(lookahead_episode(t, LookaheadParams(**base, state="belief")))
    truth = pd.DataFrame(lookahead_episode(t, LookaheadParams(**base)))
    ro_b, ro_t = (r[r["kind"] == "rollout"] for r in (belief, truth))
    first = ro_b["decision"].min()
    assert first == ro_t["decision"].min() and len(ro_b[ro_b["decision"] == first]) > 0
    # the same state and future noise, another truth: other outcomes
    b0 = ro_b[ro_b["decision"] == first].set_index(["candidate", "draw"])["rmse_pose"]
    t0 = ro_t[ro_t["decision"] == first].set_index(["candidate", "draw"])["rmse_pose"]
    assert not np.allclose(b0.sort_index(), t0.sort_index())
    # the committed episode meets the episode's own truth and noise
    script = committed_script(ro_b, "rmse_pose")
    replay = run_episode(TeamEnv(t.world, sim_for(t)), Scripted(script), seed=t.episode_seed,
                         rp=t.reward)
    la = belief[belief["kind"] == "lookahead"].iloc[0]
    assert la["rmse_pose"] == replay.rmse_pose and la["steps"] == replay.steps
    with pytest.raises(ValueError, match="state"):
        lookahead_episode(t, LookaheadParams(**base, state="oracle"))
