"""The maps stage's preview: every map of a set in a grid."""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from pipeline.analysis.style import ROBOT_COLOURS, STYLE  # noqa: E402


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
