"""Pictures of worlds (matplotlib, Agg; no global pyplot state): obstacles, SDF contours, paths."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, PolyCollection
from matplotlib.figure import Figure

from autopath_data.worlds.primitives import box_corners
from autopath_data.worlds.world import World

# Obstacles: filled grey with a darker edge (matplotlib collection keyword arguments).
OBSTACLE_STYLE = {"facecolors": "0.35", "edgecolors": "0.15", "linewidths": 0.3}


def world_figure(
    world: World, size_in: float = 7.0, dpi: int = 110, margin_in: tuple[float, float] = (1.2, 0.6)
) -> tuple[Figure, Axes]:
    """An Agg figure (no pyplot state) with one equal-aspect axis spanning ``world.bounds``:
    ``size_in`` inches along the longer side plus ``margin_in`` (width, height) for labels."""
    x0, y0, x1, y1 = world.bounds
    aspect = (y1 - y0) / (x1 - x0)
    w_in = size_in if aspect <= 1 else size_in / aspect
    fig = Figure(figsize=(w_in + margin_in[0], w_in * aspect + margin_in[1]), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    return fig, ax


def draw_obstacles(ax: Axes, world: World, **style) -> None:
    """The world's boxes and polygons (filled) and circles on ``ax``, in world coordinates (m);
    ``style``: collection keyword arguments (default :data:`OBSTACLE_STYLE`)."""
    face = style or OBSTACLE_STYLE
    polys = list(box_corners(world.boxes)) if len(world.boxes) else []
    polys += list(world.polygons)
    if polys:
        ax.add_collection(PolyCollection(polys, **face))
    c = world.circles
    if len(c):
        d = 2 * c[:, 2]
        ax.add_collection(
            EllipseCollection(
                d,
                d,
                np.zeros(len(c)),
                units="xy",
                offsets=c[:, :2],
                offset_transform=ax.transData,
                **face,
            )
        )


def render_world(
    world: World,
    path: str | Path,
    paths: Sequence[np.ndarray] | None = None,
    points: np.ndarray | None = None,
    contours: Sequence[float] = (0.2, 0.5, 1.0, 2.0),
    title: str | None = None,
    size_in: float = 7.0,
    dpi: int = 110,
) -> Path:
    """Draw ``world`` to the PNG ``path`` and return it.

    Obstacles are filled grey, SDF contour lines (m) drawn at ``contours`` plus the zero
    level; ``paths`` (each [M, 2], world frame, m) are lines with start (circle) and goal
    (star) markers; ``points`` [N, 2] are dots.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = world_figure(world, size_in, dpi)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    draw_obstacles(ax, world)
    levels = sorted({0.0, *(float(v) for v in contours)})
    cs = ax.contour(world.xs, world.ys, world.sdf, levels=levels, cmap="viridis", linewidths=0.7)
    ax.clabel(cs, fontsize=6, fmt="%.1f")
    for k, p in enumerate(paths or []):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        if not len(p):
            continue
        col = f"C{k % 10}"
        ax.plot(p[:, 0], p[:, 1], "-", color=col, linewidth=1.4)
        ax.plot(p[0, 0], p[0, 1], "o", color=col, markersize=5)
        ax.plot(p[-1, 0], p[-1, 1], "*", color=col, markersize=8)
    if points is not None and len(points):
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ax.plot(pts[:, 0], pts[:, 1], ".", color="tab:red", markersize=4)
    ax.set_title(
        title if title is not None else f"{world.family} seed {world.seed}  {world.content_hash}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path)
    return path
