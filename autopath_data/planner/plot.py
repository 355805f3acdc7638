"""The picture of one planning cycle (matplotlib Agg, no global pyplot state).

Left: the world around the robot (obstacles grey), the scan's hit points (red dots), the K
provisional goals (stars on the rho circle, the nominal one larger), every decoded candidate
(thin, coloured by its goal), every Bernstein seed (dashed grey), the refined batch (thin
green: feasible, thin orange: infeasible) and the chosen trajectory (thick blue; black when
it is a fallback), the robot disc and its heading. Right: the goal-aligned SDF of the nominal
goal as the prior saw it (when there is one).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from autopath_data.worlds.render import draw_obstacles
from autopath_data.worlds.world import World


def _world(ax, world: World) -> None:
    draw_obstacles(ax, world, facecolors="0.55", edgecolors="0.25", linewidths=0.3, zorder=1)


def plot_plan(
    out: str | Path,
    result,
    pose: np.ndarray,
    goal: np.ndarray,
    world: World | None = None,
    sdf: np.ndarray | None = None,
    window: tuple[float, float, float, float] = (0.0, -2.1, 4.2, 2.1),
    radius: float = 0.2,
    title: str = "",
    margin: float = 1.0,
) -> Path:
    """Draw a :class:`PlanResult` to the PNG ``out`` and return its path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cols = 2 if sdf is not None else 1
    fig = Figure(figsize=(7.5 * cols, 7.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, cols, 1)
    pts = [result.candidates.reshape(-1, 2), result.refined.reshape(-1, 2), result.goals,
           np.asarray(pose)[None, :2], np.asarray(goal)[None]]  # fmt: skip
    allp = np.concatenate(pts)
    lo, hi = allp.min(0) - margin, allp.max(0) + margin
    side = float((hi - lo).max())
    mid = 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - side / 2, mid[0] + side / 2)
    ax.set_ylim(mid[1] - side / 2, mid[1] + side / 2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if world is not None:
        _world(ax, world)
    if len(result.scan):
        ax.plot(result.scan[:, 0], result.scan[:, 1], ".", color="tab:red", ms=1.5, zorder=2,
                label="scan")  # fmt: skip
    k = max(len(result.goals), 1)
    cmap = fig.colormaps["hsv"] if hasattr(fig, "colormaps") else None
    if cmap is None:
        import matplotlib

        cmap = matplotlib.colormaps["hsv"]
    colours = [cmap(i / k) for i in range(k)]
    cg = np.asarray(result.candidate_goal)
    cand_col = [colours[int(g) % k] if g >= 0 else (0.5, 0.5, 0.5, 1) for g in cg]
    if len(cand_col) != len(result.candidates):
        cand_col = ["tab:purple"] * len(result.candidates)
    ax.add_collection(LineCollection(list(result.candidates), colors=cand_col, linewidths=0.5,
                                     alpha=0.35, zorder=3))  # fmt: skip
    ax.add_collection(LineCollection(list(result.seeds), colors="0.3", linewidths=0.4,
                                     linestyles="dashed", alpha=0.3, zorder=3))  # fmt: skip
    fm = np.asarray(result.feasible_mask, bool)
    if len(fm) == len(result.refined):
        rc = ["tab:green" if f else "tab:orange" for f in fm]
    else:
        rc = ["tab:green"] * len(result.refined)
    ax.add_collection(LineCollection(list(result.refined), colors=rc, linewidths=1.1,
                                     alpha=0.9, zorder=5))  # fmt: skip
    for i, g in enumerate(result.goals):
        ax.plot(g[0], g[1], "*", color=colours[i % k], ms=13 if i == 0 else 7, mec="k",
                mew=0.4, zorder=6)  # fmt: skip
    ax.plot(goal[0], goal[1], "X", color="k", ms=9, zorder=6, label="nominal goal")
    p = result.positions
    ax.plot(
        p[:, 0],
        p[:, 1],
        "-",
        color="tab:blue" if result.feasible else "k",
        lw=2.6,
        zorder=7,
        label="chosen" if result.feasible else f"fallback ({result.fallback})",
    )
    x, y, yaw = (float(v) for v in pose)
    ax.add_patch(Circle((x, y), radius, fc="none", ec="k", lw=1.2, zorder=8))
    ax.plot([x, x + 0.4 * np.cos(yaw)], [y, y + 0.4 * np.sin(yaw)], "k-", lw=1.5, zorder=8)
    ax.plot([], [], "-", color="0.5", lw=0.6, label="candidates (by goal)")
    ax.plot([], [], "--", color="0.3", lw=0.5, label="seeds")
    ax.plot([], [], "-", color="tab:green", lw=0.7, label="refined, feasible")
    ax.plot([], [], "-", color="tab:orange", lw=0.7, label="refined, infeasible")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    tm = result.timings
    ax.set_title(
        (title + "\n" if title else "")
        + f"{result.method}: {result.n_feasible}/{len(result.refined)} feasible, "
        f"total {tm.get('total', 0):.1f} ms, clearance {result.clearance:.2f} m",
        fontsize=9,
    )
    if sdf is not None:
        ax2 = fig.add_subplot(1, 2, 2)
        x0, y0, x1, y1 = window
        im = ax2.imshow(sdf, origin="lower", extent=(x0, x1, y0, y1), cmap="RdBu",
                        vmin=-0.5, vmax=2.0)  # fmt: skip
        fig.colorbar(im, ax=ax2, fraction=0.046, label="SDF (m)")
        ax2.plot(result.rho, 0.0, "*", color="k", ms=12)
        ax2.set_title("goal-aligned SDF of the nominal goal (prior input)", fontsize=9)
        ax2.set_xlabel("x_s (m)")
        ax2.set_ylabel("y_s (m)")
    fig.tight_layout()
    fig.savefig(out)
    return out
