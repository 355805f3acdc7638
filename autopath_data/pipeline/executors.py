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
def run_serial(spec: UnitSpec, units: Sequence[int], on_result: OnResult) -> None:
    """Run units one after another in this process (``--workers 1``)."""
    done = 0
    try:
        for u in units:
            on_result(run_unit(spec, u))
            done += 1
    except KeyboardInterrupt:
        raise Interrupted(done) from None


# ------------------------------------------------------------------ process pool
def _worker_init(parent: int | None = None) -> None:
    # The driver handles Ctrl-C and stops the workers itself; a worker dying of SIGINT
    # mid-task would only break the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    if parent is not None:
        stop_with_parent(parent)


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
) -> None:
    """Run units on a ``ProcessPoolExecutor`` of ``workers`` processes (spawn context)."""
    if workers <= 1:
        run_serial(spec, units, on_result)
        return
    ctx = mp.get_context(start_method)
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
    )
    done_count = 0
    try:
        futures = {pool.submit(run_unit, spec, u): u for u in units}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in sorted(finished, key=lambda f: futures[f]):
                exc = f.exception()
                if exc is not None:
                    raise _fail(futures[f], exc) from exc
                on_result(f.result())
                done_count += 1
    except KeyboardInterrupt:
        _stop_pool(pool)
        raise Interrupted(done_count) from None
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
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
def _ray_unit(spec: UnitSpec, unit: int) -> dict[str, Any]:
    return run_unit(spec, unit)


def run_ray(
    spec: UnitSpec,
    units: Sequence[int],
    workers: int,
    on_result: OnResult,
    address: str | None = None,
    max_retries: int = 3,
    log_to_driver: bool = True,
) -> None:
    """Run units as Ray tasks (1 CPU each) on the cluster at ``address``, or on a local Ray
    with ``workers`` CPUs. Each task writes its shard into the shared store ``spec.out``
    (a path every node sees, or a URL). ``max_retries``: how often Ray reruns a task whose
    worker died; ``log_to_driver``: the workers' output shows in the driver's terminal."""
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
    refs = {remote.remote(spec_ref, u): u for u in units}
    pending = list(refs)
    done_count = 0
    try:
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            for r in finished:
                try:
                    summary = ray.get(r)
                except Exception as e:  # a task error: name the unit
                    cause = getattr(e, "cause", None) or e
                    raise _fail(refs[r], cause) from e
                on_result(summary)
                done_count += 1
    except KeyboardInterrupt:
        _cancel_ray(ray, pending, started_here)
        raise Interrupted(done_count) from None
    except BaseException:
        _cancel_ray(ray, pending, started_here)
        raise
    finally:
        if started_here:
            ray.shutdown()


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
