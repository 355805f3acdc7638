"""``autopath-data`` dataset subcommands: exit codes, one line per problem, PNG sizes."""

from __future__ import annotations

import json
import shutil

import pytest
from PIL import Image

from autopath_data.dataset import write_synthetic_dataset
from autopath_data.inspect.cli import main
from autopath_data.inspect.plots import SHOW_SIZE, STATS_SIZE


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
    assert main(["validate", str(tmp_path)]) == 1


def test_stats_and_show_pngs(store, tmp_path):
    st, sh = tmp_path / "stats.png", tmp_path / "show.png"
    assert main(["stats", store, "--out", str(st)]) == 0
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
    assert main(["export", store, "--format", "parquet", "--out", str(out)]) == 2
