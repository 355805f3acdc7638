"""autopath-gen end to end on tiny worlds: determinism across workers, kill + resume, refusals,
bad recipes, Ctrl-C, metadata."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from fixtures import TINY_RECIPE as TINY
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.pipeline.cli import main
from autopath_data.pipeline.runner import RunOptions, run

N = 60  # 5 shards of 12 paths, 3 worlds


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("recipe") / "tiny.toml"
    p.write_text(TINY)
    return p


@pytest.fixture(scope="module")
def reference(tiny, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "ds"
    res = run(RunOptions(recipe=str(tiny), n_paths=N, out=str(out), workers=1, progress=False))
    assert res["paths"] == N and res["shards_done"] == 5
    return out


def arrays(store: Path | str) -> dict[str, np.ndarray]:
    """Every array of the store (samples/, paths/, worlds/), read with plain zarr."""
    if "://" in str(store):
        store = zarr.storage.FsspecStore.from_url(str(store), read_only=True)
    else:
        store = str(store)
    g = zarr.open_group(store, mode="r")
    out = {}

    def walk(node, prefix):
        for name, child in node.members():
            key = f"{prefix}{name}"
            if isinstance(child, zarr.Array):
                out[key] = child[...]
            else:
                walk(child, key + "/")

    walk(g, "")
    return out


def assert_same_arrays(a: Path, b: Path) -> None:
    xa, xb = arrays(a), arrays(b)
    assert set(xa) == set(xb)
    for k in xa:
        assert np.array_equal(xa[k], xb[k]), k


def test_reference_run_is_complete_and_valid(reference, tiny):
    g = zarr.open_group(str(reference), mode="r")
    meta = g.attrs["autopath"]
    assert meta["finalized"] is True
    assert meta["recipe"]["run"]["seed"] == 3
    assert meta["provenance"]["seeds"]["root"] == 3
    pipe = meta["pipeline"]
    assert pipe["run"]["n_paths"] == N
    assert set(pipe["stage_seconds"]) >= {"worlds", "solve", "validate", "canonicalise", "write"}
    assert pipe["solver_mix"] == {"fmm": N}
    assert g["samples/rho"].shape == (2 * N,) and g["paths/cost"].shape == (N,)
    pidx = g["samples/path_index"][...]
    assert np.array_equal(pidx, np.repeat(np.arange(N), 2))
    # Each unit draws from one world; 24 paths per world.
    assert np.array_equal(g["paths/world_index"][...], np.repeat([0, 1, 2], 24)[:N])
    act = g["samples/action"][...]
    assert np.all(np.abs(act) < 1)
    assert np.all(g["paths/min_clearance"][...] >= 0)


def test_workers_do_not_change_the_arrays(reference, tiny, tmp_path):
    out = tmp_path / "w2"
    res = run(RunOptions(recipe=str(tiny), n_paths=N, out=str(out), workers=2, progress=False))
    assert res["units_run"] == 5
    assert_same_arrays(reference, out)


def test_sigkill_then_resume_matches(reference, tiny, tmp_path, capsys):
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "autopath_data.pipeline.cli",
            "run",
            str(tiny),
            "--paths",
            str(N),
            "--out",
            str(out),
            "--workers",
            "1",
            "--no-progress",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    manifest = out / "manifest"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if manifest.is_dir() and any(n.startswith("shard-") for n in os.listdir(manifest)):
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = [n for n in os.listdir(manifest) if n.startswith("shard-")]
    assert 1 <= len(done) < 5, f"kill came too late or too early: {done}"
    args = ["run", str(tiny), "--paths", str(N), "--out", str(out), "--no-progress"]
    assert main(args) == 2
    assert "--resume" in capsys.readouterr().err
    # kill -9 left the lease behind: it is reported stale and broken only when asked.
    assert main([*args, "--resume"]) == 2
    err = capsys.readouterr().err
    assert "stale" in err and "no longer runs" in err and "--break-lease" in err
    assert main([*args, "--resume", "--break-lease"]) == 0
    assert f"skipped {len(done)}" in capsys.readouterr().out
    assert not (out / "autopath.lock").exists()
    assert_same_arrays(reference, out)


def test_ctrl_c_stops_cleanly_and_resumes(reference, tiny, tmp_path):
    out = tmp_path / "intr"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "autopath_data.pipeline.cli",
            "run",
            str(tiny),
            "--paths",
            str(N),
            "--out",
            str(out),
            "--workers",
            "2",
            "--no-progress",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    manifest = out / "manifest"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if manifest.is_dir() and any(n.startswith("shard-") for n in os.listdir(manifest)):
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in stdout and "--resume" in stdout
    args = ["run", str(tiny), "--paths", str(N), "--out", str(out), "--resume", "--no-progress"]
    assert main(args) == 0
    assert_same_arrays(reference, out)


def test_refuses_existing_output_and_overwrites(tiny, reference, tmp_path, capsys):
    out = tmp_path / "exists"
    out.mkdir()
    (out / "keep.txt").write_text("not a dataset")
    assert main(["run", str(tiny), "--paths", "12", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "exists" in err
    # --overwrite does not delete a directory that is not a dataset either.
    assert (
        main(["run", str(tiny), "--paths", "12", "--out", str(out), "--overwrite", "--no-progress"])
        == 2
    )
    assert (out / "keep.txt").exists()
    ds = tmp_path / "ds"
    assert main(["run", str(tiny), "--paths", "12", "--out", str(ds), "--no-progress"]) == 0
    assert main(["run", str(tiny), "--paths", "12", "--out", str(ds), "--no-progress"]) == 2
    assert (
        main(["run", str(tiny), "--paths", "12", "--out", str(ds), "--overwrite", "--no-progress"])
        == 0
    )
    # Resuming with another seed is refused: it would mix two runs in one store.
    capsys.readouterr()
    assert (
        main(
            [
                "run",
                str(tiny),
                "--paths",
                "12",
                "--out",
                str(ds),
                "--resume",
                "--seed",
                "9",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "cannot resume" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--set", "world.colour=1"], "world.colour: unknown key"),
        (["--set", 'run.paths_per_shard="ten"'], "run.paths_per_shard: expected an integer"),
        (["--set", "run.paths_per_shard=-4"], "run.paths_per_shard: must be > 0"),
        (["--set", 'world.family="mars"'], "world.family: unknown family 'mars'"),
        (["--set", 'solver.chain=["fmm", "astar"]'], "unknown solver 'astar'"),
        (["--set", "canonical.lidar.fov_deg=-3"], "canonical.lidar.fov_deg"),
        (["--paths", "-5"], "--paths: must be > 0"),
        (["--ray-retries", "-1"], "--ray-retries: must be in [0, 100], got -1"),
        (["--executor", "ray", "--ray-retries", "101"], "--ray-retries"),
    ],
)
def test_bad_recipes_exit_2_with_one_line(tiny, tmp_path, capsys, extra, needle):
    args = [
        "run",
        str(tiny),
        "--paths",
        "12",
        "--out",
        str(tmp_path / "x"),
        "--no-progress",
        *extra,
    ]
    if extra[0] == "--paths":
        args = ["run", str(tiny), "--out", str(tmp_path / "x"), "--no-progress", *extra]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "x").exists()  # nothing written for a bad recipe


def test_bad_recipe_file_and_console_script(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace("[queries]", "[queries]\nmin_clearance = -1.0"))
    r = subprocess.run(
        [
            str(Path(sys.executable).parent / "autopath-gen"),
            "run",
            str(bad),
            "--paths",
            "4",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "queries.min_clearance" in r.stderr
    r = subprocess.run(
        [str(Path(sys.executable).parent / "autopath-gen"), "list"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and "paper" in r.stdout and "barn" in r.stdout


def test_paths_are_stored_exactly_and_summary(tiny, tmp_path, capsys):
    out = tmp_path / "exact"
    assert main(["run", str(tiny), "--paths", "30", "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    g = zarr.open_group(str(out), mode="r")
    assert g["paths/cost"].shape == (30,)  # 5 shards of 6: divides 30 and the 24-path worlds
    assert g.attrs["autopath"]["layout"]["paths_per_shard"] == 6
    assert "paths/s" in text and "solver mix: fmm 30" in text and "bytes/pair" in text
    assert json.loads(json.dumps(g.attrs["autopath"]["pipeline"]))["requested_paths"] == 30
    # A count that only splits into tiny shards is refused, naming counts that split evenly.
    args = ["run", str(tiny), "--paths", "37", "--out", str(tmp_path / "p"), "--no-progress"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--paths" in err[0] and "36 or 48" in err[0], err


@pytest.mark.parametrize(
    "n, pps, ppw, want",
    [(10, 1000, 1000, 10), (2000, 1000, 1000, 1000), (2500, 1000, 1000, 500),
     (30, 12, 24, 6), (30, 12, 0, 10), (1000, 1000, 0, 1000), (999, 1000, 0, 999)],
)  # fmt: skip
def test_exact_shards_divide_the_run_and_the_worlds(n, pps, ppw, want):
    from autopath_data.pipeline.plan import exact_shards

    d = exact_shards(n, pps, ppw)
    assert d == want and n % d == 0 and d <= pps and (ppw == 0 or ppw % d == 0)


def test_url_store_gives_the_same_arrays(reference, tiny):
    url = "memory://autopath-test-pipeline/ds"
    res = run(RunOptions(recipe=str(tiny), n_paths=N, out=url, workers=1, progress=False))
    assert res["shards_done"] == 5 and res["bytes"] > 0
    assert_same_arrays(reference, url)


def test_schedule_interleaves_worlds_and_keeps_every_unit():
    from autopath_data.pipeline.plan import RunPlan
    from autopath_data.pipeline.runner import schedule

    plan = RunPlan(n_paths=100, paths_per_shard=10, poses_per_path=1, paths_per_world=30)
    order = schedule(plan, [u for u in range(plan.n_shards) if u != 4])
    assert sorted(order) == [0, 1, 2, 3, 5, 6, 7, 8, 9]
    assert [plan.world_of_unit(u) for u in order[:4]] == [0, 1, 2, 3]  # one per world first


def test_every_stored_polyline_is_collision_free(reference):
    """The stored fixed-count points (not only the finer validated path) pass fcl."""
    import autopath_data
    from autopath_data.worlds.collision import PathValidator
    from autopath_data.worlds.footprint import Footprint

    ds = autopath_data.open_dataset(str(reference))
    g = zarr.open_group(str(reference), mode="r")
    points = g["paths/points"][...].astype(np.float64)
    worlds = g["paths/world_index"][...]
    for w in np.unique(worlds):
        validator = PathValidator(ds.world(int(w)), Footprint(), clearance=False)
        for i in np.nonzero(worlds == w)[0]:
            ok, why, _ = validator.validate(points[i], points[i][0], points[i][-1])
            assert ok, (i, why)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 40), count=st.integers(2, 20))
def test_chord_deviation_bounds_the_resampled_polyline(seed, n, count):
    from autopath_data.geometry import chord_deviation, resample_by_count

    rng = np.random.default_rng(seed)
    path = np.cumsum(rng.normal(size=(n, 2)), axis=0)
    pts = resample_by_count(path, count)
    dev = chord_deviation(path, pts)
    t = np.linspace(0.0, 1.0, 25)
    dense = (pts[:-1, None] * (1 - t)[None, :, None] + pts[1:, None] * t[None, :, None]).reshape(
        -1, 2
    )
    a, b = path[:-1], path[1:]
    ab = b - a
    w = dense[:, None, :] - a[None]
    u = np.clip((w * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300)[None], 0, 1)
    dist = np.linalg.norm(w - u[..., None] * ab[None], axis=-1).min(1)
    assert dist.max() <= dev + 1e-9


def test_a_corner_cutting_resampling_is_caught():
    from autopath_data.pipeline.unit import _stored_points_valid
    from autopath_data.solvers.base import resample_by_count
    from autopath_data.worlds.collision import PathValidator
    from autopath_data.worlds.footprint import Footprint
    from autopath_data.worlds.world import World

    world = World((0.0, 0.0, 6.0, 6.0), circles=[[3.0, 3.0, 1.0]])
    a = np.linspace(np.pi, 0.0, 200)  # half-way round, 0.21 m from the surface (r = 0.2)
    path = np.stack([3 + 1.21 * np.cos(a), 3 + 1.21 * np.sin(a)], 1)
    validator = PathValidator(world, Footprint(radius=0.2))
    ok, _, chk = validator.validate(path, path[0], path[-1])
    assert ok and 0.0 < chk.min_clearance < 0.02
    for count, expected in ((5, False), (64, True)):
        pts = resample_by_count(path, count)
        row = {"path": path, "points": pts, "start": path[0], "goal": path[-1]}
        row["min_clearance"] = chk.min_clearance
        assert _stored_points_valid(validator, row) is expected, count


# ------------------------------------------------------------ ownership, one writer, signals
def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "autopath_data.pipeline.cli", "run", *args]


def _wait_for(pred, proc: subprocess.Popen | None = None, timeout: float = 120.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if pred():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended early with {proc.returncode}")
        time.sleep(0.01)
    raise AssertionError("timed out")


def _children(pid: int) -> set[int]:
    """Direct children of ``pid`` (Linux /proc)."""
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _markers(out: Path) -> list[str]:
    m = out / "manifest"
    return sorted(os.listdir(m)) if m.is_dir() else []


@pytest.mark.parametrize("scheme", ["local://", "memory://"])
def test_url_outputs_never_touch_what_is_not_ours(tiny, tmp_path, capsys, scheme):
    import fsspec

    if scheme == "local://":
        root = tmp_path / "u"
        (root / "docs").mkdir(parents=True)
        (root / "notes.txt").write_text("thesis")
        url = f"local://{root}"
    else:
        fs = fsspec.filesystem("memory")
        fs.pipe("/user-files/notes.txt", b"thesis")
        url = "memory://user-files"
    base = ["run", str(tiny), "--paths", "12", "--out", url, "--no-progress", "--workers", "1"]
    for extra in ([], ["--overwrite"], ["--resume"]):
        assert main([*base, *extra]) == 2, extra
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not an AutoPath dataset" in err[0], err
    if scheme == "local://":
        assert (root / "notes.txt").read_text() == "thesis" and (root / "docs").is_dir()
        assert sorted(os.listdir(root)) == ["docs", "notes.txt"]
    else:
        assert fs.cat("/user-files/notes.txt") == b"thesis"
        assert fs.ls("/user-files", detail=False) == ["/user-files/notes.txt"]


def test_output_that_is_a_file_is_refused(tiny, tmp_path, capsys):
    f = tmp_path / "a-file"
    f.write_text("keep me")
    for extra in ([], ["--overwrite"]):
        args = ["run", str(tiny), "--paths", "12", "--out", str(f), "--no-progress", *extra]
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "is a file" in err[0], err
    assert f.read_text() == "keep me"


def test_a_held_store_refuses_every_second_run(tiny, tmp_path, capsys):
    out = tmp_path / "held"
    proc = subprocess.Popen(
        _cli(str(tiny), "--paths", "240", "--out", str(out), "--workers", "1", "--no-progress"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for(lambda: (out / "zarr.json").exists() and (out / "autopath.lock").exists(), proc)
        base = ["run", str(tiny), "--paths", "240", "--out", str(out), "--no-progress"]
        for extra, needle in (
            ([], "in use by run"),
            (["--overwrite"], "in use by run"),
            (["--resume"], f"pid {proc.pid}"),
            (["--overwrite", "--break-lease"], "in use by run"),  # a live lease is never broken
        ):
            assert main([*base, *extra]) == 2, extra
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and needle in err[0], (extra, err)
        _, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    g = zarr.open_group(str(out), mode="r")
    meta = g.attrs["autopath"]
    assert meta["finalized"] and meta["recipe"]["run"]["seed"] == 3
    run_ids = {
        json.loads((out / "manifest" / n).read_text())["run_id"]
        for n in _markers(out)
        if n.startswith(("shard-", "world-"))
    }
    assert run_ids == {meta["run_id"]}
    assert not (out / "autopath.lock").exists()


def test_two_fresh_runs_started_together_one_wins(tiny, tmp_path):
    out = tmp_path / "race"
    args = _cli(str(tiny), "--paths", "24", "--out", str(out), "--workers", "1", "--no-progress")
    procs = [
        subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(c for c, _ in results)
    assert codes == [0, 2], results
    loser = next(e for c, e in results if c == 2)
    assert loser.count("\n") == 1 and "Traceback" not in loser, loser
    assert "in use by" in loser or "exists; pass --resume" in loser
    assert zarr.open_group(str(out), mode="r").attrs["autopath"]["finalized"]


def test_markers_of_another_run_refuse_resume(reference, tiny, tmp_path, capsys):
    import shutil

    out = tmp_path / "mixed"
    shutil.copytree(reference, out)
    m = out / "manifest" / "shard-000002.json"
    marker = json.loads(m.read_text())
    marker["run_id"] = "0" * 32
    m.write_text(json.dumps(marker))
    args = ["run", str(tiny), "--paths", str(N), "--out", str(out), "--no-progress", "--resume"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "written by another run" in err and "[2]" in err


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_sigterm_and_sighup_stop_every_worker(reference, tiny, tmp_path, sig, code):
    out = tmp_path / f"sig{int(sig)}"
    proc = subprocess.Popen(
        _cli(str(tiny), "--paths", str(N), "--out", str(out), "--workers", "2", "--no-progress"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _wait_for(lambda: any(n.startswith("shard-") for n in _markers(out)), proc)
    kids = _children(proc.pid)  # the two workers and multiprocessing's resource tracker
    assert len(kids) >= 2
    proc.send_signal(sig)
    stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "interrupted" in stdout and "--resume" in stdout
    # The workers were joined before the driver returned; multiprocessing's resource tracker
    # ends once the driver's pipe closes: allow it a moment.
    _wait_for(lambda: not any(_alive(k) for k in kids), timeout=5)
    before = {n: (out / "manifest" / n).stat().st_mtime_ns for n in _markers(out)}
    time.sleep(1.5)
    assert {n: (out / "manifest" / n).stat().st_mtime_ns for n in _markers(out)} == before
    assert not (out / "autopath.lock").exists()  # the lease was given back
    args = ["run", str(tiny), "--paths", str(N), "--out", str(out), "--resume", "--no-progress"]
    assert main(args) == 0
    assert_same_arrays(reference, out)


def test_workers_end_when_the_driver_is_killed(tiny, tmp_path):
    out = tmp_path / "orphans"
    proc = subprocess.Popen(
        _cli(str(tiny), "--paths", "240", "--out", str(out), "--workers", "2", "--no-progress"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _wait_for(lambda: len(_children(proc.pid)) >= 3 and (out / "zarr.json").exists(), proc)
    kids = _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    _wait_for(lambda: not any(_alive(k) for k in kids), timeout=10)
    before = _markers(out)
    time.sleep(1.5)
    assert _markers(out) == before


def test_neural_chain_is_reproducible_for_any_worker_count(tiny, tmp_path):
    """The neural time field (trained per world, no cache: each run trains afresh in its own
    worker processes) then OMPL: step budgets and per-world seeds, so 1 and 2 workers store
    the same arrays."""
    chain = ('solver.chain=["neural","ompl"]', "solver.neural.training.steps=150",
             "solver.neural.cache=false", "solver.ompl.iterations=5000")  # fmt: skip
    outs = []
    for workers in (1, 2):
        out = tmp_path / f"neural{workers}"
        res = run(RunOptions(recipe=str(tiny), n_paths=24, out=str(out), workers=workers,
                             overrides=chain, progress=False))  # fmt: skip
        assert sum(res["solver_mix"].values()) == 24 and res["solver_mix"].get("neural", 0) > 0
        outs.append(out)
    assert_same_arrays(*outs)


def test_ompl_chain_is_reproducible_for_any_worker_count(tiny, tmp_path):
    """The fallback forced: every path from OMPL, seeded per query, iteration budgets."""
    chain = ('solver.chain=["ompl"]', "solver.ompl.iterations=5000")
    outs = []
    for workers in (1, 2):
        out = tmp_path / f"ompl{workers}"
        res = run(
            RunOptions(
                recipe=str(tiny),
                n_paths=24,
                out=str(out),
                workers=workers,
                overrides=chain,
                progress=False,
            )
        )
        assert res["solver_mix"] == {"ompl": 24}
        outs.append(out)
    assert_same_arrays(*outs)
