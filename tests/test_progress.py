"""Progress within shards (``autopath-gen run``): the units' side channel to the driver's bar
(pipeline.unit.UnitProgress, executors' channels, runner.Progress) and finalize's bar."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zarr
from fixtures import TINY_RECIPE as TINY
from test_pipeline import assert_same_arrays

from autopath_data.pipeline import executors, runner
from autopath_data.pipeline.cli import main
from autopath_data.pipeline.runner import RunOptions, run
from autopath_data.pipeline.unit import (
    MAX_STAGE_CODE,
    SOLVE_PHASES,
    STAGES,
    UnitProgress,
    stage_label,
)

N = 60  # 5 shards of 12 paths, 3 worlds
PER_SHARD = 12


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("recipe") / "tiny.toml"
    p.write_text(TINY)
    return p


@pytest.fixture(scope="module")
def reference(tiny, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "ds"
    run(RunOptions(recipe=str(tiny), n_paths=N, out=str(out), workers=1, progress=False))
    return out


@pytest.fixture
def seen(monkeypatch):
    """Record every count runner.Progress shows and every report of running units; the
    units report and the driver polls every 20 ms (instead of 0.2 s) so that short units are
    seen running."""
    log: dict[str, list] = {"shown": [], "running": [], "done": [], "overlap": []}

    class Recording(runner.Progress):
        def running(self, units):
            log["running"].append(dict(units))
            log["overlap"] += sorted(set(units) & set(log["done"]))  # reported after its summary
            super().running(units)

        def update(self, s):
            log["done"].append(s["unit"])
            super().update(s)

        def _draw(self):
            super()._draw()
            log["shown"].append(self.shown)

    monkeypatch.setattr(runner, "Progress", Recording)
    monkeypatch.setattr(executors, "PROGRESS_EVERY", 0.02)
    return log


def _check_counts(log: dict[str, list], total: int = N) -> None:
    shown = log["shown"]
    assert shown == sorted(shown), "the bar went back"
    assert shown[-1] == total
    inside = [p for r in log["running"] for p, _ in r.values()]
    assert any(0 < p for p in inside), "no report from inside a running shard"
    assert all(0 <= p < PER_SHARD for p in inside)  # exact only from the unit's summary
    stages = {c for r in log["running"] for _, c in r.values()}
    assert stages <= set(range(1, MAX_STAGE_CODE + 1)) and len(stages) >= 2
    assert not log["overlap"]  # a unit leaves the running ones before its summary arrives


def test_in_shard_progress_with_two_workers(tiny, reference, tmp_path, seen, capsys):
    out = tmp_path / "w2"
    args = ["run", str(tiny), "--paths", str(N), "--out", str(out), "--workers", "2", "--json"]
    assert main(args) == 0
    cap = capsys.readouterr()
    summary = json.loads(cap.out)  # --json: stdout is the summary alone, the bars on stderr
    assert summary["paths"] == N and summary["units_run"] == 5
    assert "autopath-gen" in cap.err and "finalize" in cap.err
    _check_counts(seen)
    assert_same_arrays(reference, out)  # progress on (2 workers) = progress off (1 worker)


def test_in_shard_progress_in_process(tiny, reference, tmp_path, seen):
    out = tmp_path / "w1"
    run(RunOptions(recipe=str(tiny), n_paths=N, out=str(out), workers=1, progress=True))
    _check_counts(seen)
    assert_same_arrays(reference, out)


def test_resumed_run_starts_at_the_complete_shards(tiny, reference, tmp_path, seen):
    out = tmp_path / "part"
    run(RunOptions(recipe=str(tiny), n_paths=N, out=str(out), workers=1, progress=False))
    (out / "manifest" / "shard-000003.json").unlink()  # as if the run died in shard 3
    seen["shown"].clear()
    res = run(RunOptions(recipe=str(tiny), n_paths=N, out=str(out), resume=True, workers=1))
    assert res["units_run"] == 1 and res["units_skipped"] == 4
    shown = seen["shown"]
    assert shown == sorted(shown) and shown[0] >= 4 * PER_SHARD and shown[-1] == N
    assert_same_arrays(reference, out)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_progress_consumer_never_fails_the_run(tiny, tmp_path, workers, monkeypatch):
    def boom(self, units):
        raise RuntimeError("progress display broke")

    monkeypatch.setattr(runner.Progress, "running", boom)
    monkeypatch.setattr(executors, "PROGRESS_EVERY", 0.02)
    out = tmp_path / f"boom{workers}"
    res = run(RunOptions(recipe=str(tiny), n_paths=24, out=str(out), workers=workers))
    assert res["paths"] == 24 and res["shards_done"] == 2 and not res["interrupted"]
    assert zarr.open_group(str(out), mode="r").attrs["autopath"]["finalized"]


def test_a_neural_unit_reports_its_solver_phases(tiny, tmp_path, seen, monkeypatch):
    """Inside the solve stage the neural chain reports training, then descent (each phase's
    done rising to at most its total), the bar's stage codes read as "solve: train 40%"; the
    arrays are those of a run without progress."""
    events: list[tuple[str, int, int]] = []
    solver = UnitProgress.solver

    def record(self, phase, done, total):
        events.append((phase, done, total))
        solver(self, phase, done, total)

    monkeypatch.setattr(UnitProgress, "solver", record)
    chain = ('solver.chain=["neural","ompl"]', "solver.neural.training.steps=20",
             "solver.neural.cache=false", "solver.ompl.iterations=5000")  # fmt: skip
    outs = []
    for progress in (True, False):
        outs.append(tmp_path / f"progress-{progress}")
        opts = RunOptions(recipe=str(tiny), n_paths=PER_SHARD, out=str(outs[-1]), workers=1,
                          overrides=chain, progress=progress)  # fmt: skip
        assert run(opts)["paths"] == PER_SHARD
    assert_same_arrays(*outs)
    phases = [p for p, _, _ in events]
    assert phases[0] == "train" and "descend" in phases
    assert phases.index("descend") > max(i for i, p in enumerate(phases) if p == "train")
    assert set(phases) <= set(SOLVE_PHASES)
    runs: list[list[tuple[int, int]]] = []  # consecutive events of one phase
    for k, (p, d, t) in enumerate(events):
        if k == 0 or p != events[k - 1][0] or d < events[k - 1][1]:
            runs.append([])
        runs[-1].append((d, t))
    for r in runs:
        assert all(0 <= d <= t for d, t in r) and len({t for _, t in r}) == 1
    assert events[0] == ("train", 0, 20) and ("train", 20, 20) in events
    labels = [stage_label(c) for r in seen["running"] for _, c in r.values()]
    assert "solve: train 0%" in labels and any(x.startswith("solve: descend") for x in labels)
    assert all(x for x in labels)  # every code the bar got reads as a stage


def test_stage_labels_fit_the_pool_channel():
    assert [stage_label(k + 1) for k in range(len(STAGES))] == list(STAGES)
    assert stage_label(0) == "" and stage_label(MAX_STAGE_CODE + 1) == ""
    assert MAX_STAGE_CODE <= 127  # the process pool's channel is int8
    sent = []
    p = UnitProgress(lambda u, n, s: sent.append(stage_label(s)), unit=0, need=10, every=3600.0)
    p.set_stage("solve")
    for done in range(0, 101, 5):
        p.solver("train", done, 100)  # a new phase at once, a new tenth throttled
    p.solver("descend", 3, 4)
    p.solver("mystery", 1, 2)  # not a known phase: not shown
    p.solver("relax", 5, 0)  # no total: shown as done
    assert sent == ["solve", "solve: train 0%", "solve: descend 70%", "solve: relax 100%"]
    # The bar counts the running units by what their codes say, solver phases included.
    bar = runner.Progress(total=10, initial=0, enabled=False)
    bar.running({0: (0, STAGES.index("solve") + 1), 1: (0, p.stage), 2: (0, 0)})
    assert bar._postfix().endswith("| solve:1 solve: relax 100%:1")


def test_unit_progress_is_throttled_capped_monotone_and_never_raises():
    sent: list[tuple[int, int, int]] = []
    p = UnitProgress(lambda u, n, s: sent.append((u, n, s)), unit=7, need=10, every=3600.0)
    p.set_stage("solve")  # a stage change is sent at once
    p.start_round(kept=0, short=10)
    for _ in range(50):  # 50 valid paths: half a path each, capped at the round's 10
        p.valid()
    p.advance(3)  # never back
    p.set_stage("canonicalise")
    p.advance(10)  # never the whole unit before its summary
    assert sent == [(7, 0, STAGES.index("solve") + 1), (7, 5, STAGES.index("canonicalise") + 1)]
    assert p.paths == 9

    calls = []

    def broken(u, n, s):
        calls.append(n)
        raise OSError("channel gone")

    q = UnitProgress(broken, unit=0, need=10, every=0.0)
    q.set_stage("worlds")
    q.advance(4)
    q.set_stage("write")
    assert calls == [0] and q.sink is None  # switched off after its first failure


def test_shared_progress_reports_running_units_only():
    import multiprocessing as mp

    ch = executors.SharedProgress(mp.get_context("spawn"), 5, every=0.1)
    ch(3, 7, 2)
    ch(1, 0, 1)
    assert ch.running() == {1: (0, 1), 3: (7, 2)}
    ch.clear(3)
    assert ch.running() == {1: (0, 1)}


@pytest.mark.parametrize(
    "module",
    ["autopath_data.pipeline.cli", "autopath_data.inspect.cli", "autopath_data.train.cli",
     "autopath_data.planner.cli", "autopath_data.evaluate.cli"],
)  # fmt: skip
def test_every_command_takes_json(module):
    import argparse
    import importlib

    parser = importlib.import_module(module).build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = [
        name
        for name, p in sub.choices.items()
        if not any("--json" in a.option_strings for a in p._actions)
    ]
    assert not missing, f"{parser.prog}: no --json on {missing}"
