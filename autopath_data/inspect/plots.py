"""Dataset pictures (matplotlib, Agg backend), readable without the code: axes in metres, the
canonical window drawn on the world, the LiDAR returns and the local goal on the SDF, a colour
scale that spans the SDF codec's range (diverging at 0 m), physical action units.

- ``plot_sample`` (``show``): one sample, the world beside its canonical SDF;
- ``plot_grid`` (``show --grid``): a contact sheet of SDF windows;
- ``plot_stats`` (``stats``): histograms with counts and the stored quantiles;
- ``plot_coverage`` (``coverage``): start / goal density and the mean occupancy of the window.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from autopath_data.inspect.common import canonical_segment

STATS_SIZE = (1500, 1000)  # pixels (width, height) of ``plot_stats``
SHOW_SIZE = (1500, 720)  # pixels of ``plot_sample``
COVERAGE_SIZE = (1500, 520)  # pixels of ``plot_coverage``
TILE = 300  # pixels per tile of ``plot_grid``
DPI = 100
EXPERT, DECODED, LIDAR, GOAL = "tab:blue", "tab:orange", "tab:green", "tab:purple"


def _figure(size: tuple[int, int]):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=(size[0] / DPI, size[1] / DPI), dpi=DPI)


def _save(plt, fig, out) -> None:
    fig.savefig(out, dpi=DPI)
    plt.close(fig)


def _name(ds) -> str:
    """The store's folder name (not its absolute path) for titles."""
    return Path(ds.location.url.rstrip("/")).name or ds.location.url


def action_space(can: dict):
    try:
        from autopath_data.canonical import PolarActionSpace
    except ImportError:  # pragma: no cover - canonical is part of the package
        return None
    keys = ("n", "r_max", "theta_min", "theta_max")
    return PolarActionSpace(**{k: can["action_space"][k] for k in keys})


def to_world(pts: np.ndarray, pose_xy, yaw: float) -> np.ndarray:
    """Canonical-frame points [M, 2] -> world (origin at the pose, x axis at ``yaw``)."""
    c, s = np.cos(yaw), np.sin(yaw)
    p = np.asarray(pts, np.float64)
    return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]], 1) + np.asarray(
        pose_xy, np.float64
    )


def window_outline(can: dict) -> np.ndarray:
    """The canonical window's corners [5, 2] (closed), canonical frame (m)."""
    (x0, x1), (y0, y1) = can["grid"]["x"], can["grid"]["y"]
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]], np.float64)


def lidar_returns(can: dict, world, pose) -> np.ndarray | None:
    """The LiDAR returns [M, 2] (robot frame, m) re-simulated noise-free at ``pose`` in
    ``world`` with the store's LiDAR, or None (a ``map``-mode store)."""
    cfg = can.get("config") or {}
    if cfg.get("mode") != "lidar" or not isinstance(cfg.get("lidar"), dict):
        return None
    from autopath_data.canonical.config import LidarConfig
    from autopath_data.canonical.lidar import Lidar

    lid = Lidar(LidarConfig(**{**cfg["lidar"], "noise_std": 0.0, "dropout": 0.0}))
    pts = lid.points(lid.scan(world, np.asarray(pose, np.float64)[None]))[0]
    return pts[np.isfinite(pts[:, 0])]


def rotate(pts: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1]], 1)


def draw_window(ax, row: dict, rec: dict, can: dict, space, lidar=None, small: bool = False):
    """The canonical SDF of one sample on ``ax``: the heat map (codec range, diverging at
    0 m) with the obstacle edge, the decoded action and its control points, the expert
    segment on top, the robot (origin), the local goal at (rho, 0) and, if given, the LiDAR
    returns (robot frame [M, 2], rotated into the canonical frame). Returns the image."""
    from matplotlib.colors import TwoSlopeNorm

    codec = can["sdf_codec"]
    (gx0, gx1), (gy0, gy1) = can["grid"]["x"], can["grid"]["y"]
    sdf = np.asarray(row["sdf"], np.float32)
    norm = TwoSlopeNorm(vmin=min(codec["lo"], -1e-3), vcenter=0.0, vmax=max(codec["hi"], 1e-3))
    im = ax.imshow(sdf, origin="lower", extent=(gx0, gx1, gy0, gy1), cmap="RdBu", norm=norm)
    ny, nx = sdf.shape
    xs = gx0 + (np.arange(nx) + 0.5) * (gx1 - gx0) / nx
    ys = gy0 + (np.arange(ny) + 0.5) * (gy1 - gy0) / ny
    if sdf.min() < 0 < sdf.max():
        ax.contour(xs, ys, sdf, levels=[0.0], colors="k", linewidths=1)
    lw = 1.5 if small else 2.5
    if lidar is not None and len(lidar):
        pts = rotate(lidar, float(row["pose"][2]) - float(row["frame_yaw"]))
        ax.plot(pts[:, 0], pts[:, 1], ".", color=LIDAR, ms=2, label="LiDAR returns (re-simulated)")
    if space is not None:
        a = np.asarray(row["action"], np.float64)[None]
        curve = np.asarray(space.path(a, 50))[0]
        cp = np.asarray(space.decode(a))[0]
        ax.plot(curve[:, 0], curve[:, 1], "-", color=DECODED, lw=lw + 1.5, label="decoded action")
        ax.plot(cp[:, 0], cp[:, 1], "o", color=DECODED, ms=3 if small else 5, mec="k", mew=0.5,
                label="control points")  # fmt: skip
    seg = canonical_segment(
        rec["points"], row["pose"], float(row["frame_yaw"]), float(row["arclength"]),
        row["local_goal"],
    )  # fmt: skip
    ax.plot(seg[:, 0], seg[:, 1], "--", color=EXPERT, lw=lw, label="expert segment", zorder=5)
    ax.plot([0], [0], "k^", ms=6 if small else 9, label="robot", zorder=6)
    ax.plot([float(row["rho"])], [0], "*", color=GOAL, ms=9 if small else 14, mec="k", mew=0.5,
            label="local goal (rho, 0)", zorder=6)  # fmt: skip
    ax.set_xlim(gx0, gx1)
    ax.set_ylim(gy0, gy1)
    ax.set_aspect("equal")
    if not small:
        ax.set_xlabel("x_s (m), towards the local goal")
        ax.set_ylabel("y_s (m)")
    return im


def _check_index(ds, index: int) -> None:
    from autopath_data.errors import DatasetError

    if not 0 <= index < len(ds):
        raise DatasetError(f"--index: {index} out of range [0, {len(ds)})")


def plot_sample(path: str | os.PathLike, index: int, out: str | os.PathLike) -> dict:
    """Left: the world with the expert path, start, goal, the pose, the local goal and the
    canonical window. Right: the canonical SDF (``draw_window``). Returns the sample's facts."""
    from autopath_data.dataset.reader import open_dataset

    ds = open_dataset(path)
    _check_index(ds, index)
    row = ds.get(int(index), decode=True)
    rec = ds.path(int(row["path_index"]))
    world = ds.world(int(row["world_index"]))
    can = ds.metadata["canonical"]
    lidar = lidar_returns(can, world, row["pose"])
    plt, fig = _figure(SHOW_SIZE)
    ax0, ax1 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    x0, y0, x1, y1 = world.bounds
    ax0.imshow(world.occupancy, origin="lower", extent=(x0, x1, y0, y1), cmap="Greys",
               vmin=0, vmax=1.5)  # fmt: skip
    pts = rec["points"]
    ax0.plot(pts[:, 0], pts[:, 1], "-", color=EXPERT, lw=1.5, label="expert path")
    ax0.plot(*rec["start"], "o", color="tab:green", mec="k", ms=8, label="start")
    ax0.plot(*rec["goal"], "*", color="tab:red", mec="k", ms=14, label="goal")
    pose_xy, yaw = row["pose"][:2], float(row["frame_yaw"])
    win = to_world(window_outline(can), pose_xy, yaw)
    ax0.plot(win[:, 0], win[:, 1], "-", color="k", lw=1.2, label="canonical window")
    if lidar is not None and len(lidar):
        w = to_world(lidar, pose_xy, float(row["pose"][2]))
        ax0.plot(w[:, 0], w[:, 1], ".", color=LIDAR, ms=1.5, label="LiDAR returns")
    hy = float(row["pose"][2])
    ax0.annotate(
        "",
        xy=(pose_xy[0] + 0.5 * np.cos(hy), pose_xy[1] + 0.5 * np.sin(hy)),
        xytext=tuple(pose_xy),
        arrowprops={"arrowstyle": "->", "color": "k", "lw": 2},
    )
    ax0.plot(*pose_xy, "k^", ms=9, label="robot pose (arrow: heading)")
    ax0.plot(*row["local_goal"], "*", color=GOAL, mec="k", ms=12, label="local goal")  # fmt: skip
    ax0.set_xlim(x0, x1)
    ax0.set_ylim(y0, y1)
    ax0.set_aspect("equal")
    ax0.set_xlabel("x (m), world")
    ax0.set_ylabel("y (m)")
    ax0.set_title(
        f"world {int(row['world_index'])} ({world.family}), path {int(row['path_index'])}",
        fontsize=11,
    )
    space = action_space(can)
    im = draw_window(ax1, row, rec, can, space, lidar)
    fig.colorbar(im, ax=ax1, label="signed distance (m)", shrink=0.85)
    ax1.set_title(f"sample {index}: canonical frame, rho {float(row['rho']):.2f} m", fontsize=11)
    for ax in (ax0, ax1):  # legends below the axes, never over the obstacles
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8,
                  frameon=False)  # fmt: skip
    fig.suptitle(f"{_name(ds)}: sample {index} of {len(ds):,}")
    fig.subplots_adjust(left=0.05, right=0.97, top=0.9, bottom=0.22, wspace=0.15)
    _save(plt, fig, out)
    return {
        "index": int(index),
        "path_index": int(row["path_index"]),
        "world_index": int(row["world_index"]),
        "rho": float(row["rho"]),
    }


def plot_grid(
    path: str | os.PathLike, out: str | os.PathLike, indices, rows: int, cols: int
) -> list[int]:
    """A contact sheet: the canonical SDF of each sample of ``indices`` (at most rows x cols),
    row by row, with its decoded action, expert segment and local goal. Returns the indices
    drawn."""
    from autopath_data.dataset.reader import open_dataset

    ds = open_dataset(path)
    idx = [int(i) for i in list(indices)[: rows * cols]]
    for i in idx:
        _check_index(ds, i)
    can = ds.metadata["canonical"]
    space = action_space(can)
    width, height = cols * TILE + 110, rows * TILE + 110  # + the colour bar, title and legend
    plt, fig = _figure((width, height))
    fig.subplots_adjust(left=40 / width, right=1 - 110 / width, top=1 - 65 / height,
                        bottom=60 / height, hspace=0.25, wspace=0.2)  # fmt: skip
    im = None
    for k, i in enumerate(idx):
        ax = fig.add_subplot(rows, cols, k + 1)
        row = ds.get(i, decode=True)
        im = draw_window(ax, row, ds.path(int(row["path_index"])), can, space, small=True)
        ax.set_title(
            f"#{i}  w{int(row['world_index'])} p{int(row['path_index'])}  "
            f"rho {float(row['rho']):.1f} m",
            fontsize=8,
        )
        ax.tick_params(labelsize=6)
    if im is not None:
        handles, labels = fig.axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=8, frameon=False)
        cax = fig.add_axes((1 - 80 / width, 0.2, 18 / width, 0.6))
        fig.colorbar(im, cax=cax, label="signed distance (m)")
    fig.suptitle(
        f"{_name(ds)}: {len(idx)} samples (canonical frame, x_s towards the local goal, m)",
        fontsize=10,
        y=1 - 12 / height,
        va="top",
    )
    _save(plt, fig, out)
    return idx


def _complete_rows(ds, table: str, field: str, max_rows: int | None = None, progress=None):
    """The rows of ``table/field`` of the complete shards (at most ``max_rows``)."""
    k = 0 if table == "samples" else 1
    parts, n = [], 0
    for s in ds.completed_shards():
        v = np.asarray(getattr(ds, table)[field][ds.shard_rows(s)[k]])
        parts.append(v)
        n += len(v)
        if progress is not None:
            progress(1)
        if max_rows is not None and n >= max_rows:
            break
    arr = getattr(ds, table)[field]
    if not parts:
        return np.zeros((0, *arr.shape[1:]), dtype=arr.dtype)
    return np.concatenate(parts)[:max_rows]


def _hist(ax, v, title: str, unit: str, color: str, q: dict | None = None, rng=None) -> None:
    """A histogram with counts on the y axis and the stored quantiles q05, q50, q95 marked."""
    ax.hist(v, bins=50, color=color, range=rng)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(unit, fontsize=8)
    ax.set_ylabel("count", fontsize=8)
    ax.tick_params(labelsize=7)
    for key, ls in (("q05", ":"), ("q50", "--"), ("q95", ":")):
        if q and isinstance(q.get(key), (int, float)):
            ax.axvline(q[key], color="k", ls=ls, lw=1)


def plot_stats(
    path: str | os.PathLike,
    out: str | os.PathLike,
    max_rows: int = 200_000,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Histograms: rho, path length, clearance, path cost, the solver mix (paths), and each
    control point's radius r_i (m) and angle theta_i (deg) decoded from a_norm; the stored
    quantiles q05 / q50 / q95 as dashed lines. Returns the counts drawn."""
    from autopath_data.dataset.reader import open_dataset

    ds = open_dataset(path)
    st = ds.metadata.get("stats") or {}
    rho = _complete_rows(ds, "samples", "rho", max_rows, progress)
    act = _complete_rows(ds, "samples", "action", max_rows)
    length = _complete_rows(ds, "paths", "length")
    clr = _complete_rows(ds, "paths", "min_clearance")
    cost = _complete_rows(ds, "paths", "cost")
    solver = _complete_rows(ds, "paths", "solver_id").astype(np.int64)
    can = ds.metadata["canonical"]
    space = action_space(can)
    n = int(can["action_space"]["n"])
    r, th = space.polar(act) if len(act) else (np.zeros((0, n)), np.zeros((0, n)))
    plt, fig = _figure(STATS_SIZE)
    ncol = max(6, n)
    gs = fig.add_gridspec(3, ncol)
    top = (
        (rho, "goal range rho", "m", "tab:blue", "samples/rho"),
        (length, "path length", "m", "tab:green", "paths/length"),
        (clr, "min clearance (fcl)", "m", "tab:orange", "paths/min_clearance"),
        (cost, "travel time (cost)", "s", "tab:brown", "paths/cost"),
    )
    for j, (v, title, unit, color, key) in enumerate(top):
        _hist(fig.add_subplot(gs[0, j]), v, title, unit, color, st.get(key))
    ax = fig.add_subplot(gs[0, 4])
    names = list(ds.metadata.get("solvers") or [])
    counts = np.bincount(solver, minlength=max(len(names), 1))
    labels = [names[i] if i < len(names) else str(i) for i in range(len(counts))]
    bars = ax.bar(labels, counts, color="tab:purple")
    ax.bar_label(bars, fontsize=7)
    ax.set_title("solver mix", fontsize=9)
    ax.set_ylabel("paths", fontsize=8)
    ax.tick_params(labelsize=7)
    ax = fig.add_subplot(gs[0, 5])
    per_path = np.bincount(_complete_rows(ds, "samples", "path_index", max_rows).astype(np.int64))
    hist = np.bincount(per_path[per_path > 0])  # hist[k]: paths with k samples
    k = np.flatnonzero(hist)
    bars = ax.bar(k, hist[k])
    ax.bar_label(bars, fontsize=7)
    ax.set_title("samples per path", fontsize=9)
    ax.set_xlabel("samples (poses) of one path", fontsize=8)
    ax.set_ylabel("paths", fontsize=8)
    ax.tick_params(labelsize=7)
    r_max = np.asarray(space.r_bounds)
    lo, hi = (
        np.degrees(can["action_space"]["theta_min"]),
        np.degrees(can["action_space"]["theta_max"]),
    )
    for i in range(n):
        _hist(fig.add_subplot(gs[1, i]), r[:, i], f"r_{i + 1} (max {r_max[i]:.2f} m)", "m",
              "tab:red", rng=(0, float(r_max[i])))  # fmt: skip
        _hist(fig.add_subplot(gs[2, i]), np.degrees(th[:, i]), f"theta_{i + 1}", "deg",
              "tab:cyan", rng=(lo, hi))  # fmt: skip
    fig.suptitle(
        f"{_name(ds)}: {len(rho):,} of {len(ds):,} samples, {len(length):,} paths, "
        f"{len(ds.completed_shards())} shards (dashed: stored median, dotted: q05 / q95)",
        fontsize=11,
    )
    fig.tight_layout()
    _save(plt, fig, out)
    return {"samples": int(len(rho)), "paths": int(len(length))}


def plot_coverage(
    path: str | os.PathLike, out: str | os.PathLike, progress=None, max_rows: int = 50_000
) -> dict:
    """Where the data is: start and goal density over the worlds' bounds (paths/start,
    paths/goal; every world drawn in its own coordinates), the mean occupancy (SDF < 0) of
    each cell of the canonical window, and the mean decoded action over it (at most
    ``max_rows`` windows; ``progress(1)`` after each shard read)."""
    from autopath_data.dataset.reader import open_dataset

    ds = open_dataset(path)
    start = _complete_rows(ds, "paths", "start")
    goal = _complete_rows(ds, "paths", "goal")
    bounds = np.asarray(ds.group["worlds/bounds"][:], np.float64)
    ext = (
        (bounds[:, 0].min(), bounds[:, 2].max(), bounds[:, 1].min(), bounds[:, 3].max())
        if len(bounds)
        else (0, 1, 0, 1)
    )
    can = ds.metadata["canonical"]
    codec = can["sdf_codec"]
    occ, count = None, 0
    zero = int(np.ceil(-codec["lo"] / codec["quantum"] - 1e-9))  # codes below it are < 0 m
    for s in ds.completed_shards():
        if count >= max_rows:
            break
        codes = np.asarray(ds.samples["sdf"][ds.shard_rows(s)[0]])[: max_rows - count]
        o = (codes < zero).sum(0, dtype=np.int64)
        occ = o if occ is None else occ + o
        count += len(codes)
        if progress is not None:
            progress(1)
    plt, fig = _figure(COVERAGE_SIZE)
    axes = [fig.add_subplot(1, 3, k + 1) for k in range(3)]
    for ax, pts, title in ((axes[0], start, "start"), (axes[1], goal, "goal")):
        h = ax.hist2d(pts[:, 0], pts[:, 1], bins=40, range=[ext[:2], ext[2:]], cmap="viridis",
                      cmin=1)  # fmt: skip
        fig.colorbar(h[3], ax=ax, label="paths per bin", shrink=0.8)
        ax.set_title(f"{title} density ({len(pts):,} paths)", fontsize=10)
        ax.set_xlabel("x (m), world")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
    ax = axes[2]
    (gx0, gx1), (gy0, gy1) = can["grid"]["x"], can["grid"]["y"]
    frac = occ / max(1, count) if occ is not None else np.zeros(can["grid"]["shape"])
    im = ax.imshow(frac, origin="lower", extent=(gx0, gx1, gy0, gy1), cmap="magma", vmin=0,
                   vmax=max(0.05, float(frac.max())))  # fmt: skip
    fig.colorbar(im, ax=ax, label="fraction of windows occupied", shrink=0.8)
    act = _complete_rows(ds, "samples", "action", max_rows)
    space = action_space(can)
    if len(act) and space is not None:
        mean = np.asarray(space.path(act.astype(np.float64), 32)).mean(0)
        ax.plot(mean[:, 0], mean[:, 1], "-", color="tab:cyan", lw=2, label="mean decoded action")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), fontsize=8, frameon=False)
    ax.plot([0], [0], "w^", ms=8)
    ax.set_title(f"mean window occupancy ({count:,} windows)", fontsize=10)
    ax.set_xlabel("x_s (m), towards the local goal")
    ax.set_ylabel("y_s (m)")
    fig.suptitle(f"{_name(ds)}: coverage", fontsize=11)
    fig.tight_layout()
    _save(plt, fig, out)
    return {"paths": int(len(start)), "windows": int(count)}
