"""Export a world: an extruded 3D mesh (.obj, .stl, .glb) and a ROS map_server map (PGM + YAML).

The mesh is in the world frame (m): obstacles stand on z = 0 and reach z = ``height``;
circles become ``sections``-sided prisms. The map's pixels are centred on the world's grid
nodes, so importing it back at the same resolution reproduces the occupancy grid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
import yaml

from autopath_data.errors import ConfigError
from autopath_data.worlds.primitives import box_corners, ear_clip
from autopath_data.worlds.rosmap import write_pgm
from autopath_data.worlds.world import World

MESH_FORMATS = (".obj", ".stl", ".glb")


def _prisms(rings: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed prisms from convex CCW rings [K, S, 2]: vertices [K*2S, 3], faces [K*(4S-4), 3]."""
    k, s, _ = rings.shape
    bottom = np.concatenate([rings, np.zeros((k, s, 1))], -1)
    top = np.concatenate([rings, np.full((k, s, 1), height)], -1)
    verts = np.concatenate([bottom, top], 1)  # [K, 2S, 3]
    i = np.arange(s)
    j = (i + 1) % s
    sides = np.concatenate([np.stack([i, j, s + j], 1), np.stack([i, s + j, s + i], 1)])
    fan = np.arange(1, s - 1)
    caps = np.concatenate(
        [
            np.stack([np.zeros_like(fan), fan + 1, fan], 1),
            np.stack([s + 0 * fan, s + fan, s + fan + 1], 1),
        ]
    )
    tmpl = np.concatenate([sides, caps])
    faces = tmpl[None] + (2 * s * np.arange(k))[:, None, None]
    return verts.reshape(-1, 3), faces.reshape(-1, 3)


def world_mesh(world: World, height: float = 1.0, sections: int = 32) -> trimesh.Trimesh:
    """One triangle mesh of every obstacle extruded from z = 0 to ``height`` m."""
    if not height > 0:
        raise ConfigError("height", f"must be > 0 m, got {height}")
    parts_v, parts_f, n = [], [], 0

    def add(v: np.ndarray, f: np.ndarray) -> None:
        nonlocal n
        parts_v.append(v)
        parts_f.append(f + n)
        n += len(v)

    c = world.circles
    if len(c):
        ang = 2 * np.pi * np.arange(sections) / sections
        ring = np.stack([np.cos(ang), np.sin(ang)], -1)
        add(*_prisms(c[:, None, :2] + c[:, None, 2:3] * ring[None], height))
    if len(world.boxes):
        add(*_prisms(box_corners(world.boxes), height))
    for poly in world.polygons:
        m = trimesh.creation.extrude_triangulation(poly, ear_clip(poly), height)
        add(np.asarray(m.vertices), np.asarray(m.faces))
    if not parts_v:
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    mesh = trimesh.Trimesh(np.concatenate(parts_v), np.concatenate(parts_f), process=False)
    return mesh


def export_mesh(world: World, path: str | Path, height: float = 1.0, sections: int = 32) -> Path:
    """Write the extruded mesh to ``path`` (.obj, .stl or .glb by suffix); returns the path."""
    path = Path(path)
    if path.suffix.lower() not in MESH_FORMATS:
        raise ConfigError(
            "path", f"mesh format must be one of {', '.join(MESH_FORMATS)}, got {path.name!r}"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    world_mesh(world, height, sections).export(str(path))
    return path


def export_rosmap(world: World, directory: str | Path, name: str = "world") -> tuple[Path, Path]:
    """Write ``name.pgm`` (occupied 0, free 254) and ``name.yaml`` for map_server.

    Pixel (row r, column i) is the grid node (i, ny - 1 - r): ``origin`` is the world's
    lower-left node minus half a resolution. Returns (pgm path, yaml path).
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    img = np.where(world.occupancy, 0, 254).astype(np.uint8)[::-1]
    pgm = write_pgm(d / f"{name}.pgm", img)
    res = world.resolution
    meta = {
        "image": pgm.name,
        "resolution": res,
        "origin": [world.bounds[0] - res / 2, world.bounds[1] - res / 2, 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        "mode": "trinary",
    }
    yml = d / f"{name}.yaml"
    yml.write_text(yaml.safe_dump(meta, sort_keys=False, default_flow_style=None))
    return pgm, yml
