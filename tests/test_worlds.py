"""The ``autopath-data world`` command and world pictures."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image

from autopath_data.inspect.cli import main
from autopath_data.worlds.families import make_world
from autopath_data.worlds.render import render_world
from autopath_data.worlds.world import World

FILES = ["world.png", "world.obj", "world.stl", "world.glb", "world.pgm", "world.yaml"]


def test_cli_world_writes_every_file(tmp_path, capsys):
    rc = main(
        [
            "world",
            "rooms",
            "--seed",
            "3",
            "--out",
            str(tmp_path),
            "--set",
            "rows=2",
            "--set",
            "door_width=1.0",
            "--height",
            "0.5",
        ]
    )
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0 and len(out) == 1
    line = out[0]
    w = make_world("rooms", {"rows": 2, "door_width": 1.0}, 3)
    for part in (
        "family=rooms",
        "seed=3",
        "size=10.00x10.00m",
        f"primitives={w.n_primitives}",
        f"hash={w.content_hash}",
        "build_ms=",
        "free=",
    ):
        assert part in line
    for name in FILES:
        assert (tmp_path / name).stat().st_size > 0
    assert np.allclose(trimesh.load(tmp_path / "world.stl").bounds[:, 2], [0, 0.5])
    w2 = make_world("rosmap", {"path": str(tmp_path / "world.yaml")}, 0)
    assert abs(w2.occupancy.mean() - w.occupancy.mean()) < 0.01


def test_cli_barn_world(tmp_path, capsys):
    assert (
        main(["world", "barn", "--seed", "6", "--out", str(tmp_path), "--resolution", "0.08"]) == 0
    )
    assert "family=barn seed=6" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["world", "nope"], "world.family: unknown family 'nope'"),
        (["world", "rects", "--set", "bogus=1"], "world.params.bogus: unknown key"),
        (["world", "rects", "--set", "size=-1"], "world.params.size: must be in (0, 1000] m"),
        (["world", "random_dense", "--set", "density=lots"], "world.params.density"),
        (["world", "barn", "--seed", "300"], "seed: BARN world index"),
        (["world", "rects", "--set", "novalue"], "key=value"),
        (["world", "rosmap", "--set", "path=MAP"], "not a map YAML"),
    ],
)
def test_cli_bad_input_exit_2_one_line(tmp_path, capsys, argv, needle):
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: [oops\n")
    argv = [a.replace("MAP", str(bad)) for a in argv] + ["--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith("autopath-data: error:")


def test_render_world_draws_obstacles_and_paths(tmp_path):
    w = make_world("rects", {}, 1)
    a = render_world(w, tmp_path / "a.png")
    b = render_world(
        w,
        tmp_path / "b.png",
        paths=[np.array([[1.0, 1.0], [9.0, 9.0]])],
        points=np.array([[5.0, 5.0]]),
        title="x",
    )
    ia, ib = np.asarray(Image.open(a).convert("RGB")), np.asarray(Image.open(b).convert("RGB"))
    assert a.exists() and ia.shape == ib.shape and ia.shape[0] > 300
    assert (np.abs(ia.astype(int) - ib).sum(-1) > 0).sum() > 100  # the path changed pixels
    grey = (np.abs(ia[..., 0].astype(int) - 89) < 6) & (ia[..., 0] == ia[..., 2])
    assert grey.mean() > 0.02  # obstacle fill (0.35 grey) is drawn


# ------------------------------------------------------------------ bounded inputs
def _peak_mb(fn) -> float:
    """Peak traced allocation (MB, numpy included) while ``fn()`` runs (it must raise)."""
    import tracemalloc

    tracemalloc.start()
    try:
        fn()
    except Exception as e:  # noqa: BLE001 - the caller checks the error
        err = e
    else:
        err = None
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    assert err is not None, "expected an error"
    return peak


def test_world_grid_is_bounded_before_allocating():
    from autopath_data.errors import WorldError
    from autopath_data.worlds.world import World

    for res in (float("inf"), float("nan"), 1e-9, 100.0):
        with pytest.raises(WorldError, match="resolution must be"):
            World((0, 0, 10, 10), resolution=res)
    with pytest.raises(WorldError, match="exceeds 100_000_000 nodes") as e:
        World((0, 0, 10_000, 10_000), resolution=0.04)
    assert len(str(e.value).splitlines()) == 1
    assert _peak_mb(lambda: World((0, 0, 10_000, 10_000), resolution=0.04)) < 5
    with pytest.raises(WorldError, match="finite"):
        World((0, 0, 10, 10), polygons=[np.array([[0, 0], [1, np.nan], [1, 1]])])


def _write_png(path, size, mode="1"):
    """A big image that is tiny on disk (one colour, compressed): a decompression bomb."""
    Image.new(mode, size, 1 if mode == "1" else 0).save(path, optimize=True)
    return path


@pytest.mark.parametrize("side", [13000, 8000])
def test_rosmap_png_bomb_refused_without_decoding(tmp_path, monkeypatch, side):
    from PIL import Image as PILImage

    from autopath_data.errors import WorldError

    png = _write_png(tmp_path / "bomb.png", (side, side))
    assert png.stat().st_size < 100_000
    (tmp_path / "m.yaml").write_text("image: bomb.png\nresolution: 0.05\norigin: [0, 0, 0]\n")

    def no_decode(self, *a, **k):
        raise RuntimeError("pixels decoded")

    monkeypatch.setattr(PILImage.Image, "load", no_decode)
    build = lambda: make_world("rosmap", {"path": str(tmp_path / "m.yaml")}, 0)  # noqa: E731
    with pytest.raises(WorldError) as e:
        build()
    msg = str(e.value)
    assert "bomb.png" in msg and ("larger than" in msg or "too large" in msg), msg
    assert "pixels decoded" not in msg and len(msg.splitlines()) == 1
    assert _peak_mb(build) < 20


def test_rosmap_yaml_and_pgm_sizes_are_bounded(tmp_path, capsys):
    from autopath_data.errors import WorldError
    from autopath_data.worlds.rosmap import write_pgm

    write_pgm(tmp_path / "small.pgm", np.full((5, 8), 254, np.uint8))  # 40 pixels
    write_pgm(tmp_path / "mid.pgm", np.full((2000, 2000), 254, np.uint8))
    (tmp_path / "huge.pgm").write_bytes(b"P5\n1000000 1000000\n255\n" + bytes(100))
    cases = {
        "res100": ("small.pgm", "100", "[0, 0, 0]", "resolution must be in [0.001, 10]"),
        "resinf": ("small.pgm", ".inf", "[0, 0, 0]", "resolution must be in"),
        "resnan": ("small.pgm", ".nan", "[0, 0, 0]", "got nan"),
        "origin": ("small.pgm", "0.05", "[1.0e+300, 0, 0]", "origin must be"),
        "yaw": ("small.pgm", "0.05", "[0, 0, 100.0]", "yaw"),
        "header": ("huge.pgm", "0.05", "[0, 0, 0]", "1_000_000_000_000 pixels is larger"),
        "extent": ("mid.pgm", "5", "[0, 0, 0]", "exceeds 100_000_000 nodes"),
    }
    for name, (img, res, origin, needle) in cases.items():
        y = tmp_path / f"{name}.yaml"
        y.write_text(f"image: {img}\nresolution: {res}\norigin: {origin}\n")
        build = lambda y=y: make_world("rosmap", {"path": str(y)}, 0)  # noqa: E731
        with pytest.raises(WorldError) as e:
            build()
        assert needle in str(e.value) and str(tmp_path) in str(e.value), (name, str(e.value))
        assert _peak_mb(build) < 20, name
        # and through the CLI: one line, exit 2
        assert main(["world", "rosmap", "--set", f"path={y}", "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], (name, err)
    # a small map at a sane resolution still loads
    (tmp_path / "ok.yaml").write_text("image: small.pgm\nresolution: 0.5\norigin: [0, 0, 0]\n")
    w = make_world("rosmap", {"path": str(tmp_path / "ok.yaml")}, 0, resolution=0.1)
    assert w.bounds == (0.0, 0.0, 4.0, 2.5)


def test_cli_world_out_is_a_file_and_bad_numbers(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    for argv, needle in (
        (["world", "rects", "--out", str(f)], "exists and is not a directory"),
        (["world", "rects", "--resolution", "inf", "--out", str(tmp_path / "o")], "resolution"),
        (["world", "rects", "--height", "nan", "--out", str(tmp_path / "o")], "--height"),
        (["world", "rects", "--seed", "x", "--out", str(tmp_path / "o")], "invalid int value"),
        (["world", "rects", "--set", "size=1e9", "--out", str(tmp_path / "o")], "size"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], (argv, err)


def test_regrid_keeps_the_primitives_on_a_new_grid():
    w = World((0, 0, 2, 1), circles=[[0.5, 0.5, 0.2]], boxes=[[1.5, 0.5, 0.3, 0.2, 0.3]])
    w.family, w.seed = "custom", 7
    g = w.regrid(0.01, 0.3)
    assert (g.resolution, g.exact_band, g.family, g.seed) == (0.01, 0.3, "custom", 7)
    assert g.shape == (101, 201) and g.bounds == w.bounds
    np.testing.assert_array_equal(g.circles, w.circles)
    np.testing.assert_array_equal(g.boxes, w.boxes)
    # the SDF at the new nodes near the obstacles is the exact distance (within float32)
    pts = np.array([[0.5, 0.8], [1.5, 0.75]])
    i = np.round((pts - g.origin) / g.resolution).astype(int)
    np.testing.assert_allclose(g.sdf[i[:, 1], i[:, 0]], w.exact_signed_distance(pts), atol=1e-6)
