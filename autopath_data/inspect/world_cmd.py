"""``autopath-data world FAMILY --seed S --out DIR [--set key=value ...]``: make one world and
write its picture, mesh and ROS map; print a one-line summary."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from autopath_data.cli import add_command
from autopath_data.config import apply_overrides, check_range
from autopath_data.errors import WorldError
from autopath_data.inspect.common import add_options
from autopath_data.worlds.world import DEFAULT_RESOLUTION

OPTIONS = {
    "family": {
        "metavar": "FAMILY",
        "help": "World family: random_dense, rects, cellular, rooms, barn or rosmap.",
    },
    "--seed": {
        "type": int,
        "default": 0,
        "metavar": "S",
        "help": "Seed of the world (for barn: the world index, 0 to 299).",
    },
    "--out": {"required": True, "metavar": "DIR", "help": "Output folder (created when missing)."},
    "--set": {
        "action": "append",
        "default": [],
        "metavar": "KEY=VALUE",
        "help": "Override a family parameter (a TOML value), e.g. rows=4 or path=map.yaml for "
        "rosmap; repeatable.",
    },
    "--resolution": {
        "type": float,
        "default": DEFAULT_RESOLUTION,
        "metavar": "METRES",
        "help": "Grid spacing of the occupancy and SDF grids.",
    },
    "--height": {
        "type": float,
        "default": 1.0,
        "metavar": "METRES",
        "help": "Wall height of the exported meshes.",
    },
    "--json": {"action": "store_true", "help": "Print the summary as JSON."},
}


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "world",
        help="Make one world and write its picture, meshes and ROS map.",
        description="Make one world and write world.png, world.obj, world.stl, world.glb and "
        "world.pgm + world.yaml (a ROS map_server map) into a folder; print a one-line "
        "summary.",
        example=(
            "autopath-data world rooms --seed 3 --out world/ --set rows=4",
            "autopath-data world barn --seed 6 --out barn6/ --json",
        ),
    )
    add_options(p, OPTIONS, OPTIONS)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from autopath_data.worlds.export import MESH_FORMATS, export_rosmap, world_mesh
    from autopath_data.worlds.families import make_world
    from autopath_data.worlds.render import render_world

    check_range(args.seed, "--seed", 0, 2**63, hi_open=True)
    check_range(args.height, "--height", 0, 100, lo_open=True, unit="m")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise WorldError(f"--out: {out} exists and is not a directory")
    params = apply_overrides({}, args.set)
    t0 = time.perf_counter()
    world = make_world(args.family, params, args.seed, resolution=args.resolution)
    build_ms = 1e3 * (time.perf_counter() - t0)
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
    rep = {
        "family": world.family,
        "seed": int(world.seed),
        "size_m": [round(x1 - x0, 6), round(y1 - y0, 6)],
        "grid": [int(world.nx), int(world.ny)],
        "resolution": float(world.resolution),
        "primitives": int(world.n_primitives),
        "free": round(float(world.free_fraction()), 6),
        "hash": world.content_hash,
        "build_ms": round(build_ms, 1),
        "out": str(out),
    }
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0
    print(
        f"world family={world.family} seed={world.seed} size={x1 - x0:.2f}x{y1 - y0:.2f}m "
        f"grid={world.nx}x{world.ny}@{world.resolution:g}m primitives={world.n_primitives} "
        f"free={rep['free']:.3f} hash={world.content_hash} build_ms={build_ms:.1f} out={out}"
    )
    return 0
