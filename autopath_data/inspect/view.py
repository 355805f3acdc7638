"""``autopath-data view``: a dataset in the Rerun viewer (``pip install 'autopath-data[view]'``,
rerun-sdk 0.41, the viewer LeRobot uses).

One time step per sample on the timeline ``sample``:

- ``world/obstacles`` (the sample's world: boxes, polygons, circles), ``world/path`` (the
  expert path), ``world/start`` / ``world/goal``, ``world/pose`` (position and heading),
  ``world/local_goal``, ``world/window`` (the canonical window's outline), ``world/lidar`` (the
  LiDAR returns, re-simulated noise-free), all in world metres;
- ``window/sdf`` (the canonical SDF as a colour image, the colours of ``show``; row 0 at the
  window's top, y_s = +2.1 m), ``window/action`` (the decoded action spline) with its
  ``window/control_points``, ``window/expert`` (the expert segment), ``window/local_goal`` and
  ``window/lidar``, in the image's pixels;
- ``scalars/rho`` (m) and ``scalars/r_i`` / ``scalars/theta_i`` (m, deg) of the action.

``record(store, indices, out=...)`` writes an ``.rrd`` file (``rerun view.rrd`` opens it);
``serve=True`` serves it to a web viewer instead.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from autopath_data.errors import DatasetError
from autopath_data.inspect.common import canonical_segment

APP = "autopath-data"


def _rerun():
    try:
        import rerun as rr
    except ImportError:
        raise DatasetError("view needs rerun-sdk: pip install 'autopath-data[view]'") from None
    return rr


def sdf_rgb(sdf: np.ndarray, codec: dict[str, float]) -> np.ndarray:
    """uint8 RGB [Gy, Gx, 3] of an SDF (m), row 0 at the top (largest y): the ``show`` colours
    (RdBu, the codec's range, diverging at 0 m)."""
    from matplotlib import colormaps
    from matplotlib.colors import TwoSlopeNorm

    norm = TwoSlopeNorm(vmin=min(codec["lo"], -1e-3), vcenter=0.0, vmax=max(codec["hi"], 1e-3))
    rgba = colormaps["RdBu"](norm(np.asarray(sdf, np.float64)[::-1]))
    return (255 * rgba[..., :3]).round().astype(np.uint8)


class _Pixels:
    """Canonical-frame metres -> pixel coordinates of ``sdf_rgb`` (x right, y down)."""

    def __init__(self, grid: dict[str, Any]):
        gy, gx = grid["shape"]
        (self.x0, x1), (y0, self.y1) = grid["x"], grid["y"]
        self.sx, self.sy = gx / (x1 - self.x0), gy / (self.y1 - y0)

    def __call__(self, pts) -> np.ndarray:
        p = np.asarray(pts, np.float64).reshape(-1, 2)
        return np.stack([(p[:, 0] - self.x0) * self.sx, (self.y1 - p[:, 1]) * self.sy], 1)


def _obstacles(rr, world) -> list:
    from autopath_data.worlds.primitives import box_corners

    strips = [np.vstack([c, c[:1]]) for c in box_corners(world.boxes)] if len(world.boxes) else []
    strips += [np.vstack([p, p[:1]]) for p in world.polygons]
    items = [rr.LineStrips2D(strips, colors=[80, 80, 80])] if strips else []
    if len(world.circles):
        c = world.circles
        items.append(rr.Points2D(c[:, :2], radii=c[:, 2], colors=[80, 80, 80]))
    return items


def record(
    store: str | os.PathLike,
    indices,
    out: str | os.PathLike | None = None,
    serve: bool = False,
    progress=None,
) -> dict[str, Any]:
    """Log the samples ``indices`` of ``store`` as a Rerun recording: into the file ``out``
    (``.rrd``), or served (``serve``: gRPC + a web viewer; returns its URL). ``progress(1)``
    after each sample."""
    from autopath_data.dataset.reader import open_dataset
    from autopath_data.inspect.plots import (
        action_space,
        lidar_returns,
        rotate,
        to_world,
        window_outline,
    )

    rr = _rerun()
    ds = open_dataset(store)
    can = ds.metadata["canonical"]
    space = action_space(can)
    px = _Pixels(can["grid"])
    rec = rr.RecordingStream(APP)
    url = None
    if serve:
        url = rec.serve_grpc()
        rr.serve_web_viewer(connect_to=url, open_browser=False)
    elif out is not None:
        rec.save(str(out))
    else:
        raise DatasetError("view: give --out FILE.rrd or --serve")
    shown_world = None
    idx = [int(i) for i in indices]
    for step, i in enumerate(idx):
        row = ds.get(i, decode=True)
        rec_path = ds.path(int(row["path_index"]))
        w = int(row["world_index"])
        world = ds.world(w)
        rec.set_time("sample", sequence=step)
        if w != shown_world:
            rec.log("world/obstacles", rr.Clear(recursive=True))
            for k, item in enumerate(_obstacles(rr, world)):
                rec.log(f"world/obstacles/{k}", item)
            shown_world = w
        pose_xy, yaw, head = row["pose"][:2], float(row["frame_yaw"]), float(row["pose"][2])
        rec.log("world/path", rr.LineStrips2D([rec_path["points"]], colors=[31, 119, 180]))
        rec.log("world/start", rr.Points2D([rec_path["start"]], radii=0.1, colors=[44, 160, 44]))
        rec.log("world/goal", rr.Points2D([rec_path["goal"]], radii=0.12, colors=[214, 39, 40]))
        rec.log("world/pose", rr.Arrows2D(origins=[pose_xy], vectors=[[0.5 * np.cos(head),
                0.5 * np.sin(head)]], colors=[0, 0, 0]))  # fmt: skip
        rec.log("world/local_goal", rr.Points2D([row["local_goal"]], radii=0.08,
                colors=[148, 103, 189]))  # fmt: skip
        win = to_world(window_outline(can), pose_xy, yaw)
        rec.log("world/window", rr.LineStrips2D([win], colors=[0, 0, 0]))
        lidar = lidar_returns(can, world, row["pose"])
        if lidar is not None:
            rec.log("world/lidar", rr.Points2D(to_world(lidar, pose_xy, head), radii=0.02,
                    colors=[44, 160, 44]))  # fmt: skip
            rec.log("window/lidar", rr.Points2D(px(rotate(lidar, head - yaw)), radii=0.5,
                    colors=[44, 160, 44]))  # fmt: skip
        rec.log("window/sdf", rr.Image(sdf_rgb(row["sdf"], can["sdf_codec"])))
        seg = canonical_segment(rec_path["points"], row["pose"], yaw, float(row["arclength"]),
                                row["local_goal"])  # fmt: skip
        rec.log("window/expert", rr.LineStrips2D([px(seg)], colors=[31, 119, 180]))
        rec.log("window/local_goal", rr.Points2D(px([[float(row["rho"]), 0.0]]), radii=2.0,
                colors=[148, 103, 189]))  # fmt: skip
        rec.log("scalars/rho", rr.Scalars(float(row["rho"])))
        if space is not None:
            a = np.asarray(row["action"], np.float64)[None]
            rec.log("window/action", rr.LineStrips2D([px(space.path(a, 50)[0])],
                    colors=[255, 127, 14]))  # fmt: skip
            rec.log("window/control_points", rr.Points2D(px(space.decode(a)[0]), radii=1.5,
                    colors=[255, 127, 14]))  # fmt: skip
            r, th = space.polar(a)
            for j in range(r.shape[1]):
                rec.log(f"scalars/r_{j + 1}", rr.Scalars(float(r[0, j])))
                rec.log(f"scalars/theta_{j + 1}", rr.Scalars(float(np.degrees(th[0, j]))))
        if progress is not None:
            progress(1)
    rec.flush()
    return {"samples": len(idx), "out": None if out is None else str(out), "url": url}
