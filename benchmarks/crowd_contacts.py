"""How the pedestrian contacts of crowd runs came about, from the runs' saved episodes.

For every episode that ended in a pedestrian collision: the robot's commanded speed at the
contact, the robot's and the pedestrian's velocity along their line of centres at the
contact, the pedestrian's bearing from the robot's heading (front < 45 deg, side 45-135,
behind > 135: outside the 270 deg LiDAR), how many of the last ten cycles had no
feasible trajectory, and who closed the gap over the last second (the robot's and the
pedestrian's displacements along the line of centres one second before the contact). Prints
the counts over all runs given.

    .venv/bin/python benchmarks/crowd_contacts.py runs/c55-ap-s0 runs/c55-ap-s1 ...
    .venv/bin/python benchmarks/crowd_contacts.py runs/c55-ap-s0 --picture 44 --out c.png

``--picture I``: a close-up of episode I of the first run's last ``--seconds`` s: the robot
(blue) and the pedestrian it touched (orange) every 0.5 s (darker = later), the other
pedestrians within 3 m at the contact (grey), the contact marked.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from autopath_data.evaluate.records import load_arrays, load_run


def contact(run: Path, index: int, arrays: dict | None = None) -> dict[str, float]:
    """The contact of one episode (robot at its last pose, the nearest pedestrian);
    ``arrays``: the episode's arrays when already loaded."""
    a = load_arrays(run, index) if arrays is None else arrays
    pose, cmd, ped, feas = a["pose"], a["cmd"], a["ped_xy"].astype(np.float64), a["feasible"]
    p = pose[-1, :2]
    d = np.hypot(*(ped[-1] - p).T)
    j = int(np.argmin(d))
    u = (ped[-1, j] - p) / d[j]
    heading = np.array([np.cos(pose[-1, 2]), np.sin(pose[-1, 2])])
    ped_v = (ped[-1, j] - ped[-2, j]) / float(a["t"][-1] - a["t"][-2])
    bearing = np.degrees(np.arctan2(u[1], u[0]) - pose[-1, 2])
    k = int(np.searchsorted(a["t"], a["t"][-1] - 1.0 - 1e-9))  # one second before
    u0 = ped[k, j] - pose[k, :2]
    u0 /= np.hypot(*u0)
    return {
        "v": float(cmd[-1, 0]),
        "robot_closing": float(cmd[-1, 0] * heading @ u),
        "ped_closing": float(-ped_v @ u),
        "bearing": float(abs((bearing + 180.0) % 360.0 - 180.0)),
        "infeasible_last10": int((~feas[-10:]).sum()),
        "robot_closed_1s": float((pose[-1, :2] - pose[k, :2]) @ u0),
        "ped_closed_1s": float(-(ped[-1, j] - ped[k, j]) @ u0),
    }


def picture(run: Path, index: int, out: Path, seconds: float) -> None:
    """The close-up of one episode's end (see the module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from autopath_data.evaluate.suites import build_world
    from autopath_data.worlds.render import draw_obstacles

    cfg, _ = load_run(run)
    a = load_arrays(run, index)
    t, pose, ped = a["t"], a["pose"], a["ped_xy"]
    c = contact(run, index, a)
    p = pose[-1, :2]
    near = np.hypot(*(ped[-1] - p).T) < 3.0
    fig, ax = plt.subplots(figsize=(6, 6))
    draw_obstacles(ax, build_world(cfg, index))
    ks = [k for k in range(len(t)) if t[-1] - t[k] <= seconds + 1e-9][::-5][::-1]
    j = int(np.argmin(np.hypot(*(ped[-1] - p).T)))
    for q in ped[-1][near]:  # the others, at the contact
        ax.add_patch(Circle(q, cfg.crowd.radius, fill=False, color="0.6"))
    for n, k in enumerate(ks):
        alpha = 0.15 + 0.85 * (n + 1) / len(ks)
        ax.add_patch(Circle(pose[k, :2], cfg.robot.radius, color="tab:blue", alpha=alpha))
        ax.add_patch(Circle(ped[k, j], cfg.crowd.radius, color="tab:orange", alpha=alpha))
    ax.plot(*pose[-int(seconds / cfg.robot.dt) - 1 :, :2].T, color="tab:blue", lw=1)
    ax.plot(*p, "x", color="red", ms=12, mew=3)
    ax.set_xlim(p[0] - 3, p[0] + 3)
    ax.set_ylim(p[1] - 3, p[1] + 3)
    ax.set_aspect("equal")
    ax.set_title(f"{cfg.suite} {cfg.method} ep {index}: last {seconds:g} s, discs every 0.5 s\n"
                 f"robot {c['v']:.2f} m/s at contact, pedestrian closing {c['ped_closing']:.2f} "
                 f"m/s, bearing {c['bearing']:.0f} deg", fontsize=9)  # fmt: skip
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="autopath-eval run directories.")
    ap.add_argument("--picture", type=int, default=None, metavar="I")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--out", default="contact.png")
    args = ap.parse_args()
    if args.picture is not None:
        picture(Path(args.runs[0]), args.picture, Path(args.out), args.seconds)
        return
    rows = []
    for run in map(Path, args.runs):
        for e in json.loads((run / "summary.json").read_text())["episodes"]:
            if e["status"] == "collision_pedestrian":
                rows.append(contact(run, e["index"]))
    if not rows:
        print("no pedestrian contacts")
        return
    v = np.array([r["v"] for r in rows])
    rc = np.array([r["robot_closing"] for r in rows])
    pc = np.array([r["ped_closing"] for r in rows])
    b = np.array([r["bearing"] for r in rows])
    inf = np.array([r["infeasible_last10"] for r in rows])
    print(f"pedestrian contacts: {len(rows)}")
    print(f"robot standing (v < 0.02 m/s): {int((v < 0.02).sum())}")
    print(f"robot closing faster than the pedestrian: {int((rc > pc).sum())}; robot closing "
          f"<= {rc.max():.2f} m/s, pedestrian median {np.median(pc):.2f} m/s")  # fmt: skip
    print(f"bearing front / side / behind: {int((b < 45).sum())} / "
          f"{int(((b >= 45) & (b <= 135)).sum())} / {int((b > 135).sum())}")  # fmt: skip
    print(f"no feasible trajectory in >= 6 of the last 10 cycles: {int((inf >= 6).sum())}")
    r1 = np.array([r["robot_closed_1s"] for r in rows])
    p1 = np.array([r["ped_closed_1s"] for r in rows])
    print(f"over the last second the gap closed by: robot median {np.median(r1):.2f} m, "
          f"pedestrian median {np.median(p1):.2f} m; the robot closed more in "
          f"{int((r1 > p1).sum())}")  # fmt: skip


if __name__ == "__main__":
    main()
