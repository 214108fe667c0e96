"""`make bench`: the performance benchmark, every ratio measured in one run.

Rows (name, value, unit, target, note):
  - simulator + SLAM: robot-steps per second of a 3-robot, 300-step episode on paper map 0 with a
    fixed goal sequence, beside the SLAM-only floor (the same factors replayed into a bare iSAM2)
    measured in the same run; the ratio is our time over the floor's. The virtual-map update,
    timed separately in the same episode, is not part of this row. The same episode under 50 %
    message drops with one SLAM estimator per robot, against one joint graph.
  - covariances at decision time for every pose and landmark of that episode's final graph: one
    `marginalCovariance` per variable from iSAM2, against a joint `gtsam.Marginals`.
  - virtual-map update per team step, and the exploration graph (with its covariances, virtual-map
    refresh and frontiers) per decision, on a nearest-frontier episode of paper map 0, decisions
    between steps 100 and 200 (the mid-episode state).
  - decision cost of every method (graph + choice, covariances recomputed each time) on a
    mid-episode state; the EM planner's closed-form prediction against rebuilding iSAM2 and
    Marginals per candidate;
  - training: epsilon-greedy collection with 1 and 2 workers (warm pools), DQN updates per
    second, end-to-end training decisions per second with 1 and 2 workers (warm pools: the
    pool's start, a few seconds once per training, is not throughput);
  - episodes per second of a small evaluation grid and each method's decision time in it.

Everything runs on one thread per process: torch is set to one thread and the gtsam wheel has no
TBB.
"""

import dataclasses
import statistics
import time

import numpy as np

from pipeline.agents.baselines import nearest_exploration
from pipeline.config import Config, with_seed
from pipeline.mapping.slam import landmark_key, pose_key, replay
from pipeline.sim.episode import TeamEnv
from pipeline.sim.world import generate_map

BENCH_SEED = 12345
BENCH_STEPS = 300
BENCH_TEAM = 3


def _goal_sequence(world, n_robots: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """`count` free goals per robot, fixed by the seed: (n_robots, count, 2)."""
    band = world.boundary_band
    goals = np.empty((n_robots, count, 2))
    for r in range(n_robots):
        k = 0
        while k < count:
            g = rng.uniform(band, world.size - band, size=2)
            if world.obstacle_clearance(g) > 1.0:
                goals[r, k] = g
                k += 1
    return goals


def _bench_env(cfg: Config, record: bool, drop: float = 0.0,
               estimation: str = "auto") -> TeamEnv:
    maps_cfg = dataclasses.replace(cfg.maps, robots=max(cfg.maps.robots, BENCH_TEAM))
    world = generate_map(maps_cfg, 0)
    sim = dataclasses.replace(
        cfg.sim, team_size=BENCH_TEAM,
        episode=dataclasses.replace(cfg.sim.episode, max_steps=BENCH_STEPS, sigma_max=1e9,
                                    eta_min=1.0),
        comms=dataclasses.replace(cfg.sim.comms, drop=drop))
    return TeamEnv(world, sim, record_slam=record, time_maps=True, estimation=estimation)


def run_nf_episode(cfg: Config):
    """Nearest-frontier episode on paper map 0; (env, observe seconds of mid-episode decisions)."""
    env = _bench_env(cfg, record=False)
    ready, _ = env.reset(seed=BENCH_SEED)
    seconds = []
    while True:
        goals = {}
        for r in ready:
            t0 = time.perf_counter()
            obs = env.observe(r)
            if 100 <= env.t <= 200:
                seconds.append(time.perf_counter() - t0)
            goals[r] = obs.frontiers.xy[nearest_exploration(obs.frontiers, obs.pose)]
        ready, term, trunc, _ = env.step(goals)
        if term or trunc:
            return env, seconds


def run_episode(cfg: Config, record: bool = True, drop: float = 0.0, estimation: str = "auto"):
    """A 3-robot, 300-step episode on paper map 0 with a fixed goal sequence; returns the env."""
    env = _bench_env(cfg, record, drop, estimation)
    goals = _goal_sequence(env.world, BENCH_TEAM, 200, np.random.default_rng(BENCH_SEED))
    nxt = [0] * BENCH_TEAM
    ready, _ = env.reset(seed=BENCH_SEED)
    while True:
        assign = {}
        for r in ready:
            assign[r] = goals[r, nxt[r]]
            nxt[r] += 1
        ready, term, trunc, _ = env.step(assign)
        if term or trunc:
            return env


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def rows(cfg: Config) -> list[tuple[str, float, str, str, str]]:
    repeats = cfg.bench.repeats
    out = []
    envs = []
    t_all = _median_time(lambda: envs.append(run_episode(cfg)), repeats)
    env = envs[-1]
    t_maps = statistics.median([sum(e.knowledge.map_seconds) for e in envs])
    t_sim = t_all - t_maps
    steps = BENCH_TEAM * env.t
    t_floor = _median_time(lambda: replay(env.knowledge.slam.updates, env.slam_params), repeats)
    out.append(("sim+SLAM episode", steps / t_sim, "robot-steps/s", ">= 1000", ""))
    out.append(("SLAM-only floor (replay)", steps / t_floor, "robot-steps/s", "", ""))
    out.append(("sim+SLAM / floor time", t_sim / t_floor, "x", "<= 3", ""))
    out.append(("sim+SLAM per team step", 1e3 * t_sim / env.t, "ms", "", ""))
    # the same episode under 50 % message drops: one estimator per robot against one joint
    # graph (virtual maps included in both)
    t_per = _median_time(lambda: run_episode(cfg, False, 0.5, "auto"), repeats)
    t_joint = _median_time(lambda: run_episode(cfg, False, 0.5, "joint"), repeats)
    out.append(("drop50 episode, per-robot SLAM", 1e3 * t_per / BENCH_STEPS, "ms/step", "", ""))
    out.append(("drop50 episode, joint SLAM", 1e3 * t_joint / BENCH_STEPS, "ms/step", "", ""))
    out.append(("drop50 per-robot / joint time", t_per / t_joint, "x", "<= 3.5", ""))

    slam = env.knowledge.slam
    keys = [pose_key(r, i) for r in range(slam.n) for i in range(slam.n_poses[r])]
    keys += [landmark_key(j) for j in sorted(slam.landmarks)]

    def per_key():
        for k in keys:
            slam.isam.marginalCovariance(k)

    def joint():
        m = slam.marginals()
        for k in keys:
            m.marginalCovariance(k)

    t_key = _median_time(per_key, repeats)
    t_joint = _median_time(joint, repeats)
    out.append((f"all {len(keys)} covariances, iSAM2 per key", 1e3 * t_key, "ms", "", ""))
    out.append((f"all {len(keys)} covariances, joint Marginals", 1e3 * t_joint, "ms", "",
                f"{t_joint / t_key:.2f}x the per-key time"))

    nf_env, obs_seconds = run_nf_episode(cfg)
    map_ms = 1e3 * np.array(nf_env.knowledge.map_seconds)
    out.append(("virtual-map update per team step, median", float(np.median(map_ms)), "ms",
                "<= 0.5", f"mean {map_ms.mean():.3f} ms"))
    obs_ms = 1e3 * np.array(obs_seconds)
    out.append(("exploration graph per decision, median", float(np.median(obs_ms)), "ms", "<= 3",
                f"p95 {np.percentile(obs_ms, 95):.2f} ms, {len(obs_ms)} decisions"))
    return out


def rebuild_prediction(env, obs) -> np.ndarray:
    """The predecessor's way to predict each candidate's arrival covariance: a fresh iSAM2 over
    all factors plus virtual odometry and landmark factors at every waypoint of the path, then
    Marginals."""
    import gtsam

    from pipeline.mapping.slam import landmark_key, pose_key
    slam, r = env.knowledge.slam, obs.robot
    base_graph = slam.isam.getFactorsUnsafe()
    base_values = slam.isam.calculateEstimate()
    out = []
    for f in obs.frontiers.xy:
        graph = gtsam.NonlinearFactorGraph(base_graph)
        values = gtsam.Values(base_values)
        d = f - obs.pose[:2]
        n = max(1, int(np.ceil(np.linalg.norm(d))))
        th = float(np.arctan2(d[1], d[0]))
        prev = pose_key(r, slam.n_poses[r] - 1)
        x = values.atPose2(prev)
        lms = {j: values.atPoint2(landmark_key(j)) for j in slam.landmarks}
        for k in range(n):
            key = pose_key(r, slam.n_poses[r] + k)
            nxt = gtsam.Pose2(x.x() + np.cos(th), x.y() + np.sin(th), th)
            graph.add(gtsam.BetweenFactorPose2(prev, key, x.between(nxt),
                                               slam.noise.odometry(1.0)))
            values.insert(key, nxt)
            prev, x = key, nxt
            # the landmarks in range of every waypoint, as the predecessor's EM does
            for j, p in lms.items():
                if np.hypot(p[0] - x.x(), p[1] - x.y()) <= obs.sensor_range:
                    graph.add(gtsam.BearingRangeFactor2D(prev, landmark_key(j), x.bearing(p),
                                                         x.range(p), slam.noise.bearing_range))
        isam = gtsam.ISAM2()
        isam.update(graph, values)
        out.append(gtsam.Marginals(isam.getFactorsUnsafe(), isam.calculateEstimate())
                   .marginalCovariance(prev))
    return np.array(out)


def policy_rows(cfg: Config, repeats: int) -> list[tuple]:
    """Decision cost of every method on one mid-episode state, learner throughput, and the
    EM planner against rebuilding iSAM2 and Marginals per candidate."""
    import torch

    from pipeline.agents.baselines import CostUtility, NearestFrontier, RandomFrontier
    from pipeline.agents.em import EMPlanner
    from pipeline.agents.gcn_dqn import DQN
    from pipeline.agents.training import GreedyPolicy, dqn_params, net_params
    from pipeline.methods import planner_params

    env = _bench_env(cfg, record=False)
    ready, _ = env.reset(seed=BENCH_SEED)
    nf = NearestFrontier()
    while env.t < 150:  # a mid-episode state: nearest-frontier goals until step 150
        goals = {}
        for r in ready:
            obs = env.observe(r)
            goals[r] = obs.frontiers.xy[nf.choose(obs)]
        ready, term, trunc, _ = env.step(goals)
        if term or trunc:
            break
    out = []
    dqn = DQN(net_params(cfg), dqn_params(cfg), seed=0)
    learned = GreedyPolicy(dqn.q)
    methods = [("learned", learned), ("nearest", nf), ("random", RandomFrontier(0)),
               ("cost_utility", CostUtility(**planner_params("cost_utility", cfg.planners))),
               ("em", EMPlanner(**planner_params("em", cfg.planners)))]
    for name, pol in methods:
        times = []
        for _ in range(max(5, 5 * repeats)):
            env.knowledge.forget_covariances()  # a fresh decision each time: no reuse
            t0 = time.perf_counter()
            obs = env.observe(0)
            pol.choose(obs)
            times.append(time.perf_counter() - t0)
        ms = 1e3 * np.array(times)
        target = "<= 5" if name == "learned" else ""
        out.append((f"decision {name} (graph + choice), median", float(np.median(ms)), "ms",
                    target, f"p95 {np.percentile(ms, 95):.2f} ms"))
    obs = env.observe(0)
    em = EMPlanner(**planner_params("em", cfg.planners))
    t_em = _median_time(lambda: em.choose(obs), max(3, repeats))
    t_rebuild = _median_time(lambda: rebuild_prediction(env, obs), 1)
    out.append((f"EM prediction, {len(obs.frontiers)} candidates", 1e3 * t_em, "ms", "", ""))
    out.append(("rebuild iSAM2 + Marginals per candidate", 1e3 * t_rebuild, "ms", "", ""))
    out.append(("rebuild / EM time", t_rebuild / t_em, "x", ">= 10", ""))

    out += training_rows(cfg, repeats)
    torch.set_num_threads(1)
    return out


BENCH_EPISODES = 8        # collected per measurement (two rounds of the default 4)
BENCH_DECISIONS = 2000    # end-to-end training runs (the first learning_starts have no updates)


def training_rows(cfg: Config, repeats: int) -> list[tuple]:
    """Training throughput: collection with 1 and 2 workers, learner updates, end to end."""
    import tempfile
    from pathlib import Path

    from pipeline.agents.training import ActorTask, Trainer, collect_episode
    from pipeline.parallel import LocalExecutor
    from pipeline.stages.train import train

    one = with_seed(cfg, cfg.train.seeds[0])
    tr = Trainer(one, one.train.seeds[0])
    tasks = [ActorTask(one, tr.seed, e, 0.3, tr.published) for e in range(BENCH_EPISODES)]
    out, rates = [], {}
    for workers in (1, 2):
        with LocalExecutor(workers) as ex:
            ex.map(collect_episode, tasks[:workers])          # start the pool: not timed
            t0 = time.perf_counter()
            res = ex.map(collect_episode, tasks)
            dt = time.perf_counter() - t0
        n = sum(len(r.transitions) for r in res)
        rates[workers] = n / dt
        out.append((f"collection, {workers} worker(s)", n / dt, "decisions/s", "",
                    f"{len(tasks)} epsilon-greedy episodes, {n} decisions"))
    out.append(("collection 2 / 1 workers", rates[2] / rates[1], "x", ">= 1.8", ""))
    tr.absorb(res)
    rng = np.random.default_rng(0)
    batch = tr.p.batch_size

    def updates():
        return [tr.dqn.update(tr.buffer.sample(batch, rng)) for _ in range(20)]
    updates()   # warm: the first updates allocate what the later ones reuse
    t_upd = _median_time(updates, repeats) / 20
    nodes = np.mean([t.state.num_nodes for t in tr.buffer.items])
    out.append((f"DQN update (batch {batch})", 1.0 / t_upd, "updates/s", ">= 125",
                f"{1e3 * t_upd:.1f} ms; graphs of {nodes:.0f} vertices"))
    ends = {}
    for workers in (1, 2):
        run = dataclasses.replace(one, train=dataclasses.replace(
            one.train, decisions=BENCH_DECISIONS, workers=workers))
        with tempfile.TemporaryDirectory() as work, LocalExecutor(workers) as ex:
            ex.map(collect_episode, tasks[:workers])          # start the pool: not timed
            t0 = time.perf_counter()
            done = train(run, Path(work), progress=False, executor=ex)
            dt = time.perf_counter() - t0
        ends[workers] = done.decisions / dt
        out.append((f"training end to end, {workers} worker(s)", ends[workers], "decisions/s",
                    ">= 150" if workers == 2 else "",
                    f"{done.decisions} decisions, {done.dqn.updates} updates, overlap "
                    f"{run.train.overlap}, warm pool, checkpoints included"))
    out.append(("training end to end 2 / 1 workers", ends[2] / ends[1], "x", ">= 1.8", ""))
    return out


def grid_rows(cfg: Config) -> list[tuple]:
    """Episodes per second of a small evaluation grid (3 paper maps, every method), one worker."""
    from pipeline.agents.training import net_params, reward_params
    from pipeline.evaluation import grid, run_task
    from pipeline.parallel import LocalExecutor
    sets = {"main": [generate_map(cfg.maps, k) for k in range(3)]}
    small = dataclasses.replace(cfg, evaluate=dataclasses.replace(cfg.evaluate, sweeps=[]))
    import io

    import torch

    from pipeline.agents.gcn_dqn import QNetwork
    buf = io.BytesIO()
    torch.save(QNetwork(net_params(cfg)).state_dict(), buf)
    tasks = grid(small, sets, {small.train.seeds[0]: buf.getvalue()}, reward_params(cfg),
                 net_params(cfg))
    t0 = time.perf_counter()
    res = LocalExecutor(1).map(run_task, tasks)
    dt = time.perf_counter() - t0
    out = [("evaluation grid, one worker", len(tasks) / dt, "episodes/s", "",
            f"{len(tasks)} episodes")]
    for m in small.evaluate.methods:
        ms = [row["decision_ms"] for row, _ in res if row["method"] == m]
        out.append((f"grid decision time {m}, mean", float(np.mean(ms)), "ms", "", ""))
    return out


def format_rows(rows_: list[tuple]) -> str:
    lines = [f"{'benchmark':<44} {'value':>12} {'unit':<14} {'target':<8} note",
             "-" * 92]
    for name, value, unit, target, note in rows_:
        lines.append(f"{name:<44} {value:>12.3f} {unit:<14} {target:<8} {note}")
    return "\n".join(lines)


def main(cfg: Config) -> int:
    import torch

    torch.set_num_threads(1)
    print(format_rows(rows(cfg) + policy_rows(cfg, cfg.bench.repeats) + grid_rows(cfg)))
    return 0
