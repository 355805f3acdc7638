"""Dataset pictures (matplotlib, Agg backend): stats histograms and one sample's view."""

from __future__ import annotations

import os

import numpy as np

from autopath_data.inspect.common import canonical_segment

STATS_SIZE = (1400, 900)  # pixels (width, height) of ``plot_stats``
SHOW_SIZE = (1400, 650)  # pixels of ``plot_sample``
DPI = 100


def _figure(size: tuple[int, int]):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=(size[0] / DPI, size[1] / DPI), dpi=DPI)


def plot_stats(path: str | os.PathLike, out: str | os.PathLike, max_rows: int = 200_000) -> None:
    """Histograms of rho, each action dimension, path length, clearance and the solver mix."""
    from autopath_data.dataset.reader import open_dataset

    ds = open_dataset(path)
    done = ds.completed_shards()
    rows = [ds.shard_rows(s) for s in done]

    def take(tab, f: str, k: int) -> np.ndarray:
        if not rows:
            return np.zeros((0, *tab[f].shape[1:]), dtype=tab[f].dtype)
        return np.concatenate([np.asarray(tab[f][r[k]]) for r in rows])

    rho, act = take(ds.samples, "rho", 0)[:max_rows], take(ds.samples, "action", 0)[:max_rows]
    length, clr = take(ds.paths, "length", 1), take(ds.paths, "min_clearance", 1)
    solver = take(ds.paths, "solver_id", 1).astype(np.int64)
    d = act.shape[1] if act.ndim == 2 else 0
    plt, fig = _figure(STATS_SIZE)
    ncol = max(4, (d + 1) // 2)
    gs = fig.add_gridspec(3, ncol)
    ax = fig.add_subplot(gs[0, 0])
    ax.hist(rho, bins=50, color="tab:blue")
    ax.set_title("rho (m)")
    ax = fig.add_subplot(gs[0, 1])
    ax.hist(length, bins=50, color="tab:green")
    ax.set_title("path length (m)")
    ax = fig.add_subplot(gs[0, 2])
    ax.hist(clr, bins=50, color="tab:orange")
    ax.set_title("min clearance (m)")
    ax = fig.add_subplot(gs[0, 3])
    names = list(ds.metadata.get("solvers") or [])
    counts = np.bincount(solver, minlength=max(len(names), 1))
    ax.bar(
        [names[i] if i < len(names) else str(i) for i in range(len(counts))],
        counts,
        color="tab:purple",
    )
    ax.set_title("solver mix (paths)")
    n = d // 2
    for j in range(d):
        ax = fig.add_subplot(gs[1 + j // ncol, j % ncol]) if j < 2 * ncol else None
        if ax is None:
            break
        ax.hist(act[:, j], bins=50, range=(-1, 1), color="tab:red" if j < n else "tab:cyan")
        ax.set_title(f"a_norm {'r' if j < n else 'theta'}_{j % n + 1}", fontsize=9)
    fig.suptitle(f"{ds.location.url}: {len(ds)} samples, {ds.n_paths} paths, {len(done)} shards")
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    plt.close(fig)


def plot_sample(path: str | os.PathLike, index: int, out: str | os.PathLike) -> None:
    """Left: the world with the expert path, pose and local goal. Right: the canonical SDF
    heatmap with the decoded action spline, its control points and the expert segment."""
    from autopath_data.dataset.reader import open_dataset
    from autopath_data.errors import DatasetError

    ds = open_dataset(path)
    if not 0 <= index < len(ds):
        raise DatasetError(f"--index: {index} out of range [0, {len(ds)})")
    row = ds.get(int(index), decode=True)
    rec = ds.path(int(row["path_index"]))
    world = ds.world(int(row["world_index"]))
    can = ds.metadata["canonical"]
    plt, fig = _figure(SHOW_SIZE)
    ax0, ax1 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    x0, y0, x1, y1 = world.bounds
    ax0.imshow(
        world.occupancy, origin="lower", extent=(x0, x1, y0, y1), cmap="Greys", vmin=0, vmax=1.5
    )
    ax0.plot(
        rec["points"][:, 0], rec["points"][:, 1], "-", color="tab:blue", lw=1.5, label="expert path"
    )
    ax0.plot(*rec["start"], "go", label="start")
    ax0.plot(*rec["goal"], "r*", ms=12, label="goal")
    px, py, yaw = (float(v) for v in row["pose"])
    ax0.arrow(
        px, py, 0.4 * np.cos(yaw), 0.4 * np.sin(yaw), width=0.03, color="tab:orange", label="pose"
    )
    ax0.plot(*row["local_goal"], "mx", ms=10, mew=2, label="local goal")
    ax0.set_aspect("equal")
    ax0.set_title(
        f"world {int(row['world_index'])} ({world.family}), path {int(row['path_index'])}"
    )
    ax0.legend(loc="upper right", fontsize=8)
    gx, gy = can["grid"]["x"], can["grid"]["y"]
    lim = max(abs(can["sdf_codec"]["lo"]), abs(can["sdf_codec"]["hi"]))
    im = ax1.imshow(
        row["sdf"],
        origin="lower",
        extent=(gx[0], gx[1], gy[0], gy[1]),
        cmap="RdBu",
        vmin=-lim,
        vmax=lim,
    )
    fig.colorbar(im, ax=ax1, label="SDF (m)")
    ax1.contour(
        np.linspace(gx[0], gx[1], row["sdf"].shape[1]),
        np.linspace(gy[0], gy[1], row["sdf"].shape[0]),
        row["sdf"],
        levels=[0.0],
        colors="k",
        linewidths=1,
    )
    seg = canonical_segment(
        rec["points"],
        row["pose"],
        float(row["frame_yaw"]),
        float(row["arclength"]),
        row["local_goal"],
    )
    ax1.plot(seg[:, 0], seg[:, 1], "-", color="tab:blue", lw=2, label="expert segment")
    title = f"sample {index}: rho {float(row['rho']):.2f} m (canonical frame)"
    try:
        from autopath_data.canonical import PolarActionSpace

        sp = PolarActionSpace(
            **{k: can["action_space"][k] for k in ("n", "r_max", "theta_min", "theta_max")}
        )
        a = row["action"].astype(np.float64)[None]
        curve = np.asarray(sp.path(a, 50))[0]
        ax1.plot(curve[:, 0], curve[:, 1], "-", color="tab:orange", lw=2, label="decoded action")
        cp = np.asarray(sp.decode(a))[0]
        if cp.ndim == 2 and cp.shape[-1] == 2:
            ax1.plot(cp[:, 0], cp[:, 1], "o", color="tab:orange", ms=5, label="control points")
    except (ImportError, AttributeError, TypeError, ValueError) as e:
        title += f"\n(action not decoded: {type(e).__name__})"
    ax1.plot([0], [0], "k^", ms=8)
    ax1.set_xlim(gx[0], gx[1])
    ax1.set_ylim(gy[0], gy[1])
    ax1.set_aspect("equal")
    ax1.set_title(title)
    ax1.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
