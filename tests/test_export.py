"""Mesh export (.obj/.stl/.glb) and ROS map_server maps: writing, reading, round trips, errors."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from autopath_data.errors import ConfigError, WorldError
from autopath_data.worlds.export import export_mesh, export_rosmap, world_mesh
from autopath_data.worlds.families import make_world
from autopath_data.worlds.rosmap import read_pgm, read_rosmap, write_pgm
from autopath_data.worlds.world import World

SQUARE = np.array([[0.0, 3.0], [2.0, 3.0], [2.0, 5.0], [1.0, 4.0], [0.0, 5.0]])  # concave, area 3


def _world():
    return World(
        (0, 0, 5, 5), circles=[[1, 1, 0.5]], boxes=[[3.5, 3, 1, 0.5, 0.3]], polygons=[SQUARE]
    )


def test_mesh_is_watertight_with_exact_volume():
    m = world_mesh(_world(), height=2.0, sections=32)
    circle_area = 0.5 * 32 * 0.5**2 * np.sin(2 * np.pi / 32)
    assert m.is_watertight and m.volume == pytest.approx(2.0 * (circle_area + 0.5 + 3.0))
    assert np.allclose(m.bounds[:, 2], [0, 2])


@pytest.mark.parametrize("ext", [".obj", ".stl", ".glb"])
def test_mesh_files_load_back_with_bounds(tmp_path, ext):
    w = make_world("rects", {}, 0)
    path = export_mesh(w, tmp_path / f"w{ext}", height=1.5)
    m = trimesh.load(path, force="mesh")
    assert np.allclose(m.bounds, [[0, 0, 0], [10, 10, 1.5]], atol=1e-5)
    assert len(m.faces) == 12 * len(w.boxes)


def test_mesh_bad_format_and_height(tmp_path):
    with pytest.raises(ConfigError, match="mesh format"):
        export_mesh(_world(), tmp_path / "w.ply")
    with pytest.raises(ConfigError):
        world_mesh(_world(), height=0.0)


@pytest.mark.parametrize("family", ["cellular", "random_dense", "rooms"])
def test_rosmap_round_trip(tmp_path, family):
    w = make_world(family, {}, 2)
    _, yml = export_rosmap(w, tmp_path, "m")
    w2 = make_world("rosmap", {"path": str(yml)}, 0, resolution=w.resolution)
    gx, gy = np.meshgrid(w.xs, w.ys)
    occ2 = w2.occupied(np.stack([gx.ravel(), gy.ravel()], 1)).reshape(w.shape)
    boundary = np.abs(w.sdf) < 1e-6  # nodes exactly on an obstacle edge
    assert np.array_equal(occ2[~boundary], w.occupancy[~boundary])
    assert w2.bounds[0] == pytest.approx(w.bounds[0] - w.resolution / 2)
    assert len(w2.boxes) < w.occupancy.sum() / 4  # pixels merged into rectangles


def test_pgm_ascii_negate_yaw_and_unknown(tmp_path):
    img = np.full((4, 6), 254, dtype=np.uint8)
    img[0, 0] = 0  # top-left occupied
    img[3, 5] = 128  # unknown
    (tmp_path / "a.pgm").write_text("P2\n# c\n6 4\n255\n" + " ".join(map(str, img.ravel())) + "\n")
    write_pgm(tmp_path / "b.pgm", img)
    assert np.array_equal(read_pgm(tmp_path / "a.pgm"), read_pgm(tmp_path / "b.pgm"))
    (tmp_path / "m.yaml").write_text(
        "image: a.pgm\nresolution: 0.5\norigin: [1.0, 2.0, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    m = read_rosmap(tmp_path / "m.yaml")
    assert m.occupied.sum() == 1 and m.occupied[0, 0] and m.unknown[3, 5]
    w = make_world("rosmap", {"path": str(tmp_path / "m.yaml")}, 0, resolution=0.1)
    assert w.bounds == (1.0, 2.0, 4.0, 4.0)
    assert len(w.boxes) == 2 and w.occupied(np.array([[1.25, 3.75], [3.75, 2.25]])).all()
    w = make_world(
        "rosmap", {"path": str(tmp_path / "m.yaml"), "unknown": "free"}, 0, resolution=0.1
    )
    assert len(w.boxes) == 1
    (tmp_path / "n.yaml").write_text(
        "image: b.pgm\nresolution: 0.5\norigin: [0, 0, 1.5707963267948966]\n"
        "negate: 1\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    w = make_world("rosmap", {"path": str(tmp_path / "n.yaml")}, 0, resolution=0.1)
    # negated: 254 is occupied, 0 free; rotated a quarter turn about the origin
    assert (
        np.allclose(w.bounds, (-2.0, 0.0, 0.0, 3.0))
        and not w.occupied(np.array([[-1.75, 0.25]]))[0]
    )


@pytest.mark.parametrize(
    ("yaml_text", "match"),
    [
        ("image: [unclosed\n", "not a map YAML"),
        ("just a string\n", "not a map YAML"),
        ("image: m.pgm\nresolution: 0.05\n", "missing origin"),
        ("image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n", "resolution"),
        ("image: m.pgm\nresolution: 0.05\norigin: zero\n", "origin"),
        ("image: notpgm.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "not a PGM"),
        ("image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "cannot read"),
        ("image: trunc.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "truncated"),
    ],
)
def test_not_a_map_names_the_file(tmp_path, yaml_text, match):
    (tmp_path / "notpgm.pgm").write_text("hello, not an image")
    (tmp_path / "trunc.pgm").write_bytes(b"P5\n10 10\n255\n" + bytes(20))
    (tmp_path / "map.yaml").write_text(yaml_text)
    with pytest.raises(WorldError, match=match) as e:
        make_world("rosmap", {"path": str(tmp_path / "map.yaml")}, 0)
    assert "map.yaml" in str(e.value) or ".pgm" in str(e.value)
