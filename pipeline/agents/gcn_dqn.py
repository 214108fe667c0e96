"""GCN Q-network and DQN, readable top to bottom (CleanRL style).

The Q-network reads an exploration graph (`pipeline.mapping.graph`) and gives one Q value per
vertex; only frontier vertices allowed by the action mask can be chosen. Feature normalisation and
edge weighting are pure functions; layers are modules. Everything the learner does is set by
`DQNParams` (the `train.dqn` config section) and every random draw comes from generators it is
handed.
"""

import copy
import warnings
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch_geometric.data import Batch, Data
from torch_geometric.nn import GCNConv
from torch_geometric.nn.conv.gcn_conv import gcn_norm
from torch_geometric.utils import scatter

from pipeline.agents.baselines import nearest_in_graph
from pipeline.geometry import norms
from pipeline.mapping.frontiers import EXPLORATION
from pipeline.mapping.graph import N_EDGE_TYPES, ExplorationGraph

N_INPUT = 8  # dist, log trace, one-hot type (current, frontier, other), one-hot frontier kind
N_LANDMARK_INPUT = 2  # features="landmarks": the known landmarks near each vertex
N_CLOCK_INPUT = 2     # features="clock": the graph's `progress`, at every vertex
SELF_LOOP = N_EDGE_TYPES   # the typed layers' type of the normalised adjacency's self-loops
N_TYPES = N_EDGE_TYPES + 1  # the typed layers' blocks: every edge type and the self-loops


# --------------------------------------------------------------------------------------------------
# pure functions
# --------------------------------------------------------------------------------------------------
def landmark_features(pos: np.ndarray, landmark_mask: np.ndarray, radius: float,
                      scale: float) -> np.ndarray:
    """(N, 2) per vertex at `pos`: log(1 + the number of known landmarks within `radius` m),
    and 1 / (1 + d / scale), d the distance to the nearest known landmark (0 when none is
    known): how much a robot there would see of the landmarks that anchor its map."""
    lm = pos[landmark_mask]
    out = np.zeros((len(pos), 2))
    if len(lm):
        d = norms(pos[:, None, :] - lm[None, :, :])
        out[:, 0] = np.log1p((d <= radius).sum(1))
        out[:, 1] = 1.0 / (1.0 + d.min(1) / scale)
    return out


def n_inputs(p: "NetParams") -> int:
    """The network's input width under `p.features`."""
    return N_INPUT + {"landmarks": N_LANDMARK_INPUT, "clock": N_CLOCK_INPUT}.get(p.features, 0)


def edge_weights(distance: np.ndarray | torch.Tensor, scale: float) -> np.ndarray | torch.Tensor:
    """Adjacency weight of an edge of Euclidean length d: 1 / (1 + d / scale), so near vertices
    couple strongly and far ones weakly (the graph's edges are weighted by distance). In the
    distances' own float type, numpy's or torch's: float32 gives the same values in both."""
    return 1.0 / (1.0 + distance / scale)


@dataclass(frozen=True)
class NetParams:
    hidden: int
    layers: int
    dist_scale: float
    trace_scale: float
    edge_scale: float
    conv: str = "gcn"   # "gcn" (the paper's), or "typed": one linear map per edge type
    head: str = "q"     # "q" (one Q per vertex), or "dueling": V(graph) + A(vertex) - mean A
    features: str = "paper"   # "paper" (N_INPUT), "landmarks": + `landmark_features`, or
                              # "clock": + the graph's `progress` (step budget used, eta)
    landmark_radius: float = 7.5   # m, the radius `landmark_features` counts within
    actions: str = "all"   # "all" (the graph's action mask), or "loops": `loops_mask`


def loops_mask(graph: ExplorationGraph) -> np.ndarray:
    """The graph's action mask narrowed to nearest frontier's choice (`nearest_in_graph`) and
    every allowed revisiting and rendezvous frontier: a choice of whether and where to close a
    loop, never of where else to explore. Never empty where the action mask is not."""
    keep = graph.action_mask & (graph.frontier_kind != EXPLORATION)
    if graph.action_mask.any():
        keep[nearest_in_graph(graph)] = True
    return keep


def prepare(graph: ExplorationGraph, p: NetParams) -> Data:
    """The network's view of one exploration graph: normalised vertex features and the
    symmetrically normalised adjacency (distance weights, improved self-loops of weight 2) as a
    sparse CSR matrix, plus the frontier and action masks. It depends on the graph alone, not on
    the weights, so it is computed once per decision and stored as is in the replay buffer; PyG's
    batching stacks the adjacencies block-diagonally and every GCN layer is one sparse product.
    With `p.actions == "loops"` the action mask is `loops_mask`'s, for acting, exploring, the
    replay's targets and the margin loss alike.

    Every decision prepares a graph, so both halves are written in numpy for a graph of ~100
    vertices: `vertex_features` and `normalised_adjacency` give the float32 values of the torch
    feature arithmetic and of PyG's `gcn_norm` with torch's COO-to-CSR conversion, which
    `prepare` called before, bit for bit (a test compares them), in less than half the time;
    the typed layers' view and a graph with a self-loop or a repeated edge take PyG's path."""
    n = graph.num_nodes
    frontier_mask = torch.from_numpy(np.asarray(graph.frontier_mask, dtype=bool))
    x = torch.from_numpy(vertex_features(graph, p))
    csr = None if p.conv == "typed" else normalised_adjacency(graph, p.edge_scale)
    if csr is None:   # PyG's path; the typed layers' blocks read its COO form
        ei, w = _gcn_norm(graph, p.edge_scale)
        csr = _csr_of_transpose(ei, w, n)
    crow, col, val = csr
    with warnings.catch_warnings():  # torch flags its CSR layout as beta, once per process
        warnings.simplefilter("ignore", UserWarning)
        adj_t = torch.sparse_csr_tensor(crow, col, val, (n, n), check_invariants=False)
    mask = loops_mask(graph) if p.actions == "loops" else graph.action_mask
    # the CSR parts kept beside the matrix: `batch_graphs` concatenates them without accessors
    data = Data.from_dict(dict(x=x, adj_t=adj_t, crow=crow, col=col, val=val,
                               frontier_mask=frontier_mask,
                               action_mask=torch.from_numpy(np.asarray(mask, dtype=bool)),
                               num_nodes=n))
    if p.conv == "typed":
        kind = torch.cat([torch.as_tensor(graph.edge_type, dtype=torch.int64),
                          torch.full((n,), SELF_LOOP, dtype=torch.int64)])
        if len(kind) != ei.shape[1]:
            raise ValueError("gcn_norm was expected to append one self-loop per vertex")
        _add_typed(data, ei, w, kind, n)
    return data


def vertex_features(graph: ExplorationGraph, p: NetParams) -> np.ndarray:
    """(N, n_inputs(p)) float32: the graph's (v_dist, v_trace, v_type) normalised, (dist /
    dist_scale, log(1 + trace / trace_scale), one-hot type (current, frontier, other)), then a
    one-hot of the frontier kind (exploration, revisit, rendezvous; zeros for non-frontier
    vertices), then `p.features`' columns (`landmark_features`, or the graph's `progress` at
    every vertex). float32 throughout, divided as torch divides a float32 tensor by a Python
    number, with torch's own log1p (numpy's differs in the last bit)."""
    x = np.asarray(graph.x, dtype=np.float32)
    n = len(x)
    out = np.zeros((n, n_inputs(p)), dtype=np.float32)
    out[:, 0] = x[:, 0] / np.float32(p.dist_scale)
    out[:, 1] = torch.log1p(torch.from_numpy(x[:, 1] / np.float32(p.trace_scale))).numpy()
    rows = np.arange(n)
    out[rows, 1 + x[:, 2].astype(np.int64)] = 1.0          # type 1, 2, 3 -> columns 2, 3, 4
    kind = np.asarray(graph.frontier_kind, dtype=np.int64)
    if len(kind):
        out[np.flatnonzero(graph.frontier_mask), 5 + kind] = 1.0
    if p.features == "landmarks":
        out[:, N_INPUT:] = landmark_features(graph.pos, graph.landmark_mask, p.landmark_radius,
                                             p.edge_scale)
    elif p.features == "clock":
        out[:, N_INPUT:] = np.asarray(graph.progress, dtype=np.float32)
    return out


def normalised_adjacency(graph: ExplorationGraph, edge_scale: float
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """PyG's `gcn_norm` (improved: self-loops of weight 2, D^-1/2 (A + 2I) D^-1/2, the
    `edge_weights` of the graph's distances) as the CSR parts (crow, col, values; 32-bit
    indices) of its transpose, the layers' `adj_t`, in numpy: the self-loops appended and the
    degrees summed in the same order with the same correctly rounded float32 operations, so the
    same values, and the rows sorted by index arithmetic instead of a sparse COO coalesce. None
    for a graph with a self-loop or a repeated edge, which `gcn_norm` and the coalesce treat
    otherwise."""
    n = graph.num_nodes
    src, dst = np.asarray(graph.edge_index, dtype=np.int64)
    if (src == dst).any():
        return None
    loops = np.arange(n, dtype=np.int64)
    src, dst = np.concatenate([src, loops]), np.concatenate([dst, loops])
    # the transpose's entry (dst, src), in row-major order; a repeated key is a repeated edge
    key = dst * n + src
    order = np.argsort(key, kind="stable")
    if len(key) > 1 and not (np.diff(key[order]) > 0).all():
        return None
    w = np.concatenate([edge_weights(np.asarray(graph.edge_weight, dtype=np.float32),
                                     edge_scale), np.full(n, 2.0, dtype=np.float32)])
    deg = np.zeros(n, dtype=np.float32)
    np.add.at(deg, dst, w)   # in edge order, as torch's scatter_add_ sums them
    with np.errstate(divide="ignore"):
        deg_inv_sqrt = np.float32(1.0) / np.sqrt(deg)   # torch's pow(-0.5): 1 / sqrt
    deg_inv_sqrt[np.isinf(deg_inv_sqrt)] = 0.0
    w = deg_inv_sqrt[src] * w * deg_inv_sqrt[dst]
    crow = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(np.bincount(dst, minlength=n), out=crow[1:])
    return (torch.from_numpy(crow), torch.from_numpy(src[order].astype(np.int32)),
            torch.from_numpy(w[order]))


def _gcn_norm(graph: ExplorationGraph, edge_scale: float) -> tuple[torch.Tensor, torch.Tensor]:
    """PyG's `gcn_norm` of the graph (COO: edge index and values, self-loops appended)."""
    w = edge_weights(torch.as_tensor(graph.edge_weight, dtype=torch.float32), edge_scale)
    return gcn_norm(torch.as_tensor(graph.edge_index, dtype=torch.int64), w, graph.num_nodes,
                    improved=True, add_self_loops=True)


def _csr_of_transpose(ei: torch.Tensor, w: torch.Tensor, n: int
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The CSR parts (32-bit indices, what torch's CPU sparse product takes without converting
    them) of the transpose of the COO matrix (ei, w), repeated entries summed."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        a = torch.sparse_coo_tensor(ei.flip(0), w, (n, n),
                                    check_invariants=False).coalesce().to_sparse_csr()
    return a.crow_indices().int(), a.col_indices().int(), a.values()


def _add_typed(data: Data, ei: torch.Tensor, w: torch.Tensor, kind: torch.Tensor,
               n: int) -> None:
    """The typed layers' view of the normalised adjacency Â = Σ_t Â_t (Â_t: its entries on
    edges of type t, t = SELF_LOOP for the self-loops): S, of shape (n T, n), with
    S[i T + t, j] = Â_t[i, j], so that S @ H, viewed as (n, T d), holds every vertex's
    aggregate over each edge type side by side; and its transpose, for the backward pass."""
    rows = ei[1] * N_TYPES + kind
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        s = torch.sparse_coo_tensor(torch.stack([rows, ei[0]]), w, (n * N_TYPES, n),
                                    check_invariants=False).coalesce().to_sparse_csr()
        st = torch.sparse_coo_tensor(torch.stack([ei[0], rows]), w, (n, n * N_TYPES),
                                     check_invariants=False).coalesce().to_sparse_csr()
    data.adj_typed, data.adj_typed_t = s, st
    data.tcrow, data.tcol, data.tval = s.crow_indices(), s.col_indices(), s.values()
    data.ttcrow, data.ttcol, data.ttval = st.crow_indices(), st.col_indices(), st.values()


def batch_graphs(graphs: list[Data]) -> Data:
    """Prepared graphs as one disjoint graph: features stacked, adjacencies block-diagonal in
    CSR, `batch` (graph id per vertex) and `ptr` (first vertex per graph): what PyG's
    `Batch.from_data_list` builds (a test compares them), written for CSR, where PyG's generic
    collation costs several times more. Each graph's fields are read once, as a dict
    (`Data.to_dict`): PyG's attribute access costs ~1 us a field, most of the collation here."""
    fields = [g.to_dict() for g in graphs]
    sizes = torch.tensor([f["num_nodes"] for f in fields])
    ptr = torch.zeros(len(graphs) + 1, dtype=torch.long)
    ptr[1:] = torch.cumsum(sizes, 0)
    frontier_mask = torch.cat([f["frontier_mask"] for f in fields])
    batch = torch.repeat_interleave(torch.arange(len(graphs)), sizes)
    frontier_row = frontier_mask.nonzero().squeeze(1)
    # beyond PyG's fields, what every pass over the batch reads: each vertex's current-pose row
    # (the head's input), the frontier vertices' rows and graph ids (`masked_frontier_q`)
    out = Data(x=torch.cat([f["x"] for f in fields]),
               adj_t=_block_diagonal([(f["crow"], f["col"], f["val"]) for f in fields], sizes),
               frontier_mask=frontier_mask,
               action_mask=torch.cat([f["action_mask"] for f in fields]),
               batch=batch, ptr=ptr, current_row=torch.repeat_interleave(ptr[:-1], sizes),
               frontier_row=frontier_row, frontier_graph=batch[frontier_row],
               num_nodes=int(ptr[-1]))
    if "adj_typed" in fields[0]:
        out.adj_typed = _block_diagonal([(f["tcrow"], f["tcol"], f["tval"]) for f in fields],
                                        sizes * N_TYPES, sizes)
        out.adj_typed_t = _block_diagonal([(f["ttcrow"], f["ttcol"], f["ttval"])
                                           for f in fields], sizes, sizes * N_TYPES)
    return out


def _block_diagonal(parts: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
                    rows: torch.Tensor, cols: torch.Tensor | None = None) -> torch.Tensor:
    """CSR matrices, given as (crow, col, values) with `rows` rows and `cols` columns each
    (square if None), as one block-diagonal CSR matrix."""
    cols = rows if cols is None else cols
    index = parts[0][0].dtype   # the parts' index type (32 bits from `prepare`), kept
    nnz = torch.tensor([len(v) for _, _, v in parts])
    col_ptr = torch.zeros(len(parts) + 1, dtype=index)
    col_ptr[1:] = torch.cumsum(cols, 0)
    nnz_ptr = torch.zeros(len(parts) + 1, dtype=index)
    nnz_ptr[1:] = torch.cumsum(nnz, 0)
    # row pointers: each matrix's, without its last entry, shifted by the entries before it
    crow = torch.cat([c[:-1] for c, _, _ in parts] + [nnz_ptr[-1:]])
    crow[:-1] += torch.repeat_interleave(nnz_ptr[:-1], rows)
    col = torch.cat([c for _, c, _ in parts]) + torch.repeat_interleave(col_ptr[:-1], nnz)
    shape = (int(rows.sum()), int(col_ptr[-1]))
    with warnings.catch_warnings():  # torch flags its CSR layout as beta, once per process
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, col, torch.cat([v for _, _, v in parts]), shape,
                                       check_invariants=False)


def masked_frontier_q(q: torch.Tensor, batch: Batch | Data) -> tuple[torch.Tensor, torch.Tensor]:
    """Q values of the frontier vertices, -inf where the action mask forbids, and their graph ids.

    Frontier order within a graph equals the action order (the frontier list)."""
    rows = getattr(batch, "frontier_row", None)   # `batch_graphs`: both, computed once
    if rows is not None:
        qf, gid = q.index_select(0, rows), batch.frontier_graph
    else:
        fm = batch.frontier_mask
        qf = q[fm]
        gid = batch.batch[fm] if hasattr(batch, "batch") and batch.batch is not None else \
            torch.zeros(len(qf), dtype=torch.long)
    return torch.where(batch.action_mask, qf, torch.full_like(qf, -torch.inf)), gid


def frontier_offsets(gid: torch.Tensor, n_graphs: int) -> torch.Tensor:
    """Row of each graph's first frontier in the stacked frontier list (graph ids `gid`)."""
    first = torch.zeros(n_graphs, dtype=torch.long)
    first[1:] = torch.cumsum(torch.bincount(gid, minlength=n_graphs), 0)[:-1]
    return first


def greedy_actions(q: torch.Tensor, batch: Batch | Data) -> tuple[torch.Tensor, torch.Tensor]:
    """(action index within each graph's frontier list, its Q) of the masked argmax per graph."""
    qf, gid = masked_frontier_q(q, batch)
    n_graphs = int(gid.max()) + 1 if len(gid) else 0
    best = scatter(qf, gid, dim=0, dim_size=n_graphs, reduce="max")
    first = frontier_offsets(gid, n_graphs)
    idx = torch.arange(len(qf))
    is_best = qf == best[gid]
    # lowest frontier index among ties
    cand = torch.where(is_best, idx, torch.full_like(idx, len(qf)))
    arg = scatter(cand, gid, dim=0, dim_size=n_graphs, reduce="min")
    return arg - first, best


def greedy_action(q: torch.Tensor, graph: Data) -> int:
    """`greedy_actions`' choice for one prepared graph, read in numpy: the first allowed frontier
    of the highest Q (the masked argmax, the lowest frontier index among ties). The same
    comparisons of the same float32 values as the batched scatters, which cost ~0.5 ms a
    decision on one graph; a test compares the two."""
    qf = q.numpy()[graph.frontier_mask.numpy()]
    return int(np.argmax(np.where(graph.action_mask.numpy(), qf, -np.inf)))


def td_targets(reward: torch.Tensor, terminated: torch.Tensor, next_q_online: torch.Tensor,
               next_batch: Batch, next_q_target: torch.Tensor, gamma: torch.Tensor,
               double: bool = True) -> torch.Tensor:
    """r + gamma * Q_target(s', a*) with a* = argmax Q_online(s') (Double DQN) or argmax
    Q_target(s'); no bootstrap through termination (truncation does bootstrap)."""
    pick = next_q_online if double else next_q_target
    a_star, _ = greedy_actions(pick, next_batch)
    qf_t, gid = masked_frontier_q(next_q_target, next_batch)
    value = qf_t[frontier_offsets(gid, len(reward)) + a_star]
    return reward + gamma * (1.0 - terminated) * value


def allowed_vertices(data: Batch | Data) -> torch.Tensor:
    """Vertex mask of the frontiers the action mask allows."""
    allowed = torch.zeros(len(data.frontier_mask), dtype=torch.bool)
    allowed[data.frontier_mask] = data.action_mask
    return allowed


def _graph_mean(h: torch.Tensor, batch: torch.Tensor, n_graphs: int) -> torch.Tensor:
    return scatter(h, batch, dim=0, dim_size=n_graphs, reduce="mean")


def dueling_q(advantage: torch.Tensor, value: torch.Tensor, data: Batch | Data,
              batch: torch.Tensor) -> torch.Tensor:
    """Q = V(graph) + A(vertex) - the mean of A over the graph's allowed frontiers (the
    dueling aggregation over the actions there are; a graph without one keeps A + V)."""
    allowed = allowed_vertices(data).to(advantage.dtype)
    n_graphs = len(value)
    total = scatter(advantage * allowed, batch, dim=0, dim_size=n_graphs, reduce="sum")
    count = scatter(allowed, batch, dim=0, dim_size=n_graphs, reduce="sum").clamp(min=1.0)
    return value[batch] + advantage - (total / count)[batch]


def large_margin_loss(qf: torch.Tensor, gid: torch.Tensor, first: torch.Tensor,
                      expert: torch.Tensor, margin: float) -> torch.Tensor:
    """DQN-from-demonstrations' supervised term, per graph: max_a [Q(a) + margin * (a != a_E)]
    - Q(a_E), a_E the demonstrator's action (frontier index within its graph). `qf` and `gid` are
    `masked_frontier_q`'s output (forbidden frontiers at -inf), `first` each graph's first row."""
    rows = first + expert
    bonus = torch.full_like(qf, margin)
    bonus[rows] = 0.0
    best = scatter(qf + bonus, gid, dim=0, dim_size=len(first), reduce="max")
    return best - qf[rows]


def falling_schedule(value: float, end_fraction: float, step: int, steps: int) -> float:
    """value at step 0, value * end_fraction from `steps` on, linear in between, in this
    multiplicative form (the learning rate's and the margin loss's weight)."""
    frac = min(1.0, step / max(1, steps))
    return value * (1.0 + frac * (end_fraction - 1.0))


def linear_schedule(start: float, end: float, step: int, steps: int) -> float:
    """start at step 0, end from `steps` on, linear in between (epsilon, prioritised replay's
    beta)."""
    frac = min(1.0, step / max(1, steps))
    return start + frac * (end - start)


@torch.no_grad()
def epsilon_greedy(q: nn.Module, state: Data, eps: float, rng: np.random.Generator,
                   explore_guide: float = 0.0, guide: int | None = None) -> int:
    """Epsilon-greedy over the allowed frontiers of one prepared graph. An exploratory decision
    takes `guide` (a heuristic's choice) with probability explore_guide, else a uniform allowed
    frontier; a greedy one the masked argmax of q."""
    allowed = np.flatnonzero(state.action_mask.numpy())
    if rng.uniform() < eps:
        if guide is not None and explore_guide > 0 and rng.uniform() < explore_guide:
            return int(guide)
        return int(allowed[rng.integers(len(allowed))])
    return greedy_action(q(state), state)


# --------------------------------------------------------------------------------------------------
# the network
# --------------------------------------------------------------------------------------------------
def spmm(adj: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """adj @ x for a sparse CSR adj: `torch.sparse.mm`'s kernel and result, called as `addmm`
    with beta = 0 into a fresh output, which skips the zero fill and copy of its output that
    `torch.sparse.mm` adds around the kernel (~40 % of a product on these graphs)."""
    out = torch.empty(adj.shape[0], x.shape[1], dtype=x.dtype)
    return torch.addmm(out, adj, x, beta=0, out=out)


class SymmetricSpMM(torch.autograd.Function):
    """adj @ x for a symmetric sparse adj: the backward pass is adj @ grad, with no transpose of
    the CSR matrix (torch's generic backward transposes it, which costs more than the product)."""

    @staticmethod
    def forward(ctx, adj: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        ctx.adj = adj
        return spmm(adj, x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return None, spmm(ctx.adj, grad)


class SymmetricGCNConv(GCNConv):
    """PyG's GCNConv on a symmetric normalised adjacency (`prepare` builds one): its sparse
    product uses `SymmetricSpMM`. Same parameters, outputs and gradients (a test compares).

    `forward` is GCNConv's own sequence for a prepared sparse adjacency (linear map, sparse
    product, bias) without the message-passing dispatch, which costs a third of a layer on
    these small graphs; `message_and_aggregate` keeps PyG's `propagate` path working too."""

    def forward(self, x: torch.Tensor, adj_t: torch.Tensor) -> torch.Tensor:
        xw = F.linear(x, self.lin.weight)   # PyG's Linear without bias, minus its wrapper
        out = SymmetricSpMM.apply(adj_t, xw) if torch.is_grad_enabled() else spmm(adj_t, xw)
        return out.add_(self.bias) if self.bias is not None else out

    def message_and_aggregate(self, adj_t, x):
        return SymmetricSpMM.apply(adj_t, x)


class TransposedSpMM(torch.autograd.Function):
    """S @ x for a sparse S given with its transpose St: the backward pass is St @ grad (as in
    `SymmetricSpMM`, no transpose of a CSR matrix at run time)."""

    @staticmethod
    def forward(ctx, s: torch.Tensor, st: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        ctx.st = st
        return torch.sparse.mm(s, x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return None, None, torch.sparse.mm(ctx.st, grad)


class TypedGCNConv(nn.Module):
    """A GCN layer that reads the edge types: out = Σ_t Â_t H W_t + b, Â_t the normalised
    adjacency's entries on edges of type t (the self-loops a type of their own, `_add_typed`),
    one weight matrix per type. With every W_t equal it is GCNConv, and it starts so (one Glorot
    draw copied to every type); training can then weigh, say, pose-landmark edges unlike
    frontier-pose ones, which the paper's GCN cannot. Computed as [Â_0 H, ..., Â_T H] W with
    W = [W_0; ...; W_T] stacked: one sparse product, one dense one."""

    def __init__(self, in_channels: int, out_channels: int, types: int = N_TYPES):
        super().__init__()
        self.types, self.out = types, out_channels
        w = torch.empty(out_channels, in_channels)
        nn.init.xavier_uniform_(w)
        self.weight = nn.Parameter(w.repeat(1, types))       # (out, types * in): [W_0 ... W_T]
        self.bias = nn.Parameter(torch.zeros(out_channels))

    def forward(self, x: torch.Tensor, data: Data | Batch) -> torch.Tensor:
        per_type = TransposedSpMM.apply(data.adj_typed, data.adj_typed_t, x)   # (n T, d)
        return F.linear(per_type.view(len(x), -1), self.weight, self.bias)


class QNetwork(nn.Module):
    """GCN layers over the weighted exploration graph (GCNConv, or `TypedGCNConv` with
    `conv="typed"`), then a linear head: one Q per vertex."""

    def __init__(self, p: NetParams):
        super().__init__()
        self.p = p
        dims = [n_inputs(p)] + [p.hidden] * p.layers
        # the symmetric normalisation is done once per graph by `prepare`, so the layers skip it
        self.typed = p.conv == "typed"
        self.convs = nn.ModuleList(
            TypedGCNConv(a, b) if self.typed else SymmetricGCNConv(a, b, normalize=False)
            for a, b in zip(dims[:-1], dims[1:]))
        # every vertex's final embedding is read next to its graph's current-pose embedding, so
        # a frontier's value can depend on the robot's own state however far it hangs
        self.head = nn.Sequential(nn.Linear(2 * p.hidden, p.hidden), nn.ReLU(),
                                  nn.Linear(p.hidden, 1))
        # dueling (Wang et al. 2016): `head` gives the advantages, `value` the graph's value
        # from its current-pose embedding and the mean of every vertex's
        self.value = nn.Sequential(nn.Linear(2 * p.hidden, p.hidden), nn.ReLU(),
                                   nn.Linear(p.hidden, 1)) if p.head == "dueling" else None

    def forward(self, data: Data | Batch) -> torch.Tensor:
        """Q per vertex of a prepared graph or batch of them (`prepare`)."""
        h = data.x
        for conv in self.convs:   # each layer's output is its own tensor: ReLU in place
            h = torch.relu_(conv(h, data if self.typed else data.adj_t))
        batch = getattr(data, "batch", None)
        ptr = getattr(data, "ptr", None)
        first = ptr[:-1] if ptr is not None else torch.zeros(1, dtype=torch.long)
        current = getattr(data, "current_row", None)   # `batch_graphs`: first[batch], once
        if current is not None:
            own = h[current]
        elif batch is None:   # one graph (a decision): its current pose is row 0, no gather
            own = h[:1].expand(len(h), -1)
        else:
            own = h[first[batch]]
        hidden = torch.relu_(F.linear(torch.cat([h, own], 1), self.head[0].weight,
                                      self.head[0].bias))
        out = F.linear(hidden, self.head[2].weight, self.head[2].bias).squeeze(-1)
        if self.value is None:
            return out
        if batch is None:
            batch = torch.zeros(len(h), dtype=torch.long)
        return dueling_q(out, self.value(torch.cat([h[first], _graph_mean(h, batch, len(first))],
                                                   1)).squeeze(-1), data, batch)


# --------------------------------------------------------------------------------------------------
# replay and the learner
# --------------------------------------------------------------------------------------------------
@dataclass
class Transition:
    state: Data               # prepared graphs (`prepare`)
    action: int
    reward: float
    next_state: Data | None   # None only when terminated
    terminated: bool
    gamma: float              # discount over the transition
    guide: int = -1           # the demonstrator's action in `state` (margin loss); -1: none


class NStep:
    """Turns each robot's one-decision transitions into n-decision ones:
    reward r_t + g r_{t+1} + ... + g^(n-1) r_{t+n-1}, next state s_{t+n}, discount g^n, terminated
    if the episode terminated within the n decisions. `push` returns the transitions that are
    complete; `flush` (at the end of an episode) the shorter tails of every robot."""

    def __init__(self, n: int):
        self.n = n
        self.pending: dict[int, list[Transition]] = {}

    def _merge(self, items: list[Transition]) -> Transition:
        reward, discount = 0.0, 1.0
        for t in items:
            reward += discount * t.reward
            discount *= t.gamma
        last = items[-1]
        return Transition(items[0].state, items[0].action, reward, last.next_state,
                          last.terminated, discount, items[0].guide)

    def push(self, robot: int, t: Transition) -> list[Transition]:
        q = self.pending.setdefault(robot, [])
        q.append(t)
        if t.terminated:
            return self._drain(robot)
        if len(q) < self.n:
            return []
        out = self._merge(q)
        q.pop(0)
        return [out]

    def _drain(self, robot: int) -> list[Transition]:
        q = self.pending.pop(robot, [])
        return [self._merge(q[i:]) for i in range(len(q))]

    def flush(self) -> list[Transition]:
        return [t for r in sorted(self.pending) for t in self._drain(r)]


class ReplayBuffer:
    """A ring buffer of transitions; sampling draws from the generator it is given."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.items: list[Transition] = []
        self.pos = 0

    def __len__(self) -> int:
        return len(self.items)

    def add(self, t: Transition) -> None:
        if len(self.items) < self.capacity:
            self.items.append(t)
        else:
            self.items[self.pos] = t
        self.pos = (self.pos + 1) % self.capacity

    def sample(self, n: int, rng: np.random.Generator) -> list[Transition]:
        return [self.items[i] for i in rng.integers(0, len(self.items), size=n)]

    def state_dict(self) -> dict:
        return {"capacity": self.capacity, "items": self.items, "pos": self.pos}

    def load_state_dict(self, d: dict) -> None:
        self.capacity, self.items, self.pos = d["capacity"], d["items"], d["pos"]


class PrioritizedReplay(ReplayBuffer):
    """Proportional prioritised replay (Schaul et al. 2016): transition i is drawn with
    probability p_i^alpha / sum_j p_j^alpha, p_i its last absolute TD error plus `floor` (a new
    transition takes the largest priority so far, so it is replayed at least once soon), and its
    loss is weighted by the importance-sampling weight (N P(i))^-beta / max over the batch. The
    draws come from the generator it is given, so runs repeat exactly."""

    def __init__(self, capacity: int, alpha: float, floor: float = 1e-3):
        super().__init__(capacity)
        self.alpha, self.floor = alpha, floor
        self.scaled = np.zeros(capacity)   # p_i^alpha
        self.top = 1.0                      # the largest priority so far

    def add(self, t: Transition) -> None:
        self.scaled[self.pos] = self.top ** self.alpha
        super().add(t)

    def sample_weighted(self, n: int, rng: np.random.Generator, beta: float
                        ) -> tuple[list[Transition], np.ndarray, np.ndarray]:
        """(transitions, their slots, their importance-sampling weights)."""
        scaled = self.scaled[:len(self.items)]
        prob = scaled / scaled.sum()
        idx = rng.choice(len(self.items), size=n, p=prob)
        w = (len(self.items) * prob[idx]) ** -beta
        return [self.items[i] for i in idx], idx, w / w.max()

    def update_priorities(self, idx: np.ndarray, td: np.ndarray) -> None:
        """Priorities of the slots `idx` (a slot drawn twice keeps its last error)."""
        p = np.abs(td) + self.floor
        self.scaled[idx] = p ** self.alpha
        self.top = max(self.top, float(p.max()))

    def state_dict(self) -> dict:
        return {**super().state_dict(), "scaled": self.scaled.copy(), "top": self.top}

    def load_state_dict(self, d: dict) -> None:
        super().load_state_dict(d)
        self.scaled, self.top = d["scaled"].copy(), d["top"]


@dataclass(frozen=True)
class DQNParams:
    lr: float
    gamma: float
    batch_size: int
    buffer_size: int
    learning_starts: int        # decisions collected before the first update
    train_every: int            # decisions between updates
    target_every: int           # updates between hard target-network syncs
    max_grad_norm: float
    eps_start: float
    eps_end: float
    eps_decay_decisions: int    # linear decay of epsilon over this many decisions
    double: bool
    lr_end_fraction: float = 1.0    # lr falls linearly to lr * this over lr_decay_decisions
    lr_decay_decisions: int = 1
    explore_guide: float = 0.0      # share of exploratory decisions that follow the guide
    n_step: int = 1                 # decisions per stored transition (multi-step targets)
    discount: str = "decision"      # gamma per "decision" or per simulation "step"
    margin_weight: float = 0.0      # weight of the large-margin loss on the guide's actions
    margin: float = 0.1             # its margin, in the learner's (scaled) reward units
    margin_end_fraction: float = 1.0    # its weight falls linearly to this fraction
    prioritized: bool = False       # proportional prioritised replay (`PrioritizedReplay`)
    per_alpha: float = 0.6          # its priority exponent
    per_beta: float = 0.4           # its importance-sampling exponent, rising to 1 over training
    truncation: str = "bootstrap"   # an episode cut at the step limit: "bootstrap" from the
                                    # robots' last states, or "terminal" (nothing after it)


class DQN:
    """Online and target Q-networks, Adam, Huber loss, gradient-norm clipping; with
    `margin_weight` > 0, DQN from demonstrations' large-margin term on the stored guide actions."""

    def __init__(self, net: NetParams, p: DQNParams, seed: int):
        torch.manual_seed(seed)
        self.p = p
        self.q = QNetwork(net)
        self.target = copy.deepcopy(self.q)
        # foreach: one fused step over all parameter tensors (the same arithmetic as the
        # per-tensor loop, which torch picks on CPU by default)
        self.opt = torch.optim.Adam(self.q.parameters(), lr=p.lr, foreach=True)
        self.updates = 0

    def epsilon(self, decisions: int) -> float:
        return linear_schedule(self.p.eps_start, self.p.eps_end, decisions,
                               self.p.eps_decay_decisions)

    def lr(self, decisions: int) -> float:
        return falling_schedule(self.p.lr, self.p.lr_end_fraction, decisions,
                                self.p.lr_decay_decisions)

    def act(self, state: Data, eps: float, rng: np.random.Generator,
            guide: int | None = None) -> int:
        """`epsilon_greedy` with the online network."""
        return epsilon_greedy(self.q, state, eps, rng, self.p.explore_guide, guide)

    @torch.no_grad()
    def greedy(self, state: Data) -> int:
        return greedy_action(self.q(state), state)

    def margin_weight(self, decisions: int) -> float:
        """The large-margin loss's weight at this decision count: margin_weight falling
        linearly to margin_weight * margin_end_fraction over the training decisions."""
        return falling_schedule(self.p.margin_weight, self.p.margin_end_fraction, decisions,
                                self.p.lr_decay_decisions)

    def per_beta(self, decisions: int) -> float:
        """Prioritised replay's importance-sampling exponent: per_beta rising linearly to 1
        over the training decisions (lr_decay_decisions, the whole run)."""
        return linear_schedule(self.p.per_beta, 1.0, decisions, self.p.lr_decay_decisions)

    def update(self, batch: list[Transition], lr: float | None = None,
               weights: np.ndarray | None = None,
               margin_weight: float | None = None) -> tuple[float, np.ndarray]:
        """One gradient step on `batch`: (the loss, the batch's TD errors target - Q(s, a)
        before the step, prioritised replay's new priorities). With importance-sampling
        `weights` the TD loss is their weighted mean; `margin_weight` (default: the params')
        weighs the large-margin loss."""
        if lr is not None:
            for group in self.opt.param_groups:
                group["lr"] = lr
        states = batch_graphs([t.state for t in batch])
        live = [t for t in batch if t.next_state is not None]
        reward = torch.tensor([t.reward for t in batch], dtype=torch.float32)
        term = torch.tensor([float(t.terminated) for t in batch])
        gamma = torch.tensor([t.gamma for t in batch], dtype=torch.float32)
        action = torch.tensor([t.action for t in batch])
        target = reward.clone()
        if live:
            nxt = batch_graphs([t.next_state for t in live])
            idx = torch.tensor([i for i, t in enumerate(batch) if t.next_state is not None])
            with torch.no_grad():
                target[idx] = td_targets(reward[idx], term[idx], self.q(nxt), nxt,
                                         self.target(nxt), gamma[idx], self.p.double)
        qf, gid = masked_frontier_q(self.q(states), states)
        first = frontier_offsets(gid, len(batch))
        q_taken = qf[first + action]
        if weights is None:
            loss = F.smooth_l1_loss(q_taken, target)
        else:
            per_item = F.smooth_l1_loss(q_taken, target, reduction="none")
            loss = (torch.as_tensor(weights, dtype=torch.float32) * per_item).mean()
        mw = self.p.margin_weight if margin_weight is None else margin_weight
        if mw > 0:
            expert = torch.tensor([t.guide for t in batch])
            shown = expert >= 0
            if shown.any():
                per_graph = large_margin_loss(qf, gid, first, expert.clamp(min=0),
                                              self.p.margin)
                loss = loss + mw * per_graph[shown].mean()
        self.opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.q.parameters(), self.p.max_grad_norm, foreach=True)
        self.opt.step()
        self.updates += 1
        if self.updates % self.p.target_every == 0:
            self.target.load_state_dict(self.q.state_dict())
        return float(loss.detach()), (target - q_taken.detach()).numpy().astype(np.float64)

    def state_dict(self) -> dict:
        return {"q": self.q.state_dict(), "target": self.target.state_dict(),
                "opt": self.opt.state_dict(), "updates": self.updates}

    def load_state_dict(self, d: dict) -> None:
        self.q.load_state_dict(d["q"])
        self.target.load_state_dict(d["target"])
        self.opt.load_state_dict(d["opt"])
        self.updates = d["updates"]
