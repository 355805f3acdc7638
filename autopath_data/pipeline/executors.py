"""Executors: run work units in-process, on a local process pool, or as Ray tasks.

Every executor calls the same :func:`autopath_data.pipeline.unit.run_unit` (one unit = one
shard, written whole by the task that made it) and hands each unit's small summary dict to
``on_result`` in the driver as it completes. Results never depend on the executor: a unit's
output is a function of (recipe, root seed, unit index) only.

Ctrl-C (KeyboardInterrupt in the driver): pending units are cancelled, running ones are
stopped, and :class:`Interrupted` is raised; shards already marked complete stay.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from autopath_data.errors import AutoPathError
from autopath_data.pipeline.unit import UnitSpec, run_unit

OnResult = Callable[[dict[str, Any]], None]


class Interrupted(Exception):  # noqa: N818 - a control-flow signal, not an error
    """The run was stopped by Ctrl-C; ``completed`` units finished before it."""

    def __init__(self, completed: int):
        self.completed = completed
        super().__init__(f"interrupted after {completed} units")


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
def _worker_init() -> None:
    # The driver handles Ctrl-C and stops the workers itself; a worker dying of SIGINT
    # mid-task would only break the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
    futures = {pool.submit(run_unit, spec, u): u for u in units}
    pending = set(futures)
    done_count = 0
    try:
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


# ------------------------------------------------------------------ Ray
def _ray_unit(spec: UnitSpec, unit: int) -> dict[str, Any]:
    return run_unit(spec, unit)


def run_ray(
    spec: UnitSpec,
    units: Sequence[int],
    workers: int,
    on_result: OnResult,
    address: str | None = None,
) -> None:
    """Run units as Ray tasks (1 CPU each) on the cluster at ``address``, or on a local Ray
    with ``workers`` CPUs. Each task writes its shard into the shared store ``spec.out``
    (a path every node sees, or a URL)."""
    try:
        import ray
    except ImportError:
        raise AutoPathError(
            "the ray executor needs Ray: pip install 'autopath-data[ray]'"
        ) from None
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=max(workers, 1), **kwargs)
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_unit)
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
        for r in pending:
            ray.cancel(r, force=True)
        raise Interrupted(done_count) from None
    except BaseException:
        for r in pending:
            ray.cancel(r, force=True)
        raise
    finally:
        if started_here:
            ray.shutdown()


EXECUTORS = ("local", "ray")
