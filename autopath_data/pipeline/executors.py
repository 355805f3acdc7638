"""Executors: run work units in-process, on a local process pool, or as Ray tasks.

Every executor calls the same :func:`autopath_data.pipeline.unit.run_unit` (one unit = one
shard, written whole by the task that made it) and hands each unit's small summary dict to
``on_result`` in the driver as it completes. Results never depend on the executor: a unit's
output is a function of (recipe, root seed, unit index) only.

Ctrl-C, SIGTERM and SIGHUP in the driver (inside :func:`signals_interrupt`): pending units
are cancelled, running ones are stopped (pool workers terminated and joined, Ray tasks
cancelled) before :class:`Interrupted` is raised, so nothing is written after the driver
returns; shards already marked complete stay. Pool workers also end themselves if the driver
dies (:func:`stop_with_parent`).

Progress within units (``on_progress``, optional): running units report how far they are
(:class:`~autopath_data.pipeline.unit.UnitProgress`, at most every ``progress_every`` s) and
the driver hears ``on_progress({unit: (paths, stage)})`` for the units running now, polled at
the same interval; a unit leaves the map before its summary reaches ``on_result``. The
channel is shared memory for the process pool (:class:`SharedProgress`: no lock, no extra
process, nothing a terminated worker can leave broken), a small actor for Ray
(:class:`ProgressBoard`) and a plain call in-process. It is a side channel: it never changes
what a unit computes, and a channel that fails is switched off, never failing the run.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Any

from autopath_data.errors import AutoPathError
from autopath_data.pipeline.unit import UnitSpec, run_unit

OnResult = Callable[[dict[str, Any]], None]
# {unit: (paths done, stage)} of the units running now; stage: 1 + index in STAGES
OnProgress = Callable[[dict[int, tuple[int, int]]], None]
PROGRESS_EVERY = 0.2  # s: at most this often a unit reports, and the driver polls


class Interrupted(Exception):  # noqa: N818 - a control-flow signal, not an error
    """The run was stopped by Ctrl-C; ``completed`` units finished before it."""

    def __init__(self, completed: int):
        self.completed = completed
        super().__init__(f"interrupted after {completed} units")


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP in the driver, raised like Ctrl-C so every executor stops the same way."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"signal {signal.Signals(signum).name}")


class _Caught:
    signum: int | None = None


@contextmanager
def signals_interrupt(signums: Sequence[int] = (signal.SIGTERM, signal.SIGHUP)):
    """While inside, SIGTERM / SIGHUP raise :class:`Terminated` in the main thread (once; a
    second signal during the clean-up is ignored). Yields an object whose ``signum`` is the
    signal caught (SIGINT too), or None. Outside the main thread it changes nothing."""
    caught = _Caught()
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return

    def handler(signum, frame):
        if caught.signum is not None:
            return
        caught.signum = signum
        raise Terminated(signum)

    def on_int(signum, frame):
        if caught.signum is not None:
            return
        caught.signum = signum
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, handler) for sig in signums}
    previous[signal.SIGINT] = signal.signal(signal.SIGINT, on_int)
    try:
        yield caught
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


class UnitFailed(AutoPathError):
    """A work unit raised; the message names the unit and the cause."""


def _fail(unit: int, exc: BaseException) -> UnitFailed:
    return UnitFailed(f"unit {unit} failed: {type(exc).__name__}: {exc}")


# ------------------------------------------------------------------ in-process
def run_serial(
    spec: UnitSpec,
    units: Sequence[int],
    on_result: OnResult,
    on_progress: OnProgress | None = None,
    progress_every: float = PROGRESS_EVERY,
) -> None:
    """Run units one after another in this process (``--workers 1``)."""
    done = 0

    def sink(unit: int, paths: int, stage: int) -> None:  # called by the running unit
        on_progress({unit: (paths, stage)})

    try:
        for u in units:
            summary = run_unit(spec, u, sink if on_progress else None, progress_every)
            on_result(summary)
            done += 1
    except KeyboardInterrupt:
        raise Interrupted(done) from None


# ------------------------------------------------------------------ process pool
class SharedProgress:
    """The process pool's progress channel: per unit, its paths (int64) and stage (int8) in
    shared memory. A worker writes only the slots of the unit it runs (:meth:`__call__`, the
    unit's sink); the driver reads the running units (stage != 0) and clears a unit's slots
    when its summary arrives (the worker has written them for the last time by then)."""

    def __init__(self, ctx: Any, n_units: int, every: float = PROGRESS_EVERY):
        self.n_units = int(n_units)
        self.every = float(every)
        self._paths = ctx.RawArray("q", max(self.n_units, 1))
        self._stage = ctx.RawArray("b", max(self.n_units, 1))
        self._views: tuple[Any, Any] | None = None

    def __getstate__(self) -> dict[str, Any]:  # sent to the workers when they start
        return {**self.__dict__, "_views": None}

    def _np(self):
        if self._views is None:
            import numpy as np

            self._views = (
                np.frombuffer(self._paths, dtype=np.int64),
                np.frombuffer(self._stage, dtype=np.int8),
            )
        return self._views

    def __call__(self, unit: int, paths: int, stage: int) -> None:
        p, s = self._np()
        p[unit] = paths
        s[unit] = stage

    def running(self) -> dict[int, tuple[int, int]]:
        import numpy as np

        p, s = self._np()
        idx = np.flatnonzero(s)
        return {int(u): (int(p[u]), int(s[u])) for u in idx}

    def clear(self, unit: int) -> None:
        p, s = self._np()
        s[unit] = 0
        p[unit] = 0


_CHANNEL: SharedProgress | None = None  # this pool worker's progress channel


def _worker_init(parent: int | None = None, channel: SharedProgress | None = None) -> None:
    # The driver handles Ctrl-C and stops the workers itself; a worker dying of SIGINT
    # mid-task would only break the pool.
    global _CHANNEL
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    _CHANNEL = channel
    if parent is not None:
        stop_with_parent(parent)


def _pool_unit(spec: UnitSpec, unit: int) -> dict[str, Any]:
    ch = _CHANNEL
    return run_unit(spec, unit, ch, ch.every if ch is not None else PROGRESS_EVERY)


def _shared_progress(ctx: Any, n_units: int, every: float) -> SharedProgress | None:
    """A pool channel for ``n_units`` units, or None (no progress within units) when shared
    memory cannot be had."""
    try:
        return SharedProgress(ctx, n_units, every)
    except Exception:
        return None


def _poll(channel: Any, on_progress: OnProgress) -> bool:
    """Hand the running units of ``channel`` to ``on_progress``; False when that failed (the
    caller switches progress off; Ctrl-C still propagates)."""
    try:
        on_progress(channel.running())
        return True
    except Exception:
        return False


def stop_with_parent(parent: int, every: float = 0.5) -> None:
    """End this process at once if ``parent`` dies (kill -9 of the driver): the kernel's
    parent-death signal on Linux, and a watchdog thread everywhere. Its unfinished shard stays
    unmarked, as after any crash."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(every)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="autopath-parent-watch", daemon=True).start()


def run_local(
    spec: UnitSpec,
    units: Sequence[int],
    workers: int,
    on_result: OnResult,
    start_method: str = "spawn",
    on_progress: OnProgress | None = None,
    progress_every: float = PROGRESS_EVERY,
) -> None:
    """Run units on a ``ProcessPoolExecutor`` of ``workers`` processes (spawn context);
    ``on_progress`` hears the running units every ``progress_every`` s (module docstring)."""
    if workers <= 1:
        run_serial(spec, units, on_result, on_progress, progress_every)
        return
    ctx = mp.get_context(start_method)
    channel = None
    if on_progress is not None:
        channel = _shared_progress(ctx, spec.recipe.plan.n_shards, progress_every)
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_worker_init,
        initargs=(os.getpid(), channel),
    )
    done_count = 0
    try:
        futures = {pool.submit(_pool_unit, spec, u): u for u in units}
        pending = set(futures)
        while pending:
            timeout = max(progress_every, 0.02) if channel is not None else None
            finished, pending = wait(pending, timeout=timeout, return_when=FIRST_COMPLETED)
            for f in sorted(finished, key=lambda f: futures[f]):
                exc = f.exception()
                if exc is not None:
                    raise _fail(futures[f], exc) from exc
                if channel is not None:
                    channel.clear(futures[f])
                on_result(f.result())
                done_count += 1
            if channel is not None and not _poll(channel, on_progress):
                channel = None  # progress off; the workers' writes go nowhere
    except KeyboardInterrupt:
        stop_pool(pool)
        raise Interrupted(done_count) from None
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel pending futures and terminate the workers (their unfinished shards stay unmarked)."""
    procs = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)
        if p.is_alive():
            p.kill()
            p.join(timeout=5)


# ------------------------------------------------------------------ Ray
class ProgressBoard:
    """Ray's progress channel (an actor with no CPU): the running units' latest reports."""

    def __init__(self) -> None:
        self.units: dict[int, tuple[int, int]] = {}

    def report(self, unit: int, paths: int, stage: int) -> None:
        self.units[unit] = (paths, stage)

    def forget(self, unit: int) -> None:
        self.units.pop(unit, None)

    def snapshot(self) -> dict[int, tuple[int, int]]:
        return dict(self.units)


class _BoardSink:
    """A unit's sink that tells the board (fire and forget)."""

    def __init__(self, board: Any):
        self.board = board

    def __call__(self, unit: int, paths: int, stage: int) -> None:
        self.board.report.remote(unit, paths, stage)


def _ray_unit(
    spec: UnitSpec, unit: int, board: Any = None, every: float = PROGRESS_EVERY
) -> dict[str, Any]:
    return run_unit(spec, unit, _BoardSink(board) if board is not None else None, every)


def run_ray(
    spec: UnitSpec,
    units: Sequence[int],
    workers: int,
    on_result: OnResult,
    address: str | None = None,
    max_retries: int = 3,
    log_to_driver: bool = True,
    on_progress: OnProgress | None = None,
    progress_every: float = PROGRESS_EVERY,
) -> None:
    """Run units as Ray tasks (1 CPU each) on the cluster at ``address``, or on a local Ray
    with ``workers`` CPUs. Each task writes its shard into the shared store ``spec.out``
    (a path every node sees, or a URL). ``max_retries``: how often Ray reruns a task whose
    worker died; ``log_to_driver``: the workers' output shows in the driver's terminal (when
    this call starts Ray). ``on_progress``: the running units, through a :class:`ProgressBoard`
    actor polled every ``progress_every`` s."""
    try:
        import ray
    except ImportError:
        raise AutoPathError(
            "the ray executor needs Ray: pip install 'autopath-data[ray]'"
        ) from None
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": log_to_driver}
        # ray.init installs its own SIGTERM handler (it aborts the driver): keep ours, so
        # SIGTERM / SIGHUP cancel the tasks and stop cleanly like Ctrl-C.
        handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)}
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=max(workers, 1), **kwargs)
        if threading.current_thread() is threading.main_thread():
            for sig, h in handlers.items():
                if h is not None:
                    signal.signal(sig, h)
    # a task whose worker died (node lost, OOM kill) runs again up to max_retries times: safe,
    # a unit rewrites its whole shard and marks it last; a unit's own error is not retried
    remote = ray.remote(num_cpus=1, max_retries=max(0, int(max_retries)))(_ray_unit)
    spec_ref = ray.put(spec)
    board = actor = _start_board(ray) if on_progress is not None else None
    refs = {remote.remote(spec_ref, u, board, progress_every): u for u in units}
    pending = list(refs)
    done_count = 0
    finished_units: set[int] = set()
    try:
        while pending:
            timeout = max(progress_every, 0.02) if board is not None else None
            finished, pending = ray.wait(pending, num_returns=1, timeout=timeout)
            for r in finished:
                try:
                    summary = ray.get(r)
                except Exception as e:  # a task error: name the unit
                    cause = getattr(e, "cause", None) or e
                    raise _fail(refs[r], cause) from e
                if board is not None:
                    finished_units.add(refs[r])
                    _quietly(lambda b=board, u=refs[r]: b.forget.remote(u))
                on_result(summary)
                done_count += 1
            if board is not None:
                try:
                    snap = ray.get(board.snapshot.remote(), timeout=10)
                    on_progress({u: v for u, v in snap.items() if u not in finished_units})
                except Exception:
                    board = None  # progress off for the rest of the run
    except KeyboardInterrupt:
        _cancel_ray(ray, pending, started_here)
        raise Interrupted(done_count) from None
    except BaseException:
        _cancel_ray(ray, pending, started_here)
        raise
    finally:
        if actor is not None and not started_here:
            _quietly(lambda: ray.kill(actor))
        if started_here:
            ray.shutdown()


def _quietly(call: Callable[[], Any]) -> None:
    try:
        call()
    except Exception:
        pass


def _start_board(ray: Any) -> Any:
    """A :class:`ProgressBoard` actor (no CPU), or None when it cannot be started."""
    try:
        return ray.remote(num_cpus=0)(ProgressBoard).remote()
    except Exception:
        return None


def _cancel_ray(ray: Any, pending: Sequence[Any], started_here: bool) -> None:
    """Stop the outstanding tasks. A local Ray this run started is shut down whole (its
    workers die with it), because ``ray.cancel`` of a task that is finishing at that moment
    can abort the driver inside Ray (ray-project/ray#54798, "Tried to complete task that was
    not pending"). On a cluster we do not own, the tasks are cancelled one by one; a task
    that escapes still cannot commit, since it checks the lease before its marker."""
    if started_here:
        return  # the caller's ray.shutdown() stops every worker
    for r in pending:
        try:
            ray.cancel(r, force=True)
        except Exception:  # already finished or gone
            pass


EXECUTORS = ("local", "ray")
