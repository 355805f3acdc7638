"""Pictures of episodes (matplotlib, Agg; no global pyplot state): one PNG per episode and an
animated GIF of chosen ones.

The PNG shows the static world (grey), the global route(s) (dashed), the executed
trajectory coloured by speed, the start (circle), the waypoints (stars), the pedestrians'
tracks (thin lines, their end positions as discs), and where it ended (a red cross for a
collision, an orange square for a timeout). The GIF replays the episode: robot disc and
heading, pedestrians, the LiDAR's hits when recorded, the policy's plan and the local goal.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure

from autopath_data.worlds.render import draw_obstacles
from autopath_data.worlds.world import World

MAX_FRAMES = 150
STATUS_STYLE = {
    "success": ("tab:green", "*"),
    "collision_static": ("tab:red", "X"),
    "collision_pedestrian": ("tab:red", "X"),
    "timeout": ("tab:orange", "s"),
}


def _figure(world: World, size_in: float, dpi: int):
    x0, y0, x1, y1 = world.bounds
    aspect = (y1 - y0) / (x1 - x0)
    w_in = size_in if aspect <= 1 else size_in / aspect
    fig = Figure(figsize=(w_in + 0.8, w_in * aspect + 0.7), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    draw_obstacles(ax, world, facecolors="0.45", edgecolors="0.2", linewidths=0.3)
    return fig, ax


def _discs(ax, xy: np.ndarray, r: float, **kw) -> EllipseCollection:
    d = np.full(len(xy), 2 * r)
    col = EllipseCollection(d, d, np.zeros(len(xy)), units="xy", offsets=xy,
                            offset_transform=ax.transData, **kw)  # fmt: skip
    ax.add_collection(col)
    return col


@dataclass(frozen=True)
class EpisodeScene:
    """One episode as its pictures show it: the static ``world``, the episode's ``arrays``
    (:class:`~autopath_data.evaluate.episode.EpisodeResult`'s, or as saved), how it ended
    (``status``), a ``title`` (default: the status) and the disc radii (m) of the robot and of
    the pedestrians."""

    world: World
    arrays: Mapping[str, Any]
    status: str
    title: str = ""
    robot_radius: float = 0.2
    ped_radius: float = 0.3


def _start(
    scene: EpisodeScene,
    path: str | Path,
    size_in: float,
    dpi: int,
    route_width: float,
    route_alpha: float,
) -> tuple[Path, Figure, Axes]:
    """``path`` (its folder made) and a figure of the scene's world with the global route(s)
    dashed, ``route_width`` pt wide with opacity ``route_alpha``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = _figure(scene.world, size_in, dpi)
    for r in scene.arrays.get("routes", []):
        r = np.asarray(r)
        ax.plot(r[:, 0], r[:, 1], "--", color="tab:blue", linewidth=route_width, alpha=route_alpha)
    return path, fig, ax


def episode_picture(
    scene: EpisodeScene, path: str | Path, size_in: float = 6.0, dpi: int = 110
) -> Path:
    """Draw one episode to the PNG ``path``."""
    path, fig, ax = _start(scene, path, size_in, dpi, route_width=0.8, route_alpha=0.7)
    arrays, status, ped_radius = scene.arrays, scene.status, scene.ped_radius
    peds = np.asarray(arrays.get("ped_xy", np.zeros((0, 0, 2))))
    if peds.ndim == 3 and peds.shape[1]:
        segs = np.transpose(peds, (1, 0, 2))
        ax.add_collection(LineCollection(list(segs), colors="tab:purple", linewidths=0.4,
                                         alpha=0.35))  # fmt: skip
        _discs(ax, peds[-1], ped_radius, facecolors="none", edgecolors="tab:purple",
               linewidths=0.6)  # fmt: skip
    pose = np.asarray(arrays["pose"])
    cmd = np.asarray(arrays["cmd"]).reshape(-1, 2)
    if len(pose) >= 2:
        seg = np.stack([pose[:-1, :2], pose[1:, :2]], 1)
        speed = cmd[: len(seg), 0] if len(cmd) >= len(seg) else np.zeros(len(seg))
        lc = LineCollection(list(seg), array=speed, cmap="viridis", linewidths=2.0)
        lc.set_clim(0.0, max(0.5, float(speed.max()) if len(speed) else 0.5))
        ax.add_collection(lc)
        cb = fig.colorbar(lc, ax=ax, fraction=0.035, pad=0.02)
        cb.set_label("v (m/s)", fontsize=7)
        cb.ax.tick_params(labelsize=6)
    start = np.asarray(arrays["start"])
    ax.plot(start[0], start[1], "o", color="k", markersize=5)
    wps = np.asarray(arrays["waypoints"]).reshape(-1, 2)
    ax.plot(wps[:, 0], wps[:, 1], "*", color="tab:green", markersize=11, markeredgecolor="k",
            markeredgewidth=0.5)  # fmt: skip
    colour, marker = STATUS_STYLE.get(status, ("k", "o"))
    end = pose[-1]
    _discs(ax, end[None, :2], scene.robot_radius, facecolors="none", edgecolors=colour,
           linewidths=1.2)  # fmt: skip
    if status != "success":
        ax.plot(end[0], end[1], marker, color=colour, markersize=9, markeredgecolor="k",
                markeredgewidth=0.5)  # fmt: skip
    ax.set_title(scene.title or status, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    return path


def episode_gif(
    scene: EpisodeScene,
    path: str | Path,
    stride: int = 2,
    dt: float = 0.1,
    size_in: float = 6.5,
    dpi: int = 80,
) -> Path:
    """An animated GIF of one episode (every ``stride``-th control step of ``dt`` s, more when
    the episode would need over MAX_FRAMES frames; real time)."""
    from PIL import Image

    path, fig, ax = _start(scene, path, size_in, dpi, route_width=0.7, route_alpha=0.6)
    arrays, robot_radius, ped_radius = scene.arrays, scene.robot_radius, scene.ped_radius
    wps = np.asarray(arrays["waypoints"]).reshape(-1, 2)
    ax.plot(wps[:, 0], wps[:, 1], "*", color="tab:green", markersize=10, markeredgecolor="k",
            markeredgewidth=0.5)  # fmt: skip
    pose = np.asarray(arrays["pose"])
    peds = np.asarray(arrays.get("ped_xy", np.zeros((len(pose), 0, 2))))
    plans = np.asarray(arrays.get("plans", np.zeros((0, 0, 2))))
    goals = np.asarray(arrays.get("local_goal", np.zeros((0, 2)))).reshape(-1, 2)
    (trail,) = ax.plot([], [], "-", color="tab:cyan", linewidth=1.5)
    (plan_line,) = ax.plot([], [], "-", color="tab:orange", linewidth=1.2)
    (goal_pt,) = ax.plot([], [], "D", color="tab:orange", markersize=4)
    (heading,) = ax.plot([], [], "-", color="k", linewidth=1.2)
    robot = _discs(ax, pose[:1, :2], robot_radius, facecolors="tab:cyan", edgecolors="k",
                   linewidths=0.8)  # fmt: skip
    ped_col = None
    if peds.ndim == 3 and peds.shape[1]:
        ped_col = _discs(ax, peds[0], ped_radius, facecolors="tab:purple", alpha=0.5,
                         edgecolors="none")  # fmt: skip
    text = ax.text(0.01, 0.99, "", transform=ax.transAxes, va="top", fontsize=7)
    fig.tight_layout()
    frames = []
    stride = max(stride, 1, -(-len(pose) // MAX_FRAMES))
    idx = list(range(0, len(pose), stride))
    if idx[-1] != len(pose) - 1:
        idx.append(len(pose) - 1)
    for k in idx:
        x, y, yaw = pose[k]
        trail.set_data(pose[: k + 1, 0], pose[: k + 1, 1])
        robot.set_offsets(pose[k : k + 1, :2])
        heading.set_data([x, x + 2 * robot_radius * np.cos(yaw)],
                         [y, y + 2 * robot_radius * np.sin(yaw)])  # fmt: skip
        if ped_col is not None:
            ped_col.set_offsets(peds[min(k, len(peds) - 1)])
        j = min(k, len(plans) - 1)
        if j >= 0 and plans.ndim == 3 and plans.shape[1]:
            p = plans[j]
            p = p[np.isfinite(p).all(1)]
            plan_line.set_data(p[:, 0], p[:, 1])
        if 0 <= min(k, len(goals) - 1):
            g = goals[min(k, len(goals) - 1)]
            goal_pt.set_data([g[0]], [g[1]])
        last = k == len(pose) - 1
        text.set_text(f"{scene.title}  t = {k * dt:.1f} s" + (f"  {scene.status}" if last else ""))
        fig.canvas.draw()
        buf = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        frames.append(
            Image.fromarray(buf.copy()).quantize(colors=64, method=Image.Quantize.FASTOCTREE)
        )
    ms = int(round(1000 * dt * stride))
    durations = [ms] * (len(frames) - 1) + [1500]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=durations, loop=0,
                   optimize=False)  # fmt: skip
    return path
