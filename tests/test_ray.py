"""The Ray executor (a local Ray with 2 CPUs) writes the same arrays as the local executor."""

from __future__ import annotations

import numpy as np
import pytest
import zarr

ray = pytest.importorskip("ray")

from fixtures import TINY_RECIPE as TINY  # noqa: E402
from test_pipeline import assert_same_arrays  # noqa: E402

from autopath_data.pipeline.cli import main  # noqa: E402
from autopath_data.pipeline.runner import RunOptions, run  # noqa: E402

N = 36  # 3 shards of 12 paths


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    p = tmp_path_factory.mktemp("recipe") / "tiny.toml"
    p.write_text(TINY)
    return p


def test_ray_matches_local(tiny, tmp_path, monkeypatch):
    """... with progress on for Ray (its ProgressBoard actor), off for the local run."""
    from autopath_data.pipeline import runner

    shown: list[int] = []

    class Recording(runner.Progress):
        def _draw(self):
            super()._draw()
            shown.append(self.shown)

    monkeypatch.setattr(runner, "Progress", Recording)
    local, remote = tmp_path / "local", tmp_path / "ray"
    run(RunOptions(recipe=str(tiny), n_paths=N, out=str(local), workers=1, progress=False))
    shown.clear()
    opts = RunOptions(
        recipe=str(tiny), n_paths=N, out=str(remote), workers=2, executor="ray", ray_retries=1
    )
    res = run(opts)
    assert res["units_run"] == 3 and res["shards_done"] == 3
    assert shown == sorted(shown) and shown[-1] == N  # the bar never went back, ends at N
    # Tasks ran in Ray worker processes, not in the driver.
    import os

    assert {u["pid"] for u in res["units"]} and os.getpid() not in {u["pid"] for u in res["units"]}
    assert_same_arrays(local, remote)
    meta = zarr.open_group(str(remote), mode="r").attrs["autopath"]
    assert meta["pipeline"]["last_invocation"]["executor"] == "ray"
    assert not ray.is_initialized()  # the executor shut down the Ray it started


def test_ray_resume_skips_complete_shards(tiny, tmp_path, capsys):
    out = tmp_path / "ds"
    args = [
        "run",
        str(tiny),
        "--paths",
        "24",
        "--out",
        str(out),
        "--executor",
        "ray",
        "--workers",
        "2",
        "--no-progress",
    ]
    assert main(args) == 0
    before = zarr.open_group(str(out), mode="r")["paths/cost"][...]
    capsys.readouterr()
    assert main([*args, "--resume"]) == 0
    assert "this run 0, skipped 2" in capsys.readouterr().out
    assert np.array_equal(before, zarr.open_group(str(out), mode="r")["paths/cost"][...])


def test_sigterm_cancels_the_outstanding_ray_tasks(tiny, tmp_path):
    """SIGTERM of the driver: Ray's pending and running tasks are cancelled, nothing is written
    after the driver exits, the lease is given back, and --resume completes the run."""
    import json
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "ray-term"
    cmd = [sys.executable, "-m", "autopath_data.pipeline.cli", "run", str(tiny), "--paths", "120",
           "--out", str(out), "--executor", "ray", "--workers", "2", "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    manifest = out / "manifest"

    def shards() -> dict[str, int]:
        if not manifest.is_dir():
            return {}
        names = sorted(p.name for p in manifest.iterdir() if p.name.startswith("shard-"))
        return {n: (manifest / n).stat().st_mtime_ns for n in names}

    deadline = time.time() + 180
    while time.time() < deadline and proc.poll() is None and not shards():
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    done = shards()
    assert 1 <= len(done) < 10, done
    time.sleep(2.0)
    assert shards() == done  # cancelled tasks wrote nothing after the driver returned
    assert not (out / "autopath.lock").exists()
    args = [*cmd[3:], "--resume"]
    assert main(args) == 0
    meta = json.loads((out / "zarr.json").read_text())["attributes"]["autopath"]
    assert meta["finalized"]
