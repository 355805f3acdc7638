"""The ``autopath-data world`` command and world pictures."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image

from autopath_data.inspect.cli import main
from autopath_data.worlds.families import make_world
from autopath_data.worlds.render import render_world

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
        (["world", "rects", "--set", "size=-1"], "world.params.size: must be > 0"),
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
