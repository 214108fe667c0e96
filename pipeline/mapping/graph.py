"""The exploration graph of one decision (the paper's §III-C), as numpy arrays: the learned policy
turns it into tensors (`pipeline.agents.gcn_dqn.prepare`), so the simulator never imports torch.

Vertices, in this order: the deciding robot's current pose (row 0); historical poses (keyframes
of the robot and of the teammates it knows, each teammate's newest known pose included);
landmarks it knows; frontiers. Features per vertex (v_dist, v_trace, v_type):
  v_dist  = Euclidean distance to the current pose,
  v_trace = trace of the vertex covariance (SLAM marginal for poses and landmarks; the nearest
            virtual-map cell's for frontiers),
  v_type  = 1 current pose, 2 frontier, 3 any other vertex.
Edges, undirected (both directions stored), weighted by the Euclidean distance between their ends:
  0 adjacent poses of one robot, 1 pose-landmark (the keyframe nearest the observing pose),
  2 exploration frontier - current pose, 3 revisiting frontier - its landmark,
  4 rendezvous frontier - current pose.
"""

from dataclasses import dataclass, field

import numpy as np

from pipeline.geometry import norms
from pipeline.mapping.frontiers import EXPLORATION, RENDEZVOUS, REVISIT, Frontiers

TYPE_CURRENT, TYPE_FRONTIER, TYPE_OTHER = 1, 2, 3
EDGE_POSE_POSE, EDGE_POSE_LANDMARK, EDGE_EXPLORE, EDGE_REVISIT, EDGE_RENDEZVOUS = range(5)
N_EDGE_TYPES = 5


@dataclass(frozen=True)
class ExplorationGraph:
    """One decision's graph: N vertices (the module docstring's order), E directed edges (each
    undirected edge in both directions), F frontiers (the last F vertices, in action order)."""
    x: np.ndarray              # (N, 3) float: v_dist (m), v_trace (m^2), v_type
    edge_index: np.ndarray     # (2, E) int64: source and target vertex
    edge_weight: np.ndarray    # (E,) float: edge length, m
    edge_type: np.ndarray      # (E,) int64: EDGE_* of each edge
    pos: np.ndarray            # (N, 2) vertex positions, m (world frame, estimated)
    frontier_mask: np.ndarray  # (N,) bool: frontier vertices
    landmark_mask: np.ndarray  # (N,) bool: known-landmark vertices
    action_mask: np.ndarray    # (F,) bool: frontiers the action mask allows
    frontier_kind: np.ndarray  # (F,) int64: EXPLORATION, REVISIT or RENDEZVOUS
    # (2,) where the episode stands at the decision: the share of the step budget the team has
    # used and the deciding robot's exploration ratio; set by the environment
    # (`TeamEnv.observe`), zeros where none is known. Only `features: clock` reads it.
    progress: np.ndarray = field(default_factory=lambda: np.zeros(2))

    @property
    def num_nodes(self) -> int:
        return len(self.x)


@dataclass
class GraphInput:
    current: np.ndarray                   # (3,) the deciding robot's current pose estimate
    current_trace: float
    trajectories: list[np.ndarray]        # per robot it knows: (k, 2) keyframes, oldest first;
    traces: list[np.ndarray]              # (k,) their covariance traces
    own: int                              # index into `trajectories` of the deciding robot
    landmark_ids: np.ndarray              # (m,)
    landmark_xy: np.ndarray               # (m, 2)
    landmark_trace: np.ndarray            # (m,)
    pose_landmark: np.ndarray             # (e, 3): trajectory index, keyframe row, landmark row
    frontiers: Frontiers


def build_graph(g: GraphInput) -> ExplorationGraph:
    cur = np.asarray(g.current[:2], float)
    offsets = np.cumsum([1] + [len(t) for t in g.trajectories])
    n_pose = int(offsets[-1])
    m = len(g.landmark_xy)
    F = len(g.frontiers)
    lm0, fr0 = n_pose, n_pose + m
    N = fr0 + F

    xy = np.concatenate([cur[None], *[t.reshape(-1, 2) for t in g.trajectories],
                         g.landmark_xy.reshape(-1, 2), g.frontiers.xy.reshape(-1, 2)])
    trace = np.concatenate([[g.current_trace], *g.traces, g.landmark_trace,
                            np.einsum("kii->k", g.frontiers.cov)])
    vtype = np.full(N, TYPE_OTHER)
    vtype[0] = TYPE_CURRENT
    vtype[fr0:] = TYPE_FRONTIER

    src, dst, etype = [], [], []

    def add(a, b, t):
        a, b = np.atleast_1d(a), np.atleast_1d(b)
        src.append(a)
        dst.append(b)
        etype.append(np.full(len(a), t))

    for k, t in enumerate(g.trajectories):
        rows = np.arange(offsets[k], offsets[k + 1])
        if len(rows) > 1:
            add(rows[:-1], rows[1:], EDGE_POSE_POSE)
        if k == g.own and len(rows):
            add(rows[-1], 0, EDGE_POSE_POSE)  # the newest keyframe to the current pose
    if len(g.pose_landmark):
        pl = np.asarray(g.pose_landmark)
        add(offsets[pl[:, 0]] + pl[:, 1], lm0 + pl[:, 2], EDGE_POSE_LANDMARK)
    fr = fr0 + np.arange(F)
    kind = g.frontiers.kind
    add(fr[kind == EXPLORATION], np.zeros((kind == EXPLORATION).sum(), int), EDGE_EXPLORE)
    add(fr[kind == RENDEZVOUS], np.zeros((kind == RENDEZVOUS).sum(), int), EDGE_RENDEZVOUS)
    rv = kind == REVISIT
    if rv.any():
        row_of = {int(j): i for i, j in enumerate(g.landmark_ids)}
        add(fr[rv], lm0 + np.array([row_of[int(j)] for j in g.frontiers.owner[rv]]),
            EDGE_REVISIT)

    s = np.concatenate(src).astype(np.int64)
    d = np.concatenate(dst).astype(np.int64)
    et = np.concatenate(etype).astype(np.int64)
    w = norms(xy[s] - xy[d])
    x = np.column_stack([norms(xy - cur), trace, vtype])
    mask = np.zeros(N, bool)
    mask[fr0:] = True
    landmarks = np.zeros(N, bool)
    landmarks[lm0:fr0] = True
    return ExplorationGraph(
        x=x, edge_index=np.stack([np.r_[s, d], np.r_[d, s]]), edge_weight=np.r_[w, w],
        edge_type=np.r_[et, et], pos=xy, frontier_mask=mask, landmark_mask=landmarks,
        action_mask=np.asarray(g.frontiers.allowed, bool),
        frontier_kind=np.asarray(g.frontiers.kind, np.int64))
