"""The evaluation grid and one evaluation episode (library code: no file I/O).

`grid(cfg, map_sets)` lists the episodes: the base cell (every method in evaluate.methods, the
default team size, perfect communication, the main map set) plus every cell of every sweep, each
on every map of its set and every evaluation seed, without duplicates, in a fixed order.

The episode seed depends only on (map set, map, seed index), so every method, team size and
communication setting sees the same starts and the same noise streams on a given map and seed:
comparisons are paired. `run_task` never raises: an episode that fails is returned as a row with
`why = "error: ..."` and no metrics.
"""

import copy
import dataclasses
import functools
import traceback
from dataclasses import dataclass

import numpy as np
import torch

from pipeline import methods
from pipeline.agents.baselines import nearest_exploration
from pipeline.agents.gcn_dqn import NetParams
from pipeline.agents.training import episode_error, load_q
from pipeline.config import CommSetting, Config, NoiseSetting, SimConfig
from pipeline.sim.episode import TeamEnv
from pipeline.sim.reward import RewardParams
from pipeline.sim.rollout import run_episode
from pipeline.sim.world import MapSpec

PERFECT = CommSetting("perfect", 0.0, 0.0, 0)
PAPER_NOISE = "paper"   # the sim section's own noise
NO_COMM = CommSetting("none", 0.0, 1.0, 0)


@dataclass(frozen=True)
class EvalTask:
    method: str
    map_set: str
    map_index: int
    seed_index: int
    episode_seed: int
    team_size: int
    comm: CommSetting
    noise: NoiseSetting | None     # None: the sim section's own noise ("paper")
    world: MapSpec
    sim: SimConfig
    reward: RewardParams
    net: NetParams
    weights: bytes | tuple | None  # the learned policy's state_dict, serialised (an ensemble:
    #                                one per training seed, in train.seeds' order)
    params: tuple = ()             # the planner's constants, (name, value) pairs
    train_seed: int | None = None  # the learned policy's training seed

    @property
    def noise_name(self) -> str:
        return PAPER_NOISE if self.noise is None else self.noise.name

    @property
    def episode_id(self) -> str:
        """The episode's id in episodes.csv and decisions.csv."""
        eid = (f"{self.method}|{self.map_set}|{self.map_index}|{self.seed_index}|"
               f"{self.team_size}|{self.comm.name}|{self.noise_name}")
        return eid if self.train_seed is None else f"{eid}|t{self.train_seed}"


def episode_seed(base_seed: int, map_set: str, map_index: int, seed_index: int) -> int:
    set_id = int.from_bytes(map_set.encode()[:8].ljust(8, b"\0"), "little")
    return int(np.random.SeedSequence([base_seed, set_id, map_index, seed_index])
               .generate_state(1, np.uint32)[0])


def cells(cfg: Config) -> list[tuple[str, int, str, str, str]]:
    """(method, team size, comm name, map set, noise name) of the grid's cells, base cell
    first."""
    return list(extents(cfg))


def extents(cfg: Config) -> dict[tuple[str, int, str, str, str], tuple[int, int]]:
    """{cell: (episode seeds per map, training seeds)} in the grid's order, base cell first:
    the base cell runs evaluate.seeds and every training seed; a sweep's cells what the sweep
    asks for (0 = the same), the most of all the sweeps naming a cell."""
    ev = cfg.evaluate
    everything = (ev.seeds, len(cfg.train.seeds))
    out: dict = {(m, cfg.sim.team_size, "perfect", "main", PAPER_NOISE): everything
                 for m in ev.methods}
    for sw in ev.sweeps:
        extent = (sw.seeds or ev.seeds, min(sw.train_seeds or everything[1], everything[1]))
        for nz in sw.noises:
            for ms in sw.map_sets:
                for c in sw.comms:
                    for n in sw.team_sizes:
                        for m in sw.methods:
                            old = out.get((m, n, c, ms, nz), (0, 0))
                            out[(m, n, c, ms, nz)] = (max(old[0], extent[0]),
                                                      max(old[1], extent[1]))
    return out


def grid(cfg: Config, map_sets: dict[str, list[MapSpec]], weights: dict[int, bytes] | None,
         rp: RewardParams, net: NetParams) -> list[EvalTask]:
    """The grid's episodes; a learned method runs once per training seed in `weights`
    ({seed: state_dict bytes}), on the same episodes."""
    comms = {"perfect": PERFECT, **{c.name: c for c in cfg.evaluate.comm_settings}}
    noises = {PAPER_NOISE: None, **{nz.name: nz for nz in cfg.evaluate.noise_settings}}
    tasks = []
    for (method, n, comm, ms, nz), (n_seeds, n_train) in extents(cfg).items():
        policies = [(t, weights[t]) for t in cfg.train.seeds[:n_train] if t in (weights or {})] \
            if methods.is_learned(method) else [(None, None)]
        if method in methods.ENSEMBLES:   # one policy of every seed's network
            policies = [(None, tuple(w for _, w in policies))] if policies else []
        setting = NO_COMM if method in methods.NO_COMMUNICATION else comms[comm]
        params = tuple(sorted(methods.planner_params(method, cfg.planners).items()))
        for world in map_sets[ms]:
            for s in range(n_seeds):
                for train_seed, w in policies:
                    tasks.append(EvalTask(
                        method=method, map_set=ms, map_index=world.index, seed_index=s,
                        episode_seed=episode_seed(cfg.evaluate.base_seed, ms, world.index, s),
                        team_size=n, comm=setting, noise=noises[nz], world=world, sim=cfg.sim,
                        reward=rp, net=net, weights=w, train_seed=train_seed, params=params))
    return tasks


@functools.lru_cache(maxsize=8)
def evaluation_network(net: NetParams, weights: bytes):
    """The Q-network of `weights`, built once per process and shared by its evaluation episodes
    (greedy, never trained: building PyG's layers costs ~40 ms, as much as a short episode's
    decisions)."""
    return load_q(net, weights)


def make_policy(task: EvalTask):
    if methods.is_learned(task.method):
        if task.weights is None:
            raise ValueError(f"method {task.method} needs trained weights")
        if task.method in methods.ENSEMBLES:
            return methods.build(task.method,
                                 q=[evaluation_network(task.net, w) for w in task.weights])
        return methods.build(task.method, q=evaluation_network(task.net, task.weights),
                             params=dict(task.params))
    return methods.build(task.method, seed=task.episode_seed, params=dict(task.params))


def sim_for(task: EvalTask) -> SimConfig:
    """The simulation config of a task: its team size, communication and noise setting."""
    c, nz = task.comm, task.noise
    sim = dataclasses.replace(task.sim, team_size=task.team_size, comms=dataclasses.replace(
        task.sim.comms, range=c.range, drop=c.drop, delay=c.delay))
    if nz is not None:
        sim = dataclasses.replace(sim, noise=dataclasses.replace(
            sim.noise, per_bound=nz.per_bound, clip=nz.clip, translation=nz.translation))
    return sim


def run_task(task: EvalTask, policy_factory=make_policy) -> tuple[dict, list[dict]]:
    """One evaluation episode: (its row for episodes.csv, its rows for decisions.csv)."""
    row = {"method": task.method, "map_set": task.map_set, "map": task.map_index,
           "seed": task.seed_index, "episode_seed": task.episode_seed,
           "team_size": task.team_size, "comm": task.comm.name, "noise": task.noise_name,
           "train_seed": task.train_seed}
    eid = row["episode_id"] = task.episode_id
    try:
        torch.set_num_threads(1)
        policy = policy_factory(task)
        env = TeamEnv(task.world, sim_for(task))
        nearest: list[bool] = []   # per decision: the choice nearest frontier makes there too
        s = run_episode(env, policy, seed=task.episode_seed, rp=task.reward, keep_records=True,
                        on_decision=lambda _env, obs, action, _k: nearest.append(
                            action == nearest_exploration(obs.frontiers, obs.pose)))
    except Exception as err:  # recorded, never raised: a failed episode is a row, not a gap
        last = traceback.extract_tb(err.__traceback__)[-1]
        row.update({"why": f"{episode_error(err)} "
                           f"({last.filename.rsplit('/', 1)[-1]}:{last.lineno})",
                    "success": False, "failed": True})
        return row, []
    dec_ms = [r["decision_ms"] for r in s.records]
    row.update({
        "exploration_ratio": s.eta, "rmse_pose": s.rmse_pose, "rmse_landmark": s.rmse_landmark,
        "sigma_max_robot": float(s.sigma.max()), "distance_total": float(s.distance.sum()),
        "distance_max": float(s.distance.max()), "steps": s.steps, "decisions": s.decisions,
        "success": s.why == "explored", "why": s.why, "failed": False,
        "return_mean": float(s.returns.mean()),
        "decision_ms": float(np.mean(dec_ms)) if dec_ms else float("nan"),
    })
    records = [{"episode_id": eid, "method": task.method, **r, "nearest_choice": same}
               for r, same in zip(s.records, nearest, strict=True)]
    return row, records


@dataclass
class Snapshot:
    """What a figure of one decision needs: the deciding robot's virtual map and the team's
    estimated trajectories and landmarks, its pose and the goal it chose."""
    decision: int
    robot: int
    step: int
    vm: object
    landmarks: np.ndarray
    trajectories: list
    pose: np.ndarray
    goal: np.ndarray
    kind: int


def replay(task: EvalTask, decisions: set[int]) -> dict[int, Snapshot]:
    """Re-run an evaluation episode (deterministic) and snapshot the given decisions."""
    torch.set_num_threads(1)
    snaps: dict[int, Snapshot] = {}

    def capture(env: TeamEnv, obs, action: int, k: int) -> None:
        if k in decisions:
            poses, lms = env.knowledge.slam.estimate()
            snaps[k] = Snapshot(
                decision=k, robot=obs.robot, step=env.t,
                vm=copy.deepcopy(env.knowledge.maps[obs.robot]),
                landmarks=np.array([lms[j] for j in sorted(lms)]).reshape(-1, 2),
                trajectories=[p[:, :2].copy() for p in poses], pose=obs.pose.copy(),
                goal=obs.frontiers.xy[action].copy(), kind=int(obs.frontiers.kind[action]))

    run_episode(TeamEnv(task.world, sim_for(task)), make_policy(task), seed=task.episode_seed,
                rp=task.reward, on_decision=capture)
    return snaps
