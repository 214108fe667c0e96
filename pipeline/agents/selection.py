"""Which of a training run's policies the evaluation uses: every candidate (the kept snapshots and
the final weights) runs greedily on the same validation episodes, and a rule picks one.

Rules (`select.criterion`):
  "return"       the highest mean return: the paper's return, what the learner maximises;
  "return_pose"  among the candidates whose mean return is within `tolerance` of the highest,
                 the one with the lowest mean pose RMSE at the end of its episodes. The paper
                 claims a team that succeeds *and* maps accurately; a run's snapshots that
                 succeed alike can map differently, and the return sees an RMSE only through
                 r_incre's thresholded drops.

An episode the simulator could not finish counts as failed: left out of its candidate's means and
counted in `validation_failed`.
"""

import numpy as np
import pandas as pd

from pipeline.agents.training import HeldoutTask, heldout_summary
from pipeline.config import Config

CRITERIA = ("return", "return_pose")
NAN3 = (float("nan"),) * 3


def validation_episode(task: HeldoutTask) -> tuple[float, float, float]:
    """(mean return over the robots, pose RMSE, landmark RMSE at the end) of the greedy policy of
    `task.weights` on one episode (an executor task); NaNs when the simulator failed. The return
    is the one `training.heldout_episode` gives for the same task."""
    s = heldout_summary(task)
    if s is None:       # an episode the simulator could not finish: recorded as failed
        return NAN3
    return float(s.returns.mean()), float(s.rmse_pose), float(s.rmse_landmark)


def validation_row(cfg: Config, name: str, weights: bytes, executor=None) -> dict:
    """One candidate's row of `selection.csv`: its means over `select.validation_maps` maps ×
    `select.validation_seeds` episode seeds (the seeds of `training.heldout_returns` with offset
    20 000, the same for every candidate), and how many of those episodes failed."""
    sc = cfg.select
    tasks = [HeldoutTask(cfg, weights, 0, sc.validation_base_seed, k, 20_000 + 100 * k + s)
             for k in range(sc.validation_maps) for s in range(sc.validation_seeds)]
    run = executor.map if executor is not None else (lambda f, xs: [f(x) for x in xs])
    m = np.array(run(validation_episode, tasks), dtype=float).reshape(len(tasks), 3)
    failed = np.isnan(m[:, 0])
    # np.nanmean of each contiguous column: the mean the return-only selection took, bit for bit
    means = [float(np.nanmean(np.ascontiguousarray(m[:, j]))) if not failed.all()
             else float("nan") for j in range(3)]
    return {"candidate": name, "validation_return": means[0],
            "validation_failed": int(failed.sum()), "validation_rmse_pose": means[1],
            "validation_rmse_landmark": means[2]}


def choose(table: pd.DataFrame, criterion: str, tolerance: float = 0.0) -> int:
    """Row index (position) of the chosen candidate in `table` (`validation_row`s, in candidate
    order; ties go to the earlier candidate). Candidates without a finished episode never win."""
    if criterion not in CRITERIA:
        raise ValueError(f"select criterion {criterion!r}: one of {', '.join(CRITERIA)}")
    ret = table["validation_return"].to_numpy(dtype=float)
    if np.isnan(ret).all():
        raise ValueError("no candidate finished a validation episode")
    ret = np.where(np.isnan(ret), -np.inf, ret)
    if criterion == "return":
        return int(np.argmax(ret))
    pose = table["validation_rmse_pose"].to_numpy(dtype=float)
    near = ret >= ret.max() - tolerance
    return int(np.argmin(np.where(near & ~np.isnan(pose), pose, np.inf)))
