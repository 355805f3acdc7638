"""Throughput of the fcl path check (``autopath_data.worlds.collision.check_path``).

Paths: collision-free random walks of ``--length`` m through a ``random_dense`` 10 x 10 m
world (drawn with the SDF only to find free paths; the check itself never uses it), plus the
same number of unconstrained walks (mostly colliding). Prints a markdown table of paths/s on
one core.

    .venv/bin/python benchmarks/collision.py --paths 2000 --length 5
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopath_data.worlds.collision import FclScene, check_path
from autopath_data.worlds.families import make_world
from autopath_data.worlds.footprint import Footprint


def free_walks(world, radius, n, length, step, rng, free=True):
    """Smooth random walks [n, M, 2], M = length/step + 1 (free: SDF >= radius + 2 cm)."""
    m = int(round(length / step)) + 1
    out = []
    while len(out) < n:
        p = rng.uniform(world.bounds[0] + 1, world.bounds[2] - 1, 2)
        if free and world.signed_distance(p[None])[0] < radius + 0.05:
            continue
        pts, th = [p], rng.uniform(0, 2 * np.pi)
        for _ in range(m - 1):
            for _try in range(20):
                th2 = th + rng.normal(0, 0.25 if _try == 0 else 1.0)
                q = pts[-1] + step * np.array([np.cos(th2), np.sin(th2)])
                sub = pts[-1] + np.linspace(0, 1, 5)[:, None] * (q - pts[-1])
                ok = world.in_bounds(q[None], radius)[0]
                if ok and (not free or world.signed_distance(sub).min() >= radius + 0.02):
                    th = th2
                    break
            else:
                break
            pts.append(q)
        if len(pts) == m:
            out.append(np.array(pts))
    return np.array(out)


def rate(scene, paths, fp, **kw):
    t = time.perf_counter()
    res = [check_path(scene, p, fp, **kw) for p in paths]
    dt = time.perf_counter() - t
    return len(paths) / dt, sum(r.collision for r in res) / len(res)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=2000)
    ap.add_argument("--length", type=float, default=5.0)
    ap.add_argument("--points", type=int, default=64, help="points per path")
    ap.add_argument("--density", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    world = make_world("random_dense", {"density": args.density}, args.seed)
    t = time.perf_counter()
    scene = FclScene.from_world(world)
    t_scene = time.perf_counter() - t
    disc = Footprint("disc", radius=0.2)
    box = Footprint("box", length=0.5, width=0.4)
    step = args.length / (args.points - 1)
    # free: centre SDF >= radius + 2 cm; the box also needs its sweep margin (<= spacing)
    free = free_walks(world, disc.radius, args.paths, args.length, step, rng)
    nbox = max(1, args.paths // 4)
    box_free = free_walks(world, box.circumscribed_radius + 0.03, nbox, args.length, step, rng)
    wild = free_walks(world, 0.2, args.paths, args.length, step, rng, free=False)
    print(
        f"world: random_dense density {args.density}, {world.n_primitives} primitives, "
        f"{len(scene)} fcl pieces (scene built in {1e3 * t_scene:.1f} ms); "
        f"{args.paths} paths of {args.length} m, {args.points} points\n"
    )
    print("| footprint | paths | clearance | broadphase | paths/s (1 core) | colliding |")
    print("|---|---|---|---|---|---|")
    rows = [
        ("disc 0.2", disc, "free", free, False, "numpy"),
        ("disc 0.2", disc, "free", free, True, "numpy"),
        ("disc 0.2", disc, "random", wild, False, "numpy"),
        ("disc 0.2", disc, "random", wild, True, "numpy"),
        ("disc 0.2", disc, "free", free[: max(1, args.paths // 10)], False, "fcl"),
        ("disc 0.2", disc, "free", free[: max(1, args.paths // 10)], True, "fcl"),
        ("box 0.5x0.4", box, "free", box_free, False, "numpy"),
        ("box 0.5x0.4", box, "free", box_free, True, "numpy"),
        ("box 0.5x0.4", box, "random", wild[:nbox], False, "numpy"),
    ]
    for name, fp, kind, paths, clr, bp in rows:
        r, frac = rate(scene, paths, fp, clearance=clr, broadphase=bp)
        print(f"| {name} | {kind} x{len(paths)} | {clr} | {bp} | {r:,.0f} | {100 * frac:.0f} % |")


if __name__ == "__main__":
    main()
