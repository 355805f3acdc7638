"""``autopath-data world FAMILY --seed S --out DIR [--set key=value ...]``: make one world and
write its picture, mesh and ROS map; print a one-line summary."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from autopath_data.config import apply_overrides
from autopath_data.worlds.world import DEFAULT_RESOLUTION


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "world",
        help="make a world; write world.png, world.obj/.stl/.glb, world.pgm + world.yaml",
        description=__doc__.splitlines()[0],
    )
    p.add_argument(
        "family", help="world family (random_dense, rects, cellular, rooms, barn, rosmap)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed (for barn: the world index 0..299)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="family parameter override (TOML value), repeatable",
    )
    p.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION, help="grid spacing (m)")
    p.add_argument("--height", type=float, default=1.0, help="mesh wall height (m)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from autopath_data.worlds.export import MESH_FORMATS, export_rosmap, world_mesh
    from autopath_data.worlds.families import make_world
    from autopath_data.worlds.render import render_world

    params = apply_overrides({}, args.set)
    t0 = time.perf_counter()
    world = make_world(args.family, params, args.seed, resolution=args.resolution)
    build_ms = 1e3 * (time.perf_counter() - t0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = None
    if args.family == "barn":
        from autopath_data.worlds.barn import barn_reference_path

        paths = [barn_reference_path(args.seed)]
    render_world(world, out / "world.png", paths=paths)
    mesh = world_mesh(world, height=args.height)
    for ext in MESH_FORMATS:  # one mesh, three files
        mesh.export(str(out / f"world{ext}"))
    export_rosmap(world, out, "world")
    x0, y0, x1, y1 = world.bounds
    print(
        f"world family={world.family} seed={world.seed} size={x1 - x0:.2f}x{y1 - y0:.2f}m "
        f"grid={world.nx}x{world.ny}@{world.resolution:g}m primitives={world.n_primitives} "
        f"free={world.free_fraction():.3f} hash={world.content_hash} build_ms={build_ms:.1f} "
        f"out={out}"
    )
    return 0
