"""The Q-network, masked argmax, TD targets, learning a known task, resume, determinism."""

import dataclasses
import warnings

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch_geometric.data import Batch, Data
from torch_geometric.nn.conv.gcn_conv import gcn_norm

from pipeline.agents.gcn_dqn import (DQN, DQNParams, NetParams, QNetwork, Transition,
                                     edge_weights, greedy_action, greedy_actions,
                                     landmark_features, masked_frontier_q, prepare, td_targets)
from pipeline.config import load_config
from pipeline.mapping.graph import ExplorationGraph
from pipeline.sim.reward import RewardParams, reward
from tests.conftest import QUICK_TRAINING, quick_training

NET = NetParams(hidden=16, layers=2, dist_scale=10.0, trace_scale=0.1, edge_scale=5.0)


def _raw_graph(n_other: int, n_frontier: int, rng, mask=None,
               good: int | None = None) -> ExplorationGraph:
    """A star graph: current pose (row 0), other vertices, frontiers. With `good`, the good
    frontier has a distinctive feature (a small trace) the network can key on."""
    N = 1 + n_other + n_frontier
    x = np.zeros((N, 3), np.float32)
    x[:, 0] = rng.uniform(1, 10, N)
    x[0, 0] = 0
    x[:, 1] = rng.uniform(0.5, 1.0, N)
    x[:, 2] = 3
    x[0, 2] = 1
    x[1 + n_other:, 2] = 2
    if good is not None:
        x[1 + n_other + good, 1] = 0.01
    src = np.arange(1, N)
    ei = np.stack([np.r_[src, np.zeros(N - 1, int)], np.r_[np.zeros(N - 1, int), src]])
    fm = np.zeros(N, bool)
    fm[1 + n_other:] = True
    am = np.ones(n_frontier, bool) if mask is None else np.asarray(mask)
    pos = np.zeros((N, 2))
    pos[:, 0] = x[:, 0]
    return ExplorationGraph(x=x, edge_index=ei, edge_weight=np.r_[x[1:, 0], x[1:, 0]],
                            edge_type=np.zeros(ei.shape[1], np.int64), pos=pos, frontier_mask=fm,
                            landmark_mask=np.zeros(N, bool), action_mask=am,
                            frontier_kind=np.zeros(n_frontier, np.int64))


def _dense_adjacency(raw: ExplorationGraph) -> tuple[np.ndarray, np.ndarray]:
    """Computed from the edge list alone: D^-1/2 (A + 2I) D^-1/2 with A_ij = 1 / (1 + d_ij /
    edge_scale) on the graph's edges, and each entry's edge type (5 on the diagonal, the
    self-loops; -1 where there is no edge)."""
    n = raw.num_nodes
    A = np.zeros((n, n))
    types = np.full((n, n), -1)
    for (i, j), d, t in zip(raw.edge_index.T.tolist(), raw.edge_weight.tolist(),
                            raw.edge_type.tolist()):
        A[i, j] = 1.0 / (1.0 + d / NET.edge_scale)
        types[i, j] = t
    A += 2 * np.eye(n)
    types[np.arange(n), np.arange(n)] = 5
    dinv = 1 / np.sqrt(A.sum(1))
    return dinv[:, None] * A * dinv[None, :], types


def normalise_features(x: torch.Tensor, dist_scale: float, trace_scale: float,
                       frontier_mask: torch.Tensor, frontier_kind: torch.Tensor) -> torch.Tensor:
    """The vertex features in torch, as `prepare` computed them before it wrote them in numpy:
    (dist / dist_scale, log(1 + trace / trace_scale), one-hot type), then a one-hot of the
    frontier kind (zeros for non-frontier vertices)."""
    onehot = F.one_hot(x[:, 2].long() - 1, 3).to(x.dtype)
    kind = torch.zeros(len(x), 3, dtype=x.dtype)
    if len(frontier_kind):
        kind[frontier_mask] = F.one_hot(frontier_kind, 3).to(x.dtype)
    return torch.cat([x[:, :1] / dist_scale, torch.log1p(x[:, 1:2] / trace_scale), onehot,
                      kind], 1)


def _pyg_view(raw: ExplorationGraph, net: NetParams) -> tuple[torch.Tensor, torch.Tensor]:
    """`prepare`'s features and adjacency as torch and PyG compute them: `normalise_features`
    (+ the clock), PyG's `gcn_norm` (improved self-loops), torch's COO coalesce and CSR, with
    32-bit indices; the adjacency as the CSR matrix."""
    x = normalise_features(torch.as_tensor(raw.x, dtype=torch.float32), net.dist_scale,
                           net.trace_scale, torch.as_tensor(raw.frontier_mask),
                           torch.as_tensor(raw.frontier_kind, dtype=torch.int64))
    if net.features == "clock":
        x = torch.cat([x, torch.as_tensor(raw.progress, dtype=torch.float32).expand(len(x), 2)],
                      1)
    n = raw.num_nodes
    w = edge_weights(torch.as_tensor(raw.edge_weight, dtype=torch.float32), net.edge_scale)
    ei, w = gcn_norm(torch.as_tensor(raw.edge_index, dtype=torch.int64), w, n, improved=True,
                     add_self_loops=True)
    with warnings.catch_warnings():   # torch flags its CSR layout as beta
        warnings.simplefilter("ignore", UserWarning)
        a = torch.sparse_coo_tensor(ei.flip(0), w, (n, n)).coalesce().to_sparse_csr()
        return x, torch.sparse_csr_tensor(a.crow_indices().int(), a.col_indices().int(),
                                          a.values(), (n, n))


def _assert_prepared_as_pyg(raw: ExplorationGraph, net: NetParams) -> None:
    x, adj = _pyg_view(raw, net)
    g = prepare(raw, net)
    assert g.x.dtype == torch.float32 and torch.equal(g.x, x)
    for got, want in [(g.adj_t.crow_indices(), adj.crow_indices()),
                      (g.adj_t.col_indices(), adj.col_indices()), (g.adj_t.values(), adj.values()),
                      (g.crow, adj.crow_indices()), (g.col, adj.col_indices()),
                      (g.val, adj.values())]:
        assert got.dtype == want.dtype and torch.equal(got, want)


def test_prepare_gives_torch_and_pygs_values_bit_for_bit(paper_world, paper_cfg):
    """`prepare`'s numpy features and normalised adjacency equal, bit for bit, those of the torch
    feature arithmetic and PyG's `gcn_norm` + torch's COO-to-CSR conversion (what it called
    before, so a policy's decisions and training are unchanged): on the exploration graphs of a
    paper-map episode (every robot's decisions, the clock features), on random graphs with
    distances of every scale, and on graphs with a repeated edge or a self-loop (PyG's path)."""
    from pipeline.agents.baselines import NearestFrontier
    from pipeline.agents.training import net_params
    from pipeline.sim.episode import TeamEnv
    from tests.conftest import sim_with
    net = net_params(paper_cfg)
    assert net.features == "clock"
    env = TeamEnv(paper_world, sim_with(paper_cfg.sim, max_steps=120))
    ready, _ = env.reset(seed=3)
    nf, seen = NearestFrontier(), 0
    while True:
        goals = {}
        for r in ready:
            obs = env.observe(r)
            _assert_prepared_as_pyg(obs.graph, net)
            seen += 1
            goals[r] = obs.frontiers.xy[nf.choose(obs)]
        ready, term, trunc, _ = env.step(goals)
        if term or trunc:
            break
    assert seen >= 10
    rng = np.random.default_rng(21)
    for trial in range(60):
        raw = _raw_graph(int(rng.integers(0, 30)), int(rng.integers(1, 12)), rng)
        raw.edge_weight[:] = rng.uniform(0, 10 ** rng.uniform(-2, 3), raw.edge_weight.shape)
        raw.x[:, 1] = rng.uniform(0, 10 ** rng.uniform(-3, 2), len(raw.x))
        _assert_prepared_as_pyg(raw, NET)
    raw = _raw_graph(2, 2, rng)
    repeated = dataclasses.replace(raw, edge_index=np.c_[raw.edge_index, [[1], [0]]],
                                   edge_weight=np.r_[raw.edge_weight, 3.0])
    looped = dataclasses.replace(raw, edge_index=np.c_[raw.edge_index, [[2], [2]]],
                                 edge_weight=np.r_[raw.edge_weight, 1.0])
    for g in (repeated, looped):
        _assert_prepared_as_pyg(g, NET)


def _graph(*args, **kw) -> Data:
    """The network's view (`prepare`) of a star graph."""
    return prepare(_raw_graph(*args, **kw), NET)


def test_prepared_adjacency_is_the_symmetric_normalised_weighted_adjacency():
    """Against a dense computation: A_ij = 1 / (1 + d_ij / edge_scale) on the graph's edges,
    self-loops of weight 2, D^-1/2 (A + 2I) D^-1/2; features as normalise_features gives them."""
    rng = np.random.default_rng(7)
    raw = _raw_graph(3, 4, rng)
    expected, _ = _dense_adjacency(raw)
    g = prepare(raw, NET)
    np.testing.assert_allclose(g.adj_t.to_dense().numpy(), expected, rtol=1e-6)
    np.testing.assert_allclose(g.x.numpy(), normalise_features(
        torch.tensor(raw.x), NET.dist_scale, NET.trace_scale, torch.tensor(raw.frontier_mask),
        torch.tensor(raw.frontier_kind)).numpy())
    assert torch.equal(g.frontier_mask, torch.tensor(raw.frontier_mask))
    assert torch.equal(edge_weights(torch.tensor([0.0, 5.0]), 5.0), torch.tensor([1.0, 0.5]))


def test_landmark_features_count_and_nearness_against_a_loop():
    """`landmark_features`: per vertex, log(1 + landmarks within the radius, boundary included)
    and 1 / (1 + nearest landmark distance / scale), computed pair by pair; zeros with none."""
    rng = np.random.default_rng(11)
    pos = rng.uniform(0, 20, (9, 2))
    mask = np.zeros(9, bool)
    mask[[2, 5, 6]] = True
    pos[0] = pos[2] + [3.0, 4.0]   # exactly at the radius (5 m) of landmark 2
    got = landmark_features(pos, mask, 5.0, 2.0)
    for i, p in enumerate(pos):
        d = [float(np.hypot(*(p - pos[j]))) for j in np.flatnonzero(mask)]
        assert got[i, 0] == pytest.approx(np.log(1 + sum(x <= 5.0 for x in d)))
        assert got[i, 1] == pytest.approx(1 / (1 + min(d) / 2.0))
    assert got[0, 0] >= np.log(2) and got[2, 1] == 1.0
    assert np.array_equal(landmark_features(pos, np.zeros(9, bool), 5.0, 2.0), np.zeros((9, 2)))


def test_landmark_feature_variant_appends_two_columns_and_runs():
    """features="landmarks": the paper's columns unchanged, then `landmark_features` of the
    vertex positions; the network takes the wider input."""
    rng = np.random.default_rng(12)
    raw = _raw_graph(4, 3, rng)
    raw = dataclasses.replace(raw, landmark_mask=np.r_[False, True, False, True, False,
                                                       np.zeros(3, bool)])
    net = dataclasses.replace(NET, features="landmarks", landmark_radius=4.0)
    g, base = prepare(raw, net), prepare(raw, NET)
    assert g.x.shape == (raw.num_nodes, base.x.shape[1] + 2)
    assert torch.equal(g.x[:, :-2], base.x)
    np.testing.assert_allclose(g.x[:, -2:].numpy(), landmark_features(
        raw.pos, raw.landmark_mask, 4.0, net.edge_scale), rtol=1e-6)
    with torch.no_grad():
        assert QNetwork(net)(g).shape == (raw.num_nodes,)
    with pytest.raises(RuntimeError):
        QNetwork(NET)(g)


def test_clock_feature_variant_appends_the_graphs_progress_at_every_vertex(paper_world,
                                                                          paper_cfg):
    """features="clock": the paper's columns unchanged, then the graph's `progress` (the share
    of the step budget used, the robot's exploration ratio) at every vertex; the environment
    sets it at each observation from its clock and the robot's virtual map."""
    from pipeline.sim.episode import TeamEnv
    from tests.conftest import sim_with
    rng = np.random.default_rng(13)
    raw = dataclasses.replace(_raw_graph(4, 3, rng), progress=np.array([0.25, 0.6]))
    net = dataclasses.replace(NET, features="clock")
    g, base = prepare(raw, net), prepare(raw, NET)
    assert g.x.shape == (raw.num_nodes, base.x.shape[1] + 2)
    assert torch.equal(g.x[:, :-2], base.x)
    np.testing.assert_allclose(g.x[:, -2:].numpy(), np.tile([0.25, 0.6], (raw.num_nodes, 1)),
                               rtol=1e-6)
    with torch.no_grad():
        assert QNetwork(net)(g).shape == (raw.num_nodes,)
    env = TeamEnv(paper_world, sim_with(paper_cfg.sim, max_steps=80))
    ready, _ = env.reset(seed=0)
    np.testing.assert_array_equal(env.observe(0).graph.progress, [0.0, env.observe(0).eta])
    while env.t == 0 or not ready:
        obs = {r: env.observe(r) for r in ready}
        ready, *_ = env.step({r: o.frontiers.xy[0] for r, o in obs.items()})
    o = env.observe(ready[0])
    assert 0 < env.t < 80 and o.eta > 0
    np.testing.assert_allclose(o.graph.progress, [env.t / 80, o.eta])


def test_network_is_relu_of_normalised_adjacency_products_and_batches_block_diagonally():
    """Each layer is relu(Â H W + b) (dense Â from `prepare`); a PyG batch of prepared graphs
    gives every graph the Q values it gets alone."""
    rng = np.random.default_rng(8)
    q = QNetwork(NET)
    graphs = [_graph(int(rng.integers(0, 4)), int(rng.integers(1, 5)), rng) for _ in range(5)]
    with torch.no_grad():
        for g in graphs:
            h, A = g.x, g.adj_t.to_dense()
            for conv in q.convs:
                h = torch.relu(A @ conv.lin(h) + conv.bias)
            dense = q.head(torch.cat([h, h[:1].expand_as(h)], 1)).squeeze(-1)
            torch.testing.assert_close(q(g), dense)
        b = Batch.from_data_list(graphs)
        out = q(b)
        for k, g in enumerate(graphs):
            torch.testing.assert_close(out[b.ptr[k]:b.ptr[k + 1]], q(g))


def test_masked_argmax_only_allowed_frontiers():
    rng = np.random.default_rng(0)
    graphs = []
    for _ in range(50):
        F = int(rng.integers(1, 6))
        mask = rng.uniform(size=F) < 0.6
        mask[rng.integers(F)] = True
        graphs.append(_graph(int(rng.integers(0, 5)), F, rng, mask))
    b = Batch.from_data_list(graphs)
    # adversarial Q: huge on non-frontier vertices and on masked frontiers
    q = torch.tensor(rng.normal(size=b.num_nodes), dtype=torch.float32)
    q[~b.frontier_mask] = 1e6
    fq = q[b.frontier_mask].clone()
    fq[~b.action_mask] = 1e5
    q[b.frontier_mask] = fq
    a, best = greedy_actions(q, b)
    for g, ai, bi in zip(graphs, a.tolist(), best.tolist()):
        assert 0 <= ai < int(g.frontier_mask.sum())
        assert bool(g.action_mask[ai])
        assert bi < 1e5
    # single graphs agree with the batch
    for g, ai in zip(graphs[:5], a.tolist()[:5]):
        qg = q[b.ptr[graphs.index(g)]:b.ptr[graphs.index(g) + 1]]
        assert int(greedy_actions(qg, g)[0][0]) == ai


def test_one_graphs_greedy_action_is_the_batched_masked_argmax_ties_included():
    """`greedy_action` (numpy, one graph: every decision's choice) gives `greedy_actions`'
    choice: the allowed frontier of the highest Q, the lowest index among ties (Q drawn from
    three values, so most graphs tie), whatever the other vertices' and forbidden frontiers' Q."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        F = int(rng.integers(1, 7))
        mask = rng.uniform(size=F) < 0.6
        mask[rng.integers(F)] = True
        g = _graph(int(rng.integers(0, 5)), F, rng, mask)
        q = torch.tensor(rng.integers(0, 3, size=g.num_nodes), dtype=torch.float32)
        q[~g.frontier_mask] = 1e6
        assert greedy_action(q, g) == int(greedy_actions(q, g)[0][0])


def test_targets_bootstrap_through_truncation_not_termination():
    rng = np.random.default_rng(1)
    nxt = Batch.from_data_list([_graph(2, 3, rng), _graph(1, 2, rng)])
    q = torch.zeros(nxt.num_nodes)
    q[nxt.frontier_mask] = torch.tensor([1.0, 5.0, 2.0, 7.0, 3.0])
    r = torch.tensor([1.0, 1.0])
    gamma = torch.tensor([0.9, 0.9])
    truncated = td_targets(r, torch.tensor([0.0, 0.0]), q, nxt, q, gamma)
    terminated = td_targets(r, torch.tensor([1.0, 1.0]), q, nxt, q, gamma)
    np.testing.assert_allclose(truncated.numpy(), [1 + 0.9 * 5, 1 + 0.9 * 7])
    np.testing.assert_allclose(terminated.numpy(), [1.0, 1.0])


def test_double_dqn_picks_with_online_values_with_target():
    rng = np.random.default_rng(2)
    nxt = Batch.from_data_list([_graph(1, 3, rng)])
    online = torch.zeros(nxt.num_nodes)
    target = torch.zeros(nxt.num_nodes)
    online[nxt.frontier_mask] = torch.tensor([0.0, 9.0, 1.0])   # online prefers frontier 1
    target[nxt.frontier_mask] = torch.tensor([4.0, 2.0, 8.0])   # target would prefer 2
    r, term, g = torch.tensor([0.0]), torch.tensor([0.0]), torch.tensor([1.0])
    assert float(td_targets(r, term, online, nxt, target, g, double=True)) == 2.0
    assert float(td_targets(r, term, online, nxt, target, g, double=False)) == 8.0


def _params(**kw) -> DQNParams:
    base = dict(lr=1e-3, gamma=0.9, batch_size=4, buffer_size=100, learning_starts=0,
                train_every=1, target_every=50, max_grad_norm=10.0, eps_start=1.0,
                eps_end=1.0, eps_decay_decisions=1, double=True)
    return DQNParams(**{**base, **kw})


@pytest.mark.parametrize("head", ["q", "dueling"])
def test_learns_a_task_with_a_known_right_frontier(head):
    """One frontier always pays 1, the others 0 (one-step episodes): within a few hundred
    updates the greedy policy picks it on fresh graphs (either head)."""
    agent = DQN(dataclasses.replace(NET, head=head), _params(lr=3e-3, gamma=0.0, batch_size=32, buffer_size=2000), seed=0)
    rng = np.random.default_rng(3)
    from pipeline.agents.gcn_dqn import ReplayBuffer
    buf = ReplayBuffer(2000)
    for _ in range(400):
        F = int(rng.integers(2, 6))
        good = int(rng.integers(F))
        g = _graph(int(rng.integers(0, 4)), F, rng, good=good)
        a = agent.act(g, eps=1.0, rng=rng)
        buf.add(Transition(g, a, float(a == good), None, True, 0.0))
        if len(buf) >= 32:
            agent.update(buf.sample(32, rng))
    hits = 0
    for _ in range(100):
        F = int(rng.integers(2, 6))
        good = int(rng.integers(F))
        hits += agent.greedy(_graph(int(rng.integers(0, 4)), F, rng, good=good)) == good
    assert agent.updates <= 400 and hits >= 90


def test_learning_rate_falls_linearly_and_reaches_the_optimiser():
    agent = DQN(NET, _params(lr_end_fraction=0.1, lr_decay_decisions=100), seed=0)
    np.testing.assert_allclose([agent.lr(d) for d in (0, 50, 100, 500)],
                               [1e-3, 5.5e-4, 1e-4, 1e-4])
    assert DQN(NET, _params(), seed=0).lr(10_000) == 1e-3      # fraction 1: constant
    rng = np.random.default_rng(5)
    batch = [Transition(_graph(1, 3, rng), 0, 1.0, None, True, 0.9) for _ in range(4)]
    agent.update(batch, lr=agent.lr(50))
    assert agent.opt.param_groups[0]["lr"] == pytest.approx(5.5e-4)


def test_guided_exploration_takes_the_guide_in_its_share_of_random_decisions():
    rng = np.random.default_rng(6)
    g = _graph(2, 5, rng)
    always = DQN(NET, _params(explore_guide=1.0), seed=0)
    assert {always.act(g, 1.0, rng, guide=3) for _ in range(50)} == {3}
    assert always.act(g, 0.0, rng, guide=3) == always.greedy(g)   # greedy ignores the guide
    never = DQN(NET, _params(explore_guide=0.0), seed=0)
    picks = np.array([never.act(g, 1.0, rng, guide=3) for _ in range(2000)])
    np.testing.assert_allclose(np.bincount(picks, minlength=5) / 2000, 0.2, atol=0.03)
    half = DQN(NET, _params(explore_guide=0.5), seed=0)
    picks = np.array([half.act(g, 1.0, rng, guide=3) for _ in range(4000)])
    share = np.bincount(picks, minlength=5) / 4000
    np.testing.assert_allclose(share, [0.1, 0.1, 0.1, 0.6, 0.1], atol=0.03)


def test_n_step_transitions_sum_discounted_rewards_and_stop_at_termination():
    from pipeline.agents.gcn_dqn import NStep
    g = 0.9
    states = [f"s{i}" for i in range(8)]

    def one(i, r, terminated=False, last=False):
        nxt = None if terminated else states[i + 1]
        return Transition(states[i], i, r, nxt, terminated, g)

    acc = NStep(3)
    assert acc.push(0, one(0, 1.0)) == [] and acc.push(0, one(1, 2.0)) == []
    # robot 1's transitions interleave without mixing with robot 0's
    assert acc.push(1, one(5, 7.0)) == []
    (a,) = acc.push(0, one(2, 3.0))
    assert (a.state, a.action, a.next_state, a.terminated) == ("s0", 0, "s3", False)
    assert a.reward == pytest.approx(1 + g * 2 + g * g * 3) and a.gamma == pytest.approx(g ** 3)
    # termination: every pending transition ends at the terminal one, no bootstrap
    done = acc.push(0, one(3, -100.0, terminated=True))
    assert [t.state for t in done] == ["s1", "s2", "s3"]
    assert all(t.terminated and t.next_state is None for t in done)
    assert done[0].reward == pytest.approx(2 + g * 3 + g * g * -100)
    assert done[2].reward == -100.0 and done[2].gamma == pytest.approx(g)
    # truncation: the tails of the robots still pending bootstrap from their last next state
    (tail,) = acc.flush()
    assert (tail.state, tail.next_state, tail.terminated) == ("s5", "s6", False)
    assert tail.reward == 7.0 and tail.gamma == pytest.approx(g)
    assert acc.flush() == []
    # n = 1 is the one-step transition itself
    t = one(0, 1.5)
    (same,) = NStep(1).push(0, t)
    assert (same.reward, same.gamma, same.next_state) == (1.5, g, "s1")


def test_network_outputs_one_q_per_vertex():
    rng = np.random.default_rng(4)
    g = _graph(3, 4, rng)
    q = QNetwork(NET)(g)
    assert q.shape == (g.num_nodes,)
    qf, gid = masked_frontier_q(q, Batch.from_data_list([g]))
    assert len(qf) == 4 and (gid == 0).all()


RP = RewardParams(r_step=-1, r_end=-100, r_goal=300, r_incre=10, sigma_max=1.0, eta_min=0.85,
                  alpha=-0.05, beta=0.02, delta_sigma_min=0.05)


@pytest.mark.parametrize("sigma_prev, sigma, eta, bonus", [
    (0.5, 1.2, 0.9, -100),   # sigma_max first, even when explored
    (0.5, 0.5, 0.9, 300),    # explored
    (0.5, 0.4, 0.5, 10),     # a decrease larger than delta_sigma_min
    (0.5, 0.47, 0.5, 0),     # too small a decrease
    (0.5, 0.6, 0.5, 0),
])
def test_reward_cases(sigma_prev, sigma, eta, bonus):
    base = -1 + -0.05 * (12.0 - 2.0) + 0.02 * (300.0 - 100.0)
    assert reward(RP, 2.0, 12.0, 100.0, 300.0, sigma_prev, sigma, eta) == pytest.approx(
        base + bonus)


def _weights(trainer):
    return [p.detach().clone() for p in trainer.dqn.q.parameters()]


def test_training_is_deterministic_and_resumes_exactly(tmp_path):
    """A run stopped after some rounds and resumed from its checkpoint (a fresh Trainer that
    re-collects nothing) ends with the weights, updates and log of an uninterrupted run: the
    first half re-run from scratch is the same too. Another seed gives other weights."""
    from pipeline.stages.train import train
    cfg = quick_training("train.checkpoint_every=1", "train.workers=1")
    a = train(cfg, tmp_path / "a", progress=False)
    # "kill" after a few rounds, then resume from the checkpoint in the same work folder
    rounds = a.episode // cfg.train.episodes_per_round
    assert rounds >= 3 and a.dqn.updates > 0
    half = rounds // 2
    first = train(cfg, tmp_path / "c", stop_after_rounds=half, progress=False)
    assert first.episode == half * cfg.train.episodes_per_round and not first.done
    resumed = train(cfg, tmp_path / "c", progress=False)
    assert resumed.episode == a.episode and resumed.dqn.updates == a.dqn.updates
    for x, y in zip(_weights(a), _weights(resumed)):
        assert torch.equal(x, y)
    assert [r["return_mean"] for r in resumed.log] == [r["return_mean"] for r in a.log]
    # and a different seed gives different weights
    c = train(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seeds=[1])),
              tmp_path / "d", progress=False)
    assert not all(torch.equal(x, y) for x, y in zip(_weights(a), _weights(c)))


def test_weights_do_not_depend_on_workers_or_executor(tmp_path):
    """One worker (inline), two local processes and a Dask LocalCluster collect the same rounds:
    byte-identical weights and logs, with collection after learning and overlapping it;
    overlapping collection with learning is a different (lagged) schedule."""
    import pandas as pd

    from pipeline.parallel import DaskExecutor, LocalExecutor
    from pipeline.stages.train import train
    distributed = pytest.importorskip("distributed")
    runs = {}
    # one pool of two processes and one cluster serve both schedules (their workers keep no
    # state from one training to the next)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client, LocalExecutor(2) as two:
        for overlap in (False, True):
            cfg = quick_training(f"train.overlap={str(overlap).lower()}")
            for name, executor in (("1", LocalExecutor(1)), ("2", two),
                                   ("dask", DaskExecutor(client))):
                runs[overlap, name] = train(cfg, tmp_path / f"{overlap}{name}",
                                            progress=False, executor=executor)
    for overlap in (False, True):
        one = runs[overlap, "1"]
        assert one.dqn.updates > 0
        for name in ("2", "dask"):
            for x, y in zip(_weights(one), _weights(runs[overlap, name])):
                assert torch.equal(x, y), (overlap, name)
            pd.testing.assert_frame_equal(pd.DataFrame(one.log),
                                          pd.DataFrame(runs[overlap, name].log))
    assert not all(torch.equal(x, y)
                   for x, y in zip(_weights(runs[True, "1"]), _weights(runs[False, "1"])))


def _ours_and_pyg_batch(seed: int, count: int, min_frontiers: int):
    """Random prepared graphs, batched by `batch_graphs` and by PyG's Batch.from_data_list."""
    import warnings

    from torch_geometric.data import Batch as PygBatch

    from pipeline.agents.gcn_dqn import batch_graphs
    rng = np.random.default_rng(seed)
    graphs = [_graph(int(rng.integers(min_frontiers, 6)), int(rng.integers(1, 5)), rng)
              for _ in range(count)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        ref = PygBatch.from_data_list(graphs)
    return graphs, batch_graphs(graphs), ref


def test_batched_graphs_equal_pyg_batching_and_the_symmetric_layer_its_gradients():
    """`batch_graphs` builds what PyG's Batch.from_data_list builds (features, block-diagonal
    adjacency, batch vector, pointers, masks), and SymmetricGCNConv gives GCNConv's outputs and
    gradients on a prepared (symmetric) adjacency."""
    from torch_geometric.nn import GCNConv

    from pipeline.agents.gcn_dqn import SymmetricGCNConv
    _, ours, ref = _ours_and_pyg_batch(11, 5, 1)
    for key in ("x", "frontier_mask", "action_mask", "batch", "ptr"):
        assert torch.equal(getattr(ours, key), getattr(ref, key)), key
    A = ours.adj_t.to_dense()
    assert torch.equal(A, ref.adj_t.to_dense())
    torch.testing.assert_close(A, A.T)
    torch.manual_seed(0)
    plain = GCNConv(8, 4, normalize=False)
    sym = SymmetricGCNConv(8, 4, normalize=False)
    sym.load_state_dict(plain.state_dict())
    x = torch.randn(ours.num_nodes, 8)
    grads = []
    for layer in (plain, sym):
        layer.zero_grad()
        xi = x.clone().requires_grad_(True)
        out = layer(xi, ours.adj_t)
        (out ** 2).sum().backward()
        grads.append((out.detach(), xi.grad, layer.lin.weight.grad.clone()))
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b)


def test_batch_fields_beyond_pyg_and_the_sparse_product_change_no_bit():
    """The fields `batch_graphs` adds beyond PyG's (current-pose row, frontier rows and graph
    ids) are what the network and `masked_frontier_q` otherwise derive: Q values on our batch and
    on PyG's (which lacks them) are equal bit for bit, as are the masked frontier Q values and
    their graph ids. `spmm` is `torch.sparse.mm` bit for bit, whatever its fresh output held."""
    from pipeline.agents.gcn_dqn import masked_frontier_q, spmm
    graphs, ours, ref = _ours_and_pyg_batch(5, 6, 0)
    assert not hasattr(ref, "frontier_row") or ref.frontier_row is None
    assert torch.equal(ours.current_row, ours.ptr[:-1][ours.batch])
    assert torch.equal(ours.frontier_row, ours.frontier_mask.nonzero().squeeze(1))
    net = QNetwork(NET)
    with torch.no_grad():
        q_ours, q_ref = net(ours), net(ref)
        q_each = torch.cat([net(g) for g in graphs])
    assert torch.equal(q_ours, q_ref)
    torch.testing.assert_close(q_ours, q_each)
    for a, b in zip(masked_frontier_q(q_ours, ours), masked_frontier_q(q_ref, ref)):
        assert torch.equal(a, b)
    x = torch.randn(ours.num_nodes, 7)
    expected = torch.sparse.mm(ours.adj_t, x)
    for _ in range(3):   # fresh outputs hold whatever memory held, NaN included
        torch.full((ours.num_nodes, 7), float("nan"))
        assert torch.equal(spmm(ours.adj_t, x), expected)
    assert torch.equal(spmm(ours.adj_t, x.t().contiguous().t()), expected)


def test_training_killed_mid_run_resumes_to_the_same_weights(tmp_path):
    """`python -m pipeline train` killed (SIGKILL, its worker pool with it) after its first
    checkpoint, then started again, ends with the weights of an uninterrupted run (this one in
    this process: the executor changes no weight, the test above)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from pipeline.parallel import LocalExecutor
    from pipeline.stages.train import train
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    overrides = (*QUICK_TRAINING, "train.checkpoint_every=1", "train.heldout_maps=1")
    args = [sys.executable, "-m", "pipeline", "train", "--config", "smoke", *overrides]
    killed = tmp_path / "killed"
    killed.mkdir()
    proc = subprocess.Popen(args, cwd=killed, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not list(killed.glob("results/train/.work-*/checkpoint.pt")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert list(killed.glob("results/train/.work-*/checkpoint.pt")), "no checkpoint was written"
    assert not list(killed.glob("results/train/*/policy.pt")), "the run finished before the kill"
    # resumed inline: train.workers is not in the key, and changes no weight
    done = subprocess.run([*args, "train.workers=1"], cwd=killed, env=env, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    assert "resuming" in done.stdout
    whole = train(load_config("smoke", list(overrides)), tmp_path / "whole", progress=False,
                  executor=LocalExecutor(1))
    a = whole.dqn.q.state_dict()
    b = torch.load(next(killed.glob("results/train/*/policy.pt")), weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not list(killed.glob("results/train/.work-*")), "the work folder is cleaned up"


def test_large_margin_loss_equals_its_definition_per_graph():
    from pipeline.agents.gcn_dqn import (batch_graphs, frontier_offsets, large_margin_loss,
                                         masked_frontier_q)
    rng = np.random.default_rng(11)
    graphs = [_graph(2, 4, rng, mask=[True, False, True, True]), _graph(1, 3, rng),
              _graph(0, 5, rng, mask=[False, True, True, True, False])]
    expert = torch.tensor([2, 0, 3])
    b = batch_graphs(graphs)
    q = QNetwork(NET)(b).detach()
    qf, gid = masked_frontier_q(q, b)
    got = large_margin_loss(qf, gid, frontier_offsets(gid, 3), expert, 0.3)
    for i, g in enumerate(graphs):   # a loop over each graph's own Q values
        vals = q[b.ptr[i]:b.ptr[i + 1]][g.frontier_mask].numpy()
        allowed = g.action_mask.numpy()
        e = int(expert[i])
        best = max(vals[a] + (0.0 if a == e else 0.3) for a in range(len(vals)) if allowed[a])
        assert float(got[i]) == pytest.approx(best - vals[e], abs=1e-6)
    assert (got >= 0).all()


def test_margin_loss_alone_teaches_the_guide_and_n_step_keeps_the_guide():
    """All rewards 0: only the large-margin term moves the greedy choice, toward the guide (the
    frontier with the small trace); with margin_weight 0 nothing pulls it there."""
    from pipeline.agents.gcn_dqn import NStep

    def greedy_hits(weight):
        agent = DQN(NET, _params(lr=3e-3, gamma=0.0, batch_size=32, margin_weight=weight,
                                 margin=0.5), seed=0)
        rng = np.random.default_rng(4)
        batch = []
        for _ in range(300):
            F = int(rng.integers(2, 6))
            good = int(rng.integers(F))
            batch.append(Transition(_graph(int(rng.integers(0, 4)), F, rng, good=good),
                                    int(rng.integers(F)), 0.0, None, True, 0.0, guide=good))
            if len(batch) >= 32:
                agent.update([batch[i] for i in rng.integers(0, len(batch), 32)])
        hits = 0
        for _ in range(100):
            F = int(rng.integers(2, 6))
            good = int(rng.integers(F))
            hits += agent.greedy(_graph(int(rng.integers(0, 4)), F, rng, good=good)) == good
        return hits
    assert greedy_hits(1.0) >= 90 and greedy_hits(0.0) < 60
    ns = NStep(2)
    rng = np.random.default_rng(0)
    g = _graph(1, 2, rng)
    assert ns.push(0, Transition(g, 0, 1.0, g, False, 0.5, guide=1)) == []
    merged = ns.push(0, Transition(g, 1, 1.0, g, False, 0.5, guide=0))
    assert [t.guide for t in merged] == [1]


def test_margin_weight_falls_linearly_and_weighs_the_update():
    """margin_end_fraction: the weight falls linearly to margin_weight * fraction over the
    training decisions (1: constant); an update at weight 0 is the TD loss's update alone, and
    at the params' weight it is the update without the argument, bit for bit."""
    sched = DQN(NET, _params(margin_weight=0.2, margin_end_fraction=0.25,
                             lr_decay_decisions=100), seed=0)
    np.testing.assert_allclose([sched.margin_weight(d) for d in (0, 50, 100, 400)],
                               [0.2, 0.125, 0.05, 0.05])
    assert DQN(NET, _params(margin_weight=0.1), seed=0).margin_weight(10 ** 6) == 0.1
    rng = np.random.default_rng(8)
    batch = [Transition(_graph(1, 3, rng), 0, 1.0, None, True, 0.9, guide=2) for _ in range(8)]

    def weights_after(param, **update_kw):
        agent = DQN(NET, _params(margin_weight=param, margin=0.5), seed=0)
        for _ in range(3):
            agent.update(batch, **update_kw)
        return [t.detach().clone() for t in agent.q.parameters()]

    def same(a, b):
        return all(torch.equal(x, y) for x, y in zip(a, b))
    assert same(weights_after(0.3, margin_weight=0.0), weights_after(0.0))
    assert same(weights_after(0.3, margin_weight=0.3), weights_after(0.3))
    assert not same(weights_after(0.3, margin_weight=0.3), weights_after(0.3, margin_weight=0.0))


def test_nearest_in_graph_is_the_nearest_frontier_policy(paper_cfg, paper_world):
    """The demonstrator read from the graph alone chooses what `NearestFrontier` chooses from
    the observation, at every decision of an episode (the same frontiers, mask and pose)."""
    from pipeline.agents.baselines import NearestFrontier, nearest_in_graph
    from pipeline.sim.episode import TeamEnv
    from pipeline.agents.training import reward_params
    from pipeline.sim.rollout import run_episode
    policy, seen = NearestFrontier(), []
    run_episode(TeamEnv(paper_world, paper_cfg.sim), policy, seed=3, rp=reward_params(paper_cfg),
                on_decision=lambda env, obs, a, k: seen.append(
                    (nearest_in_graph(obs.graph), a, obs.frontiers.kind.tolist())))
    assert len(seen) > 20 and all(g == a for g, a, _ in seen)
    assert any(2 in kinds or 1 in kinds for _, _, kinds in seen)   # not only exploration ones


def test_nearest_revisit_read_from_the_graph_follows_the_observation(paper_cfg, paper_world):
    """`NearestRevisit` (which reads the exploration graph) chooses, at every decision of an
    episode, what the observation alone gives: the nearest allowed revisiting frontier while the
    trace of the pose covariance exceeds the threshold, else the nearest exploration frontier;
    with a low threshold it does revisit."""
    from pipeline.agents.baselines import NearestRevisit
    from pipeline.agents.training import reward_params
    from pipeline.mapping.frontiers import EXPLORATION, REVISIT
    from pipeline.sim.episode import TeamEnv
    from pipeline.sim.rollout import run_episode
    policy, seen = NearestRevisit(trace=0.05), []

    def expected(obs) -> int:
        fr = obs.frontiers
        d = np.linalg.norm(fr.xy - obs.pose[:2], axis=1)
        revisit = fr.allowed & (fr.kind == REVISIT)
        if np.trace(obs.pose_cov) > 0.05 and revisit.any():
            return int(np.argmin(np.where(revisit, d, np.inf)))
        explore = fr.allowed & (fr.kind == EXPLORATION)
        ok = explore if explore.any() else fr.allowed
        return int(np.argmin(np.where(ok, d, np.inf)))
    run_episode(TeamEnv(paper_world, paper_cfg.sim), policy, seed=3, rp=reward_params(paper_cfg),
                on_decision=lambda env, obs, a, k: seen.append(
                    (expected(obs), a, int(obs.frontiers.kind[a]))))
    assert len(seen) > 20 and all(e == a for e, a, _ in seen)
    kinds = [k for *_, k in seen]
    assert kinds.count(REVISIT) >= 3 and kinds.count(EXPLORATION) >= 3


def test_the_demonstrator_guides_the_actors_and_labels_the_margin_loss():
    """train.dqn.demonstrator: the actors' guided exploration follows it and every stored
    transition's guide is its choice on the stored state (one-step transitions here)."""
    from pipeline.agents.baselines import NearestRevisit
    from pipeline.agents.training import ActorTask, Trainer, collect_episode, demonstrator_policy
    assert isinstance(demonstrator_policy(load_config("paper_revisit")), NearestRevisit)
    cfg = load_config("smoke", ["train.dqn.demonstrator=nearest_revisit",
                                "planners.nearest_revisit.trace=0.01", "train.dqn.n_step=1",
                                "train.dqn.margin_weight=0.1", "train.dqn.explore_guide=1.0"])
    tr = Trainer(cfg, 0)
    res = collect_episode(ActorTask(cfg, 0, 0, 1.0, tr.published))   # every decision explores
    want = [NearestRevisit(trace=0.01).from_graph(t.state) for t in res.transitions]
    assert [t.action for t in res.transitions] == want
    assert any(t.state.frontier_kind[a] == 1 for t, a in zip(res.transitions, want))
    tr.absorb([res])
    assert [t.guide for t in tr.buffer.items] == want


def test_the_step_limit_ends_the_learners_targets_only_with_terminal_truncation():
    """train.dqn.truncation: an episode cut at the step limit leaves each robot's last
    transition bootstrapping from its last state ("bootstrap") or ended there ("terminal": no
    next state, terminated), every other stored transition the same; an episode that ends
    explored or on sigma_max has nothing to cut."""
    from pipeline.agents.training import (ActorTask, EpisodeData, Trainer, collect_episode,
                                          cut_transitions)
    base = ["sim.episode.max_steps=40", "sim.episode.sigma_max=1e9", "train.dqn.n_step=1"]
    runs = {}
    for how in ("bootstrap", "terminal"):
        cfg = load_config("smoke", [*base, f"train.dqn.truncation={how}"])
        tr = Trainer(cfg, 0)
        res = collect_episode(ActorTask(cfg, 0, 0, 1.0, tr.published))
        assert res.summary["why"] == "max_steps"
        tr.absorb([res])
        runs[how] = (res, tr.buffer.items)
    (res, plain), (_, cut) = runs["bootstrap"], runs["terminal"]
    last = sorted({t.robot: i for i, t in enumerate(res.transitions)}.values())
    assert sorted(cut_transitions(res, "terminal")) == last and len(last) == 3
    assert cut_transitions(res, "bootstrap") == set()
    assert len(plain) == len(cut) == len(res.transitions)
    for i, (a, b) in enumerate(zip(plain, cut)):
        assert (a.action, a.reward, a.gamma) == (b.action, b.reward, b.gamma)
        if i in last:
            assert a.next_state is not None and not a.terminated
            assert b.next_state is None and b.terminated
        else:
            assert (a.terminated, a.next_state is None) == (b.terminated, b.next_state is None)
    for why in ("explored", "sigma_max"):
        done = EpisodeData(0, 0.0, res.transitions, {**res.summary, "why": why})
        assert cut_transitions(done, "terminal") == set()


def test_the_learners_accuracy_reward_scales_r_incre_in_training_episodes_only():
    """train.dqn.incre_scale: the training episodes pay r_incre times the scale (the same
    trajectory: every decision explores along the guide), so each robot's return grows by a
    whole number of (scale - 1) * r_incre; the greedy episodes' reward stays the paper's."""
    from pipeline.agents.training import (ActorTask, Trainer, collect_episode,
                                          learner_reward_params, reward_params)
    base = ["train.dqn.explore_guide=1.0", "train.reward.delta_sigma_min=0.0"]
    plain, scaled = load_config("smoke", base), load_config("smoke", base + ["train.dqn.incre_scale=4"])
    assert learner_reward_params(plain) == reward_params(plain) == reward_params(scaled)
    assert learner_reward_params(scaled) == dataclasses.replace(reward_params(plain), r_incre=40.0)
    runs = [collect_episode(ActorTask(c, 0, 0, 1.0, Trainer(c, 0).published))
            for c in (plain, scaled)]
    assert [t.action for t in runs[0].transitions] == [t.action for t in runs[1].transitions]
    extra = [runs[1].summary[f"return_{r}"] - runs[0].summary[f"return_{r}"]
             for r in range(plain.sim.team_size)]
    bonuses = np.array(extra) / ((4 - 1) * reward_params(plain).r_incre)
    np.testing.assert_allclose(bonuses, np.round(bonuses), atol=1e-6)
    assert bonuses.sum() >= 1   # the smoke episode earns r_incre at least once


def test_sigma_shaping_charges_each_robots_map_error_from_its_first_decision_to_the_end(
        paper_world):
    """train.dqn.sigma_shaping k: every transition also pays k (sigma_prev - sigma), so over an
    episode of the same decisions each robot's return moves by k (sigma at its first decision -
    sigma at the end), the telescoped sum; the paper's reward is untouched."""
    from pipeline.agents.baselines import NearestFrontier
    from pipeline.agents.training import learner_reward_params, reward_params
    from pipeline.sim.episode import TeamEnv
    from pipeline.sim.rollout import run_episode
    cfg = load_config("paper", ["train.dqn.sigma_shaping=80"])
    rp, shaped = reward_params(cfg), learner_reward_params(cfg)
    assert (rp.sigma_shaping, shaped.sigma_shaping) == (0.0, 80.0)
    assert shaped == dataclasses.replace(rp, r_incre=rp.r_incre * 5.0, sigma_shaping=80.0)
    assert learner_reward_params(load_config("paper")).sigma_shaping == 0.0
    assert reward(dataclasses.replace(RP, sigma_shaping=80.0), 2.0, 12.0, 100.0, 300.0, 0.5,
                  0.47, 0.5) == pytest.approx(reward(RP, 2.0, 12.0, 100.0, 300.0, 0.5, 0.47,
                                                     0.5) + 80.0 * 0.03)
    first: dict[int, float] = {}

    def note_first(env, obs, action, k):
        first.setdefault(obs.robot, float(env.last_errors["sigma"][obs.robot]))

    sim = dataclasses.replace(cfg.sim, episode=dataclasses.replace(cfg.sim.episode,
                                                                  max_steps=120))
    runs = [run_episode(TeamEnv(paper_world, sim), NearestFrontier(), seed=5, rp=p,
                        on_decision=note_first) for p in (rp, dataclasses.replace(rp,
                                                                          sigma_shaping=80.0))]
    assert runs[0].decisions == runs[1].decisions
    want = [80.0 * (first[r] - runs[0].sigma[r]) for r in range(cfg.sim.team_size)]
    np.testing.assert_allclose(runs[1].returns - runs[0].returns, want, atol=1e-9)
    assert np.abs(want).max() > 1.0   # the maps' error moved: the test can see the term


def test_belief_shaping_charges_the_expected_map_error_from_the_first_decision_to_the_end(
        paper_world):
    """train.dqn.belief_shaping k: every transition also pays k (map_sd_prev - map_sd), the RMSE
    the robot expects of its map at its decisions (and, for the last transition, at the end), so
    over the same decisions each robot's return moves by k (map_sd at its first decision -
    map_sd at the end); the paper's reward and the episode are untouched."""
    from pipeline.agents.baselines import NearestFrontier
    from pipeline.agents.training import learner_reward_params, reward_params
    from pipeline.sim.episode import TeamEnv
    from pipeline.sim.rollout import run_episode
    cfg = load_config("paper", ["train.dqn.belief_shaping=200"])
    rp, shaped = reward_params(cfg), learner_reward_params(cfg)
    assert shaped == dataclasses.replace(rp, r_incre=rp.r_incre * 5.0, belief_shaping=200.0)
    assert learner_reward_params(load_config("paper")).belief_shaping == 0.0
    assert reward(dataclasses.replace(RP, belief_shaping=200.0), 2.0, 12.0, 100.0, 300.0, 0.5,
                  0.47, 0.5, 0.30, 0.28) == pytest.approx(
        reward(RP, 2.0, 12.0, 100.0, 300.0, 0.5, 0.47, 0.5) + 200.0 * 0.02)
    first: dict[int, float] = {}

    def note_first(env, obs, action, k):
        first.setdefault(obs.robot, obs.map_sd)

    sim = dataclasses.replace(cfg.sim, episode=dataclasses.replace(cfg.sim.episode,
                                                                  sigma_max=1e9))
    runs, ends = [], []
    for p in (rp, dataclasses.replace(rp, belief_shaping=200.0)):
        env = TeamEnv(paper_world, sim)
        runs.append(run_episode(env, NearestFrontier(), seed=5, rp=p, on_decision=note_first))
        ends.append([env.observe(r).map_sd for r in range(env.n)])
    assert runs[0].terminated and runs[0].decisions == runs[1].decisions
    np.testing.assert_allclose(runs[1].sigma, runs[0].sigma)
    np.testing.assert_allclose(ends[0], ends[1])
    want = [200.0 * (first[r] - ends[0][r]) for r in range(cfg.sim.team_size)]
    np.testing.assert_allclose(runs[1].returns - runs[0].returns, want, atol=1e-9)
    assert np.abs(want).max() > 10.0   # the expected error grew: the test can see the term


def test_a_training_episode_the_simulator_cannot_finish_is_logged_not_raised(tmp_path,
                                                                             monkeypatch):
    """gtsam may find a system indeterminate mid-episode: that episode's row says why, its
    transitions are dropped, training goes on; a held-out episode that fails has no return and
    leaves its pair out; a round in which every episode fails stops training with the error."""
    from pipeline.agents import training
    from pipeline.analysis.learning import curve_evidence
    from pipeline.stages.train import train
    real = training.run_episode

    def flaky(env, policy, seed, **kw):
        if seed in (2, 10_100):   # training episode 2; held-out map 1's first episode
            raise RuntimeError("\nIndeterminate linear system detected while working near\n"
                               "variable 7061644215716937884 (Symbol: b156).")
        return real(env, policy, seed=seed, **kw)
    monkeypatch.setattr(training, "run_episode", flaky)
    cfg = quick_training("train.workers=1")
    t = train(cfg, tmp_path / "a", progress=False)
    bad = [r for r in t.log if r["why"].startswith("error:")]
    assert [r["episode"] for r in bad] == [2] and bad[0]["decisions"] == 0
    assert bad[0]["why"] == ("error: RuntimeError: Indeterminate linear system detected while "
                             "working near variable 7061644215716937884 (Symbol: b156).")
    assert np.isnan(bad[0]["return_mean"]) and t.decisions >= cfg.train.decisions
    assert t.log[2]["decisions_total"] == t.log[1]["decisions_total"]
    assert curve_evidence(t.log)["curve"] is not None
    assert not np.isnan(curve_evidence(t.log)["curve"]["diff"])
    ev = training.learning_evidence(cfg, training.weights_bytes(t.dqn.q), 0)
    assert ev["heldout_failed"] == 1 and np.isfinite(ev["heldout_diff_mean"])
    assert np.isnan(np.array(ev["heldout_greedy"])).sum() == 1

    def broken(env, policy, seed, **kw):
        raise TypeError("a bug, not an episode")
    monkeypatch.setattr(training, "run_episode", broken)
    with pytest.raises(RuntimeError, match="every episode of the round from episode 0 failed; "
                                           "the first: error: TypeError: a bug"):
        train(cfg, tmp_path / "b", progress=False)


TYPED = dataclasses.replace(NET, conv="typed")


def _typed_raw_graph(n_other: int, n_frontier: int, rng) -> ExplorationGraph:
    """A star graph whose undirected edges have random types (both directions alike)."""
    raw = _raw_graph(n_other, n_frontier, rng)
    half = raw.edge_index.shape[1] // 2
    t = rng.integers(0, 5, half)
    return dataclasses.replace(raw, edge_type=np.r_[t, t].astype(np.int64))


def _dense_typed_layer(conv, g, h):
    """Σ_t Â_t h W_t + b, with Â_t the dense normalised adjacency on type-t edges and the
    self-loops as type 5, computed from the raw graph independently of `prepare`'s blocks."""
    A = g["adj"]
    out = torch.zeros(len(h), conv.out)
    W = conv.weight.view(conv.out, conv.types, -1)
    for t in range(conv.types):
        At = torch.where(g["types"] == t, A, torch.zeros_like(A))
        out = out + At @ (h @ W[:, t].T)
    return out + conv.bias


def _dense_types(raw: ExplorationGraph) -> dict:
    A, types = _dense_adjacency(raw)
    return {"adj": torch.tensor(A, dtype=torch.float32), "types": torch.tensor(types)}


def test_typed_layer_is_a_weight_per_edge_type_and_starts_as_the_gcn_layer():
    """TypedGCNConv equals Σ_t Â_t H W_t + b (dense, per type, self-loops a type of their own)
    in outputs and gradients; its blocks add up to the GCN's Â; at its start (one weight matrix
    copied to every type) it is GCNConv with that matrix."""
    from pipeline.agents.gcn_dqn import SymmetricGCNConv, TypedGCNConv
    rng = np.random.default_rng(21)
    raw = _typed_raw_graph(5, 4, rng)
    g, dense = prepare(raw, TYPED), _dense_types(raw)
    n = raw.num_nodes
    S = g.adj_typed.to_dense()
    torch.testing.assert_close(g.adj_typed_t.to_dense(), S.T)
    torch.testing.assert_close(S.view(n, 6, n).sum(1), g.adj_t.to_dense())
    torch.manual_seed(3)
    conv = TypedGCNConv(8, 4)
    plain = SymmetricGCNConv(8, 4, normalize=False)
    with torch.no_grad():
        plain.lin.weight.copy_(conv.weight[:, :8])
        conv.bias.normal_()
        plain.bias.copy_(conv.bias)
    x = torch.randn(n, 8)
    torch.testing.assert_close(conv(x, g), plain(x, g.adj_t))
    with torch.no_grad():
        conv.weight.normal_()          # every type its own matrix
    results = []
    for f in (lambda xi: conv(xi, g), lambda xi: _dense_typed_layer(conv, dense, xi)):
        conv.zero_grad()
        xi = x.clone().requires_grad_(True)
        out = f(xi)
        (out ** 2).sum().backward()
        results.append((out.detach(), xi.grad, conv.weight.grad.clone(), conv.bias.grad.clone()))
    for a, b in zip(*results):
        torch.testing.assert_close(a, b)
    assert not torch.allclose(conv(x, g), plain(x, g.adj_t))


def test_typed_graphs_batch_like_pyg_and_the_typed_network_per_graph():
    """`batch_graphs` offsets the typed blocks as PyG's batching does, and the typed Q-network
    gives every graph of a batch the Q values it gets alone."""
    import warnings

    from torch_geometric.data import Batch as PygBatch

    from pipeline.agents.gcn_dqn import batch_graphs
    rng = np.random.default_rng(22)
    graphs = [prepare(_typed_raw_graph(int(rng.integers(1, 6)), int(rng.integers(1, 5)), rng),
                      TYPED) for _ in range(5)]
    ours = batch_graphs(graphs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        ref = PygBatch.from_data_list(graphs)
    for key in ("adj_typed", "adj_typed_t"):
        assert torch.equal(getattr(ours, key).to_dense(), getattr(ref, key).to_dense()), key
    q = QNetwork(TYPED)
    with torch.no_grad():
        out = q(ours)
        for k, g in enumerate(graphs):
            torch.testing.assert_close(out[ours.ptr[k]:ours.ptr[k + 1]], q(g))


def test_prioritized_replay_draws_by_priority_and_weights_by_importance():
    """Draw frequencies p_i^alpha / sum p^alpha, importance weights (N P(i))^-beta over their
    batch maximum, new transitions at the largest priority so far, a round trip of the state."""
    from pipeline.agents.gcn_dqn import PrioritizedReplay
    rng = np.random.default_rng(12)
    g = _graph(1, 2, rng)
    buf = PrioritizedReplay(4, alpha=0.5, floor=0.0)
    for r in range(3):
        buf.add(Transition(g, 0, float(r), None, True, 0.0))
    buf.update_priorities(np.array([0, 1, 2]), np.array([1.0, -4.0, 9.0]))
    buf.add(Transition(g, 0, 3.0, None, True, 0.0))             # takes the top priority, 9
    want = np.sqrt([1.0, 4.0, 9.0, 9.0])
    want /= want.sum()
    counts = np.zeros(4)
    for _ in range(2000):
        items, idx, w = buf.sample_weighted(8, rng, beta=0.7)
        assert [t.reward for t in items] == [float(i) for i in idx]
        np.testing.assert_allclose(w, (4 * want[idx]) ** -0.7 / ((4 * want[idx]) ** -0.7).max())
        counts += np.bincount(idx, minlength=4)
    np.testing.assert_allclose(counts / counts.sum(), want, atol=0.01)
    twin = PrioritizedReplay(4, alpha=0.5)
    twin.load_state_dict(buf.state_dict())
    a, b = np.random.default_rng(1), np.random.default_rng(1)
    assert np.array_equal(buf.sample_weighted(5, a, 1.0)[1], twin.sample_weighted(5, b, 1.0)[1])


def test_weighted_update_returns_td_errors_and_unit_weights_are_the_plain_update():
    """The TD errors an update returns are target - Q(s, a) of the network before the step;
    with all weights 1 the step is the unweighted one; beta rises linearly to 1."""
    rng = np.random.default_rng(13)
    batch = [Transition(_graph(1, 3, rng), int(rng.integers(3)), float(rng.normal()),
                        _graph(2, 2, rng), False, 0.9) for _ in range(6)]
    plain = DQN(NET, _params(lr_decay_decisions=100, per_beta=0.4), seed=0)
    weighted = DQN(NET, _params(), seed=0)
    with torch.no_grad():
        before = [float(plain.q(t.state)[t.state.frontier_mask][t.action]) for t in batch]
        nxt = [float(plain.target(t.next_state)[t.next_state.frontier_mask].max())
               for t in batch]      # one target net: double DQN's argmax is the same network's
    want = [t.reward + 0.9 * v - q for t, v, q in zip(batch, nxt, before)]
    loss_a, td_a = plain.update(batch)
    loss_b, td = weighted.update(batch, weights=np.ones(6))
    np.testing.assert_allclose(td, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(td_a, td)
    assert loss_a == pytest.approx(loss_b, rel=1e-6)
    for x, y in zip(plain.q.parameters(), weighted.q.parameters()):
        torch.testing.assert_close(x, y)
    np.testing.assert_allclose([plain.per_beta(d) for d in (0, 50, 100, 500)],
                               [0.4, 0.7, 1.0, 1.0])


def test_prioritized_training_is_deterministic_and_resumes_exactly(tmp_path):
    from pipeline.stages.train import train
    cfg = quick_training("train.checkpoint_every=1", "train.workers=1",
                         "train.dqn.prioritized=true")
    a = train(cfg, tmp_path / "a", progress=False)
    first = train(cfg, tmp_path / "b", stop_after_rounds=2, progress=False)
    assert not first.done and first.dqn.updates > 0
    resumed = train(cfg, tmp_path / "b", progress=False)
    for x, y in zip(_weights(a), _weights(resumed)):
        assert torch.equal(x, y)
    uniform = train(quick_training("train.workers=1"), tmp_path / "c", progress=False)
    assert not all(torch.equal(x, y) for x, y in zip(_weights(a), _weights(uniform)))


def test_dueling_head_is_value_plus_advantage_centred_on_the_allowed_frontiers():
    """Per graph: Q - V = A - mean of A over the allowed frontiers, so the allowed frontiers'
    mean Q is V; the batch gives each graph's own Q; the default head has no value branch."""
    from pipeline.agents.gcn_dqn import batch_graphs
    torch.manual_seed(0)
    net = QNetwork(dataclasses.replace(NET, head="dueling"))
    assert QNetwork(NET).value is None
    rng = np.random.default_rng(14)
    graphs = [_graph(2, 4, rng, mask=[True, False, True, True]), _graph(1, 3, rng),
              _graph(3, 2, rng, mask=[False, True])]
    with torch.no_grad():
        batched = net(batch_graphs(graphs))
        start = 0
        for g in graphs:
            q = net(g)
            torch.testing.assert_close(batched[start:start + g.num_nodes], q)
            start += g.num_nodes
            # the pieces, computed apart from `dueling_q`
            h = g.x
            for conv in net.convs:
                h = torch.relu(conv(h, g.adj_t))
            adv = net.head(torch.cat([h, h[:1].expand(len(h), -1)], 1)).squeeze(-1)
            v = net.value(torch.cat([h[:1], h.mean(0, keepdim=True)], 1)).squeeze()
            allowed = torch.zeros(g.num_nodes, dtype=torch.bool)
            allowed[g.frontier_mask] = g.action_mask
            torch.testing.assert_close(q, v + adv - adv[allowed].mean())
            torch.testing.assert_close(q[allowed].mean(), v)


def test_curriculum_rounds_collect_on_small_maps_until_their_decisions(tmp_path):
    """Rounds that start before train.curriculum_decisions run on curriculum_size maps with
    curriculum_landmarks landmarks, later ones on the maps section's; training runs through the
    switch, and without a curriculum the tasks carry the config as it is."""
    from pipeline.agents.training import Trainer, training_world
    from pipeline.stages.train import train
    cfg = load_config("smoke", ["train.decisions=120", "train.workers=1",
                                "train.curriculum_decisions=40", "train.curriculum_size=24",
                                "train.curriculum_landmarks=2"])
    tr = Trainer(cfg, 0)
    small = tr.round_tasks()
    world = training_world(small[0].cfg, small[0].episode)
    assert small[0].cfg.maps.size == 24.0 and len(world.landmarks) == 2
    tr.decisions = 40
    assert tr.round_tasks()[0].cfg.maps == cfg.maps
    plain = Trainer(load_config("smoke"), 0)
    assert plain.round_tasks()[0].cfg is plain.cfg
    done = train(cfg, tmp_path / "c", progress=False)
    assert done.decisions >= 120 and done.dqn.updates > 0


def test_a_demonstrator_without_from_graph_is_recorded_by_the_actors_on_each_transitions_state():
    """train.dqn.demonstrator=em: EM reads the virtual map, so the actors record its choice at
    every decision and the learner's margin labels are those records, each the choice EM makes on
    that transition's own decision (the record follows the graph it was made on). Recording a
    demonstrator that can read a stored graph gives its `from_graph` labels exactly."""
    from pipeline.agents.baselines import NearestFrontier
    from pipeline.agents.em import EMPlanner
    from pipeline.agents.training import (ActorTask, EpsilonGreedy, Trainer, collect_episode,
                                          demonstrator_policy, labels_at_collection,
                                          learner_reward_params, load_q, net_params,
                                          training_world)
    from pipeline.methods import planner_params
    from pipeline.sim.episode import TeamEnv
    from pipeline.sim.rollout import run_episode
    assert isinstance(demonstrator_policy(load_config("paper_em")), EMPlanner)

    def records(cfg):
        return labels_at_collection(cfg, demonstrator_policy(cfg))

    assert records(load_config("paper_em"))
    assert not records(load_config("paper"))          # nearest: read from graphs
    assert not records(load_config("smoke", ["train.dqn.demonstrator=em"]))  # no margin
    cfg = load_config("smoke", ["train.dqn.demonstrator=em", "train.dqn.n_step=1",
                                "train.dqn.margin_weight=0.1", "train.dqn.explore_guide=0.0"])
    tr = Trainer(cfg, 0)
    res = collect_episode(ActorTask(cfg, 0, 0, 0.5, tr.published))
    assert res.guides is not None and len(res.guides) == len(res.transitions) > 10
    # every decision again, EM asked on the very observation the actor saw
    seen = []

    class Spy(EMPlanner):
        def choose(self, obs):
            a = super().choose(obs)
            seen.append((obs.graph, a))
            return a
    labels: dict = {}
    spy = Spy(**planner_params("em", cfg.planners))
    actor = EpsilonGreedy(load_q(net_params(cfg), tr.published), 0.5, 0.0,
                          np.random.default_rng([0, 2, 0]), spy, labels)
    got = []
    run_episode(TeamEnv(training_world(cfg, 0), cfg.sim), actor, seed=0,
                rp=learner_reward_params(cfg), on_transition=got.append)
    by_graph = {id(g): a for g, a in seen}
    assert [by_graph[id(t.state)] for t in got] == res.guides
    assert any(t.action != g for t, g in zip(res.transitions, res.guides))   # epsilon 0.5 departs
    tr.absorb([res])
    assert [t.guide for t in tr.buffer.items] == res.guides
    # the recording itself, checked against a demonstrator that can be read from the graph
    labels = {}
    actor = EpsilonGreedy(load_q(net_params(cfg), tr.published), 0.5, 0.0,
                          np.random.default_rng(1), NearestFrontier(), labels)
    got = []
    run_episode(TeamEnv(training_world(cfg, 1), cfg.sim), actor, seed=1,
                rp=learner_reward_params(cfg), on_transition=got.append)
    assert [labels[id(t.state)] for t in got] == [NearestFrontier().from_graph(t.state)
                                                  for t in got]
