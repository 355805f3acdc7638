"""``autopath-data`` dataset subcommands: exit codes, one line per problem, PNG sizes."""

from __future__ import annotations

import json
import shutil

import pytest
from fixtures import write_synthetic_dataset
from PIL import Image

from autopath_data.inspect.cli import main
from autopath_data.inspect.plots import COVERAGE_SIZE, SHOW_SIZE, STATS_SIZE, TILE


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    p = str(tmp_path_factory.mktemp("insp") / "ds.zarr")
    write_synthetic_dataset(p, n_shards=2, samples_per_shard=64, paths_per_shard=4)
    return p


def test_info_json(store, capsys):
    assert main(["info", store, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["counts"]["samples"] == 128 and info["complete_shards"] == 2
    assert info["bytes_per_pair"] > 0 and sum(info["solver_mix"].values()) == 8
    assert main(["info", store]) == 0
    assert "bytes per pair" in capsys.readouterr().out


def test_validate_exit_codes(store, tmp_path, capsys):
    assert main(["validate", store]) == 0
    assert capsys.readouterr().out.strip().endswith(": OK")
    bad = tmp_path / "bad.zarr"
    shutil.copytree(store, bad)
    (bad / "manifest" / "shard-000001.json").unlink()
    assert main(["validate", str(bad), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False and out["problems"] == [
        "shard 000001: incomplete (no manifest marker)"
    ]
    assert main(["validate", str(tmp_path)]) == 2  # not a store: cannot be checked


def test_stats_and_show_pngs(store, tmp_path, capsys):
    st, sh = tmp_path / "stats.png", tmp_path / "show.png"
    assert main(["stats", store, "--out", str(st)]) == 0
    out = capsys.readouterr().out
    assert "diversity: near-duplicate windows" in out and "featureless" in out
    assert "goals per world min" in out
    assert main(["show", store, "--index", "70", "--out", str(sh)]) == 0
    with Image.open(st) as im:
        assert im.format == "PNG" and im.size == STATS_SIZE
    with Image.open(sh) as im:
        assert im.format == "PNG" and im.size == SHOW_SIZE
        assert len(set(im.convert("L").getdata())) > 20  # not blank


def test_show_bad_index_and_export(store, tmp_path, capsys):
    assert main(["show", store, "--index", "999", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--index" in err[0]
    out = tmp_path / "ds.h5"
    assert main(["export", store, "--format", "hdf5", "--out", str(out)]) == 0
    assert out.stat().st_size > 0
    assert main(["export", store, "--format", "parquet", "--out", str(out)]) == 2  # a file
    assert main(["export", store, "--format", "webdataset", "--out", str(out)]) == 2


def _png(path) -> tuple[tuple[int, int], int]:
    with Image.open(path) as im:
        assert im.format == "PNG"
        return im.size, len(set(im.convert("L").getdata()))


def test_show_grid_selects_by_world_and_path(store, tmp_path, capsys):
    from autopath_data.dataset import open_dataset

    ds = open_dataset(store)
    out = tmp_path / "grid.png"
    assert main(["show", store, "--grid", "2x3", "--world", "1", "--out", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert len(rep["indices"]) == 6
    assert {int(ds[i]["world_index"]) for i in rep["indices"]} == {1}
    size, levels = _png(out)
    assert size == (3 * TILE + 110, 2 * TILE + 110) and levels > 20
    path = int(ds[70]["path_index"])
    argv = ["show", store, "--grid", "2x2", "--path", str(path), "--random", "--seed", "2"]
    assert main([*argv, "--out", str(out), "--json"]) == 0
    picked = json.loads(capsys.readouterr().out)["indices"]
    assert picked == sorted(picked) and {int(ds[i]["path_index"]) for i in picked} == {path}
    assert main([*argv, "--out", str(out), "--json"]) == 0  # the same seed, the same samples
    assert json.loads(capsys.readouterr().out)["indices"] == picked
    for bad, needle in (
        (["--grid", "3by4"], "expected ROWSxCOLS"),
        (["--grid", "2x2", "--index", "3"], "required: --index I"),
        ([], "required: --index I"),
        (["--index", "3", "--world", "1"], "for --grid only"),
        (["--grid", "2x2", "--world", "99"], "no samples"),
    ):
        assert main(["show", store, *bad, "--out", str(out)]) == 2
        _one_line_error(capsys, needle)


def test_coverage_and_json_reports(store, tmp_path, capsys):
    out = tmp_path / "cov.png"
    assert main(["coverage", store, "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"out": str(out), "paths": 8, "windows": 128}
    size, levels = _png(out)
    assert size == COVERAGE_SIZE and levels > 20
    st = tmp_path / "st.png"
    assert main(["stats", store, "--out", str(st), "--json", "--diversity-samples", "50"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["samples"] == 128 and rep["diversity"]["samples"] == 50
    assert main(["show", store, "--index", "5", "--out", str(st), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["index"] == 5


# ------------------------------------------------------------------ sized from disk, one line
def _tamper(store, tmp_path, name, **changes):
    """A copy of ``store`` whose root metadata (zarr.json attributes) got ``changes``:
    ``layout__n_shards=...`` sets layout.n_shards, ``finalized=...`` a top-level key."""
    path = tmp_path / name
    shutil.copytree(store, path)
    meta = json.loads((path / "zarr.json").read_text())
    attrs = meta["attributes"]["autopath"]
    for key, value in changes.items():
        node, *rest = key.split("__")
        if rest:
            attrs[node][rest[0]] = value
        else:
            attrs[node] = value
    (path / "zarr.json").write_text(json.dumps(meta))
    return str(path)


def _one_line_error(capsys, needle: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("autopath-data") and "error:" in err[0] and needle in err[0], err
    return err[0]


def _run_bounded(argv):
    """main(argv) with its peak traced memory (MB, numpy included): a check that walked the
    claimed shards would hold at least their names."""
    import tracemalloc

    tracemalloc.start()
    rc = main(argv)
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    return rc, peak


@pytest.mark.parametrize("cmd", ["info", "validate"])
def test_huge_shard_count_is_refused_at_once(store, tmp_path, capsys, cmd):
    huge = _tamper(store, tmp_path, "huge.zarr", layout__n_shards=10**12, counts__shards=10**12)
    rc, peak = _run_bounded([cmd, huge])
    assert rc == 2 and peak < 200, (rc, peak)
    _one_line_error(capsys, "layout.n_shards must be in [1, 1_000_000_000]")
    # within the range, the metadata still has to match the arrays on disk
    big = _tamper(
        store, tmp_path, "big.zarr",
        layout__n_shards=10**8, counts__shards=10**8,
        counts__samples=10**8 * 64, counts__paths=10**8 * 4,
    )  # fmt: skip
    rc, peak = _run_bounded([cmd, big])
    assert rc == 2 and peak < 200, (rc, peak)
    _one_line_error(capsys, "the array on disk has 128")
    bad_counts = _tamper(store, tmp_path, "counts.zarr", counts__samples=10**15)
    assert main([cmd, bad_counts]) == 2
    _one_line_error(capsys, "counts.samples")


def _unfinished(tmp_path, name="unfin.zarr"):
    p = str(tmp_path / name)
    write_synthetic_dataset(p, n_shards=3, samples_per_shard=16, paths_per_shard=4, finalize=False)
    return p


def test_validate_refuses_a_store_that_never_finalized(tmp_path, capsys):
    p = _unfinished(tmp_path)
    assert main(["validate", p]) == 2
    _one_line_error(capsys, "not finalized")
    assert main(["validate", p, "--allow-incomplete"]) == 0
    out = capsys.readouterr().out
    assert "validated the 3 complete of 3 shards only" in out and out.strip().endswith(": OK")
    assert main(["validate", p, "--allow-incomplete", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and rep["partial"] and rep["finalized"] is False
    # the library reports it as a problem too
    from autopath_data.dataset.validate import validate_dataset

    assert any("not finalized" in q for q in validate_dataset(p))
    assert validate_dataset(p, allow_incomplete=True) == []
    assert main(["info", p]) == 0 and "finalized: False" in capsys.readouterr().out


def test_garbled_and_foreign_markers_are_reported_not_fatal(tmp_path, capsys):
    p = str(tmp_path / "mixed.zarr")
    write_synthetic_dataset(p, n_shards=4, samples_per_shard=16, paths_per_shard=4, finalize=False)
    root_file = tmp_path / "mixed.zarr" / "zarr.json"
    root = json.loads(root_file.read_text())
    root["attributes"]["autopath"]["run_id"] = "run-a"
    root_file.write_text(json.dumps(root))
    man = tmp_path / "mixed.zarr" / "manifest"
    (man / "shard-000000.json").write_bytes(b"\x00\xff\xfe not json")
    (man / "shard-000001.json").write_text("[1, 2, 3]")
    for i, rid in ((2, "another-run"), (3, None)):  # another run's; an old marker without one
        m = json.loads((man / f"shard-{i:06d}.json").read_text())
        m.pop("run_id", None)
        if rid:
            m["run_id"] = rid
        (man / f"shard-{i:06d}.json").write_text(json.dumps(m))
    for w in range(4):  # world markers of the same (old-style) run
        m = json.loads((man / f"world-{w:06d}.json").read_text())
        m.pop("run_id", None)
        (man / f"world-{w:06d}.json").write_text(json.dumps(m))
    assert main(["validate", p, "--allow-incomplete"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("shard 000000: garbled manifest marker manifest/shard-000000.json")
    assert out[1].startswith("shard 000001: garbled manifest marker")
    assert (
        out[2]
        == "shard 000002 was written by another run (run_id another-run, this store's run_id run-a)"
    )
    assert out[3].endswith(
        "validated the 1 complete of 4 shards only (--allow-incomplete; finalized: False)"
    )
    assert len(out) == 4  # shard 3 (no run_id: an older writer) is complete and valid
    assert main(["info", p]) == 0
    info = capsys.readouterr().out
    assert "shards 1/4 complete" in info and "garbled" in info
    assert main(["validate", p]) == 2  # not finalized
    _one_line_error(capsys, "not finalized")


def test_many_missing_shards_are_summarised(store, tmp_path, capsys):
    from autopath_data.dataset.validate import report_missing

    lines = report_missing("shard", {0, 1}, 10**9, "incomplete (no manifest marker)")
    assert lines == [
        "shards: 999_999_998 of 1_000_000_000 incomplete (no manifest marker): 000002, 000003, "
        "000004, 000005, 000006, 000007, 000008, 000009, 000010, 000011, ..."
    ]
    assert report_missing("world", {1}, 3, "missing") == [
        "world 000000: missing",
        "world 000002: missing",
    ]


@pytest.mark.parametrize(
    "argv, needle",
    [
        (
            ["show", "STORE", "--index", "1", "--out", "TMP/missing_dir/x.png"],
            "missing_dir does not exist",
        ),
        (["show", "STORE", "--index", "1", "--out", "TMP"], "is a directory"),
        (["stats", "STORE", "--out", "TMP/nope/s.png"], "does not exist"),
        (["export", "STORE", "--out", "TMP/nope/x.h5"], "does not exist"),
        (["info", "TMP/no_such_store"], "no_such_store: no such file or directory"),
        (["validate", "TMP/no_such_store"], "no such file or directory"),
        (["info", "TMP/afile"], "not a dataset store"),
        (["validate", "STORE", "--sample", "1000000000000"], "--sample: must be in"),
        (["show", "STORE", "--index", "x", "--out", "TMP/x.png"], "invalid int value"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_paths_and_arguments_exit_2_one_line(store, tmp_path, capsys, argv, needle):
    (tmp_path / "afile").write_text("x")
    argv = [a.replace("STORE", store).replace("TMP", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    _one_line_error(capsys, needle)
    assert not (tmp_path / "missing_dir").exists()


def test_view_writes_a_rerun_recording(store, tmp_path, capsys):
    rerun_chunk = pytest.importorskip("rerun.chunk")
    from autopath_data.inspect.view import sdf_rgb

    out = tmp_path / "v.rrd"
    argv = ["view", store, "--world", "1", "--max-samples", "4", "--out", str(out), "--json"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == 4
    rows: dict[str, int] = {}
    for ch in rerun_chunk.RrdReader(out).stream():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    for e in ("/window/sdf", "/window/action", "/window/expert", "/world/path", "/scalars/rho"):
        assert rows.get(e) == 4, (e, rows)
    assert rows.get("/world/obstacles/0") == 1  # one world: its obstacles logged once
    assert main(["view", store, "--max-samples", "2"]) == 2
    _one_line_error(capsys, "give --out FILE.rrd or --serve")
    # image row 0 is the window's top: a SDF growing with y is bluest (RdBu high) there
    import numpy as np

    grad = np.repeat(np.linspace(-0.5, 2.0, 105)[:, None], 105, 1)  # row = y, upwards
    img = sdf_rgb(grad, {"lo": -0.5, "hi": 2.0, "quantum": 0.01})
    assert img.shape == (105, 105, 3) and img.dtype == np.uint8
    assert img[0, 0, 2] > img[0, 0, 0] and img[-1, 0, 0] > img[-1, 0, 2]  # blue top, red bottom
