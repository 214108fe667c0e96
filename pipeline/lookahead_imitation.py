"""Can a network learn the lookahead planner's choices from what the team observes? (library
code: no file I/O)

The lookahead planner (`pipeline.headroom`) scores, at each decision it looks ahead, up to three
candidate frontiers by rollouts. Its preferred candidate is a label a learner could imitate (the
one lever of docs/training.md not yet tried, at ~16 core-seconds a label). Before paying for
labels on training maps, this asks whether the labels of the planner's existing runs can be
learned at all: `labelled_decisions` pairs each looked-ahead decision's exploration graph (the
committed episode replayed, `decision_graphs`) with its candidates' rollout scores;
`crossfit_picks` fine-tunes a copy of each given network on the decisions of one half of the
maps (a softmax over the candidates' Q-values, the label the candidate of best mean score) and
asks it on the other half, so every decision's pick comes from a network that never saw its
map's labels nor its futures. The picks are scored by the candidates' rollouts
(`pipeline.analysis.choices.pick_worth`). For reference `reference_picks` gives the planner's
own pick (in hindsight: the futures that chose it also score it) and the constant rule "the
second candidate" (the nearest revisiting frontier, where one is allowed).
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from pipeline.agents.gcn_dqn import batch_graphs, frontier_offsets, prepare
from pipeline.agents.training import load_q
from pipeline.evaluation import EvalTask
from pipeline.lookahead_choices import policy_choices

TARGETS = ("return", "rmse_pose")
EPISODE = ("map_set", "map", "seed")


@dataclass(frozen=True)
class ImitationParams:
    epochs: int = 15        # passes over the training half's decisions
    lr: float = 3e-4        # Adam, from the trained weights
    batch: int = 32
    scale: float = 50.0     # logits = scale x Q (Q is the return x train.dqn.reward_scale 0.02)
    fraction: float = 1.0   # the share of the training half's episodes whose labels are used
    seed: int = 0           # which episodes, and the order of the passes


@dataclass
class LabelledDecision:
    run: str                # the headroom run it comes from
    map_set: str
    map: int
    seed: int
    decision: int
    candidates: list        # frontier indices, nearest frontier's choice first
    returns: np.ndarray     # (candidate, draw): the team's mean return of each rollout
    rmse_pose: np.ndarray   # (candidate, draw): the final pose RMSE of each rollout
    graph: object           # the prepared exploration graph (`prepare`)


class _Recorder:
    """A 'policy' that keeps the exploration graph it is asked at (and picks the first frontier,
    which the replay ignores: `policy_choices` only asks)."""

    def __init__(self):
        self.graphs = []

    def choose(self, obs) -> int:
        self.graphs.append(obs.graph)
        return 0


def decision_graphs(task: EvalTask, script: dict[int, int],
                    candidates: dict[int, list[int]]) -> dict[int, object]:
    """{lookahead decision: the exploration graph the deciding robot saw there} of the committed
    episode (`policy_choices` replays it and checks the candidates)."""
    rec = _Recorder()
    rows = policy_choices(task, script, {"graph": rec}, candidates)
    return {r["decision"]: g for r, g in zip(rows, rec.graphs)}


def labelled_decisions(run: str, rollouts: pd.DataFrame, graphs: dict[tuple, object],
                       net) -> list[LabelledDecision]:
    """One `LabelledDecision` per looked-ahead decision of one headroom run with at least two
    candidates; `graphs`: {(map_set, map, seed, decision): exploration graph}."""
    out = []
    for key, r in rollouts.groupby([*EPISODE, "decision"], sort=True):
        first = r[r["draw"] == r["draw"].min()].sort_values("candidate")
        if len(first) < 2:
            continue
        wide = {m: r.pivot(index="candidate", columns="draw", values=m).sort_index()
                .to_numpy(float) for m in ("return_mean", "rmse_pose")}
        ms, m, s, k = key
        out.append(LabelledDecision(run, ms, int(m), int(s), int(k),
                                    first["frontier"].astype(int).tolist(), wide["return_mean"],
                                    wide["rmse_pose"], prepare(graphs[key], net)))
    return out


def unique_decisions(decisions: list[LabelledDecision]) -> list[LabelledDecision]:
    """The first of each decision met by several runs: runs of one episode seed share their
    first lookahead decision (and the rollouts' noise), and the later ones until they diverge."""
    seen, out = set(), []
    for d in decisions:
        key = (d.map_set, d.map, d.seed, d.decision, tuple(d.candidates),
               d.returns.tobytes(), d.rmse_pose.tobytes())
        if key not in seen:
            seen.add(key)
            out.append(d)
    return out


def candidate_values(d: LabelledDecision, target: str, draws=slice(None)) -> np.ndarray:
    """Each candidate's mean over its `draws` of `target`, larger better (minus the pose RMSE)."""
    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
    return d.returns[:, draws].mean(1) if target == "return" else -d.rmse_pose[:, draws].mean(1)


def split_label_agreement(decisions: list[LabelledDecision], target: str) -> tuple[float, float]:
    """The labels' own noise: how often the candidate of best mean over the even draws is the one
    over the odd draws, and how often two independent labels with those shares would agree."""
    even = np.array([np.argmax(candidate_values(d, target, slice(0, None, 2))) for d in decisions])
    odd = np.array([np.argmax(candidate_values(d, target, slice(1, None, 2))) for d in decisions])
    chance = float(np.dot(np.bincount(even, minlength=3), np.bincount(odd, minlength=3))
                   / len(decisions) ** 2)
    return float(np.mean(even == odd)), chance


def label(d: LabelledDecision, target: str) -> int:
    """The candidate (rank) the planner scored best: the first of equals, as the planner."""
    return int(np.argmax(candidate_values(d, target)))


def candidate_q(q: torch.Tensor, batch, decisions: list[LabelledDecision]) -> torch.Tensor:
    """(decisions, 3) Q-values of each decision's candidates (-inf where it has fewer), from the
    vertex Q-values `q` of `batch_graphs` of their graphs."""
    qf = q.index_select(0, batch.frontier_row)
    first = frontier_offsets(batch.frontier_graph, len(decisions))
    rows = torch.full((len(decisions), 3), -1, dtype=torch.long)
    for i, d in enumerate(decisions):
        rows[i, :len(d.candidates)] = first[i] + torch.as_tensor(d.candidates)
    got = qf[rows.clamp(min=0)]
    return torch.where(rows >= 0, got, torch.full_like(got, -torch.inf))


@torch.no_grad()
def restricted_picks(model: torch.nn.Module, decisions: list[LabelledDecision],
                     chunk: int = 64) -> np.ndarray:
    """The candidate (rank) of largest Q at each decision."""
    out = []
    for i in range(0, len(decisions), chunk):
        part = decisions[i:i + chunk]
        b = batch_graphs([d.graph for d in part])
        out.append(candidate_q(model(b), b, part).argmax(1).numpy())
    return np.concatenate(out) if out else np.zeros(0, dtype=int)


def fine_tune(net, weights: bytes, decisions: list[LabelledDecision], target: str,
              p: ImitationParams) -> torch.nn.Module:
    """A copy of the network `weights` trained to rank the planner's label first among each
    decision's candidates (cross-entropy of scale x Q over the candidates)."""
    model = load_q(net, weights)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=p.lr)
    gen = torch.Generator().manual_seed(p.seed)
    labels = torch.as_tensor([label(d, target) for d in decisions])
    for _ in range(p.epochs):
        order = torch.randperm(len(decisions), generator=gen).tolist()
        for i in range(0, len(order), p.batch):
            idx = order[i:i + p.batch]
            part = [decisions[j] for j in idx]
            b = batch_graphs([d.graph for d in part])
            loss = torch.nn.functional.cross_entropy(p.scale * candidate_q(model(b), b, part),
                                                     labels[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    model.eval()
    return model


def map_folds(decisions: list[LabelledDecision], folds: int = 2) -> np.ndarray:
    """Each decision's fold: its map's position among the maps, in `folds` contiguous blocks."""
    maps = sorted({(d.map_set, d.map) for d in decisions})
    block = {m: i * folds // len(maps) for i, m in enumerate(maps)}
    return np.array([block[(d.map_set, d.map)] for d in decisions])


def episode_subset(decisions: list[LabelledDecision], fraction: float,
                   rng: np.random.Generator) -> list[LabelledDecision]:
    """The decisions of a `fraction` of their episodes (at least one), drawn with `rng`."""
    episodes = sorted({(d.run, d.map_set, d.map, d.seed) for d in decisions})
    n = max(1, int(round(fraction * len(episodes))))
    keep = {episodes[i] for i in rng.permutation(len(episodes))[:n]}
    return [d for d in decisions if (d.run, d.map_set, d.map, d.seed) in keep]


def _pick_rows(decisions, ranks, policy: str) -> list[dict]:
    return [{"run": d.run, "map_set": d.map_set, "map": d.map, "seed": d.seed,
             "decision": d.decision, "policy": policy, "frontier": d.candidates[int(k)],
             "candidate": int(k)} for d, k in zip(decisions, ranks)]


def crossfit_picks(net, weights: dict[int, bytes], decisions: list[LabelledDecision],
                   target: str, p: ImitationParams, folds: int = 2) -> pd.DataFrame:
    """Per decision and network: the candidate the given network ranks first ("seed s, as
    trained") and the one its copy fine-tuned on the other folds' labels (those of `p.fraction`
    of their episodes) ranks first ("seed s, fine-tuned on the labels"); rows as `pick_worth`
    reads them, with the run."""
    fold = map_folds(decisions, folds)
    rows = []
    for s, w in weights.items():
        rows += _pick_rows(decisions, restricted_picks(load_q(net, w), decisions),
                           f"seed {s}, as trained")
        for f in range(folds):
            test = [d for d, g in zip(decisions, fold) if g == f]
            train = episode_subset([d for d, g in zip(decisions, fold) if g != f],
                                   p.fraction, np.random.default_rng([p.seed, s, f]))
            model = fine_tune(net, w, train, target, p)
            rows += _pick_rows(test, restricted_picks(model, test),
                               f"seed {s}, fine-tuned on the labels")
    return pd.DataFrame(rows)


def reference_picks(decisions: list[LabelledDecision], target: str) -> pd.DataFrame:
    """The planner's own pick (its label, in hindsight) and the constant second candidate."""
    return pd.DataFrame(
        _pick_rows(decisions, [label(d, target) for d in decisions],
                   "lookahead (its own pick, in hindsight)")
        + _pick_rows(decisions, [1] * len(decisions), "always the second candidate"))
