"""One function per figure, one style. Each returns a matplotlib Figure; callers save it."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402

from pipeline.analysis.style import ROBOT_COLOURS, STYLE  # noqa: E402


def covariance_ellipses(cov: np.ndarray, scale: float = 1.0):
    """(widths, heights, angles in degrees) of the `scale`-sigma ellipses of (K, 2, 2) covariances."""
    vals, vecs = np.linalg.eigh(cov)
    vals = np.maximum(vals, 0.0)
    widths = 2.0 * scale * np.sqrt(vals[:, 1])
    heights = 2.0 * scale * np.sqrt(vals[:, 0])
    angles = np.degrees(np.arctan2(vecs[:, 1, 1], vecs[:, 0, 1]))
    return widths, heights, angles


def draw_virtual_map(ax, vm, landmarks=None, trajectories=(), current=None, goal=None,
                     title=None, ellipse_scale: float = 1.0) -> None:
    """A virtual map in the style of the paper's Fig. 3/5: explored cells white, unexplored grey,
    the covariance ellipse of every cell in grey, landmarks as black crosses, each robot's
    trajectory, the current pose as a black star and the chosen goal as a red star."""
    n, c = vm.nx, vm.p.cell
    explored = vm.explored().reshape(n, n)
    ax.imshow(np.where(explored, 1.0, 0.78).T, origin="lower", cmap="gray", vmin=0, vmax=1,
              extent=(0, n * c, 0, n * c), interpolation="nearest")
    w, h, a = covariance_ellipses(vm.covariances(), ellipse_scale)
    ax.add_collection(EllipseCollection(w, h, a, units="xy", offsets=vm.centres,
                                        offset_transform=ax.transData, facecolors="none",
                                        edgecolors="0.45", linewidths=0.4))
    for r, traj in enumerate(trajectories):
        traj = np.asarray(traj)
        if len(traj):
            ax.plot(traj[:, 0], traj[:, 1], "-", lw=0.8, color=ROBOT_COLOURS[r % 8],
                    label=f"robot {r}")
    if landmarks is not None and len(landmarks):
        ax.plot(landmarks[:, 0], landmarks[:, 1], "kx", ms=4, mew=1.0, label="landmarks")
    if current is not None:
        ax.plot(current[0], current[1], "k*", ms=9, label="robot")
    if goal is not None:
        ax.plot(goal[0], goal[1], "r*", ms=9, label="goal")
    ax.set_xlim(0, n * c)
    ax.set_ylim(0, n * c)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)


def virtual_map_figure(vm, landmarks=None, trajectories=(), current=None, goal=None,
                       title=None):
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(3.4, 3.4))
        draw_virtual_map(ax, vm, landmarks, trajectories, current, goal, title)
        fig.tight_layout()
    return fig


METHOD_ORDER = ("learned", "learned_nocomm", "em", "cost_utility", "nearest", "random",
                "nearest_revisit")


def _methods(present) -> list[str]:
    present = list(dict.fromkeys(present))
    return [m for m in METHOD_ORDER if m in present] + [m for m in present
                                                       if m not in METHOD_ORDER]


def _colour(method: str, i: int) -> str:
    return ROBOT_COLOURS[(METHOD_ORDER.index(method) if method in METHOD_ORDER else i) % 8]


def learning_curve(log, smooth: int, gain: dict | None = None):
    """Fig. 4: mean accumulated reward per episode against training decisions; the raw returns
    faint, their moving average bold with a band of +- one rolling standard deviation; with
    several training seeds (column `seed`) each seed's moving average and their mean. With
    `gain` (`window_gain` of a single run), the first and last windows are shaded and their
    difference is in the title."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(3.4, 2.4))
        groups = list(log.groupby("seed")) if "seed" in log else [(0, log)]
        several = len(groups) > 1
        curves = []
        for i, (seed, g) in enumerate(groups):
            g = g[g["return_mean"].notna()]   # episodes the simulator could not finish
            x = g["decisions_total"].to_numpy()
            y = g["return_mean"].to_numpy()
            ax.plot(x, y, color="0.75", lw=0.5)
            w = max(1, min(smooth, len(y)))
            m = np.convolve(y, np.ones(w) / w, mode="valid")
            sd = np.array([y[k:k + w].std() for k in range(len(m))])
            xm = x[w - 1:]
            colour = f"C{i}" if several else "tab:blue"
            ax.plot(xm, m, color=colour, lw=0.9 if several else 1.2,
                    label=f"seed {seed}" if several else "moving average")
            if not several:
                ax.fill_between(xm, m - sd, m + sd, color="tab:blue", alpha=0.2, lw=0)
            curves.append((xm, m))
        if several:   # the seeds' mean on a common grid of decisions
            grid_x = np.linspace(max(c[0][0] for c in curves), min(c[0][-1] for c in curves), 200)
            mean = np.mean([np.interp(grid_x, cx, cy) for cx, cy in curves], axis=0)
            ax.plot(grid_x, mean, color="k", lw=1.5, label="mean of seeds")
        if gain is not None:   # the windows of the (single) run
            x, n = groups[0][1]["decisions_total"].to_numpy(), gain["n"]
            ax.axvspan(0, x[n - 1], color="tab:orange", alpha=0.15, lw=0)
            ax.axvspan(x[-n - 1] if len(x) > n else 0, x[-1], color="tab:green", alpha=0.15,
                       lw=0)
            lo, hi = gain["ci95"]
            ax.set_title(f"first 10 % {gain['first']:.1f}, last 10 % {gain['last']:.1f}: "
                         f"{gain['diff']:+.1f} [{lo:+.1f}, {hi:+.1f}]", fontsize=7)
        ax.set_xlabel("training decisions")
        ax.set_ylabel("mean return per episode")
        ax.legend(loc="lower right")
        fig.tight_layout()
    return fig


def revisit_before_after(before, after, method: str = "learned"):
    """Fig. 5: a revisit decision (left) and the map at the robot's next decision (right)."""
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 2, figsize=(6.8, 3.4))
        for ax, snap, title in ((axes[0], before, f"{method}: revisit at step {before.step}"),
                                (axes[1], after, f"next decision, step {after.step}")):
            draw_virtual_map(ax, snap.vm, snap.landmarks, snap.trajectories, snap.pose,
                             before.goal if snap is before else None, title=title)
        fig.tight_layout()
    return fig


def metric_vs_distance(decisions, metric: str, label: str, bin_m: float):
    """Median and interquartile band of a per-decision metric against team distance travelled,
    per method."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(3.4, 2.4))
        for i, m in enumerate(_methods(decisions["method"])):
            d = decisions[decisions["method"] == m]
            b = (d["distance_team"] // bin_m) * bin_m + bin_m / 2
            q = d.groupby(b)[metric].quantile([0.25, 0.5, 0.75]).unstack()
            if q.empty:
                continue
            c = _colour(m, i)
            ax.plot(q.index, q[0.5], color=c, lw=1.0, label=m)
            ax.fill_between(q.index, q[0.25], q[0.75], color=c, alpha=0.15, lw=0)
        ax.set_xlabel("team distance travelled (m)")
        ax.set_ylabel(label)
        ax.legend(ncol=2)
        fig.tight_layout()
    return fig


def final_metrics(summary, metrics=(("exploration_ratio", "exploration ratio"),
                                    ("success_rate", "success rate"),
                                    ("rmse_pose", "pose RMSE (m)"))):
    """Final metrics with their 95 % intervals, one panel per metric, one bar per method."""
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, len(metrics), figsize=(6.8, 2.2))
        for ax, (metric, label) in zip(np.atleast_1d(axes), metrics):
            s = summary[summary["metric"] == metric].set_index("method")
            ms = _methods(s.index)
            y = s.loc[ms, "mean"].to_numpy(float)
            err = np.abs(np.vstack([y - s.loc[ms, "ci_lo"], s.loc[ms, "ci_hi"] - y]).astype(float))
            ax.bar(range(len(ms)), y, yerr=np.nan_to_num(err), capsize=2,
                   color=[_colour(m, i) for i, m in enumerate(ms)])
            ax.set_xticks(range(len(ms)))
            ax.set_xticklabels(ms, rotation=45, ha="right")
            ax.set_title(label)
        fig.tight_layout()
    return fig


def metric_by(summary, by: str, metric: str, label: str, xlabel: str):
    """A metric (mean and 95 % interval) against team size or communication setting."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(3.4, 2.4))
        s = summary[summary["metric"] == metric]
        for i, m in enumerate(_methods(s["method"])):
            d = s[s["method"] == m].sort_values(by)
            if len(d) < 2:
                continue
            x = np.arange(len(d)) if by == "comm" else d[by].to_numpy()
            c = _colour(m, i)
            ax.errorbar(x, d["mean"], yerr=np.nan_to_num(np.abs(np.vstack([
                d["mean"] - d["ci_lo"], d["ci_hi"] - d["mean"]]).astype(float))), color=c,
                marker="o", ms=3, lw=1.0, capsize=2, label=m)
            if by == "comm":
                ax.set_xticks(x)
                ax.set_xticklabels(d[by], rotation=30, ha="right")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        fig.tight_layout()
    return fig


def noise_sweep(summary, level: dict[str, float]):
    """Success rate and pose RMSE (mean and 95 % interval) against the noise level: the gyro's
    sigma per step of each named noise setting (`level`: name -> degrees), per method."""
    metrics = (("success_rate", "success rate"), ("rmse_pose", "pose RMSE (m)"))
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 2, figsize=(6.8, 2.4))
        for ax, (metric, label) in zip(axes, metrics):
            s = summary[summary["metric"] == metric]
            for i, m in enumerate(_methods(s["method"])):
                d = s[s["method"] == m].assign(x=lambda t: t["noise"].map(level)).sort_values("x")
                if len(d) < 2:
                    continue
                c = _colour(m, i)
                ax.errorbar(d["x"], d["mean"], yerr=np.nan_to_num(np.abs(np.vstack([
                    d["mean"] - d["ci_lo"], d["ci_hi"] - d["mean"]]).astype(float))), color=c,
                    marker="o", ms=3, lw=1.0, capsize=2, label=m)
            names = sorted(level, key=level.get)
            ax.set_xticks([level[n] for n in names])
            ax.set_xticklabels([f"{level[n]:.2f}\n{n}" for n in names])
            ax.set_xlabel("gyro sigma per step (deg)")
            ax.set_ylabel(label)
        if axes[0].get_legend_handles_labels()[0]:
            axes[0].legend()
        fig.tight_layout()
    return fig
