"""One function per figure, one style. Each returns a matplotlib Figure; callers save it."""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

STYLE = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "figure.dpi": 150,
    "savefig.bbox": "tight",
}
ROBOT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink",
                 "tab:olive", "tab:cyan")


def draw_map(ax, spec, title: str | None = None) -> None:
    """Walls, boundary band, landmarks (obstacle discs with a cross) and robot starts of a MapSpec."""
    s, b = spec.size, spec.boundary_band
    ax.add_patch(plt.Rectangle((0, 0), s, s, fill=False, lw=1.0, color="black"))
    if b > 0:
        ax.add_patch(plt.Rectangle((b, b), s - 2 * b, s - 2 * b, fill=False, lw=0.5, ls=":",
                                   color="grey"))
    for x, y in spec.landmarks:
        ax.add_patch(Circle((x, y), spec.landmark_radius, color="0.6", lw=0))
    if len(spec.landmarks):
        ax.plot(spec.landmarks[:, 0], spec.landmarks[:, 1], "kx", ms=3, mew=0.8)
    for r, (x, y, th) in enumerate(spec.starts):
        c = ROBOT_COLOURS[r % len(ROBOT_COLOURS)]
        ax.plot(x, y, "o", ms=2.5, color=c)
        ax.arrow(x, y, 2.0 * math.cos(th), 2.0 * math.sin(th), width=0.15, head_width=0.9,
                 color=c, lw=0)
    ax.set_xlim(-1, s + 1)
    ax.set_ylim(-1, s + 1)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title)


def map_grid(specs, cols: int = 5):
    """All maps of a set in a grid, for the maps stage's preview."""
    with plt.rc_context(STYLE):
        n = len(specs)
        cols = max(1, min(cols, n))
        rows = math.ceil(n / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(1.6 * cols, 1.6 * rows), squeeze=False)
        for ax in axes.flat[n:]:
            ax.axis("off")
        for ax, spec in zip(axes.flat, specs):
            draw_map(ax, spec, title=f"map {spec.index}")
        fig.tight_layout()
    return fig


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
