"""Run an evaluation suite: episodes in this process or on a process pool, written as they end.

Layout of a run directory ``DIR``:

- ``run.json``: the resolved config, the method, the checkpoint, the config digest;
- ``episodes/NNNNN.json``: each episode's metrics (and spec), written when it ends;
- ``episodes/NNNNN.npz``: its trajectory, commands, planner times, pedestrian tracks,
  plans, routes (:class:`~autopath_data.evaluate.episode.EpisodeResult` arrays);
- ``pictures/NNNNN.png`` (``output.pictures``) and ``gifs/NNNNN.gif`` (``output.gifs``);
- ``summary.json`` / ``summary.md`` (:mod:`.report`).

An episode depends only on (config, index, checkpoint), so ``--workers W`` gives the same
numbers for any W (wall times aside). Ctrl-C (or SIGTERM) stops the workers, keeps every
finished episode and writes a summary of them marked ``partial``; ``resume=True`` runs only
the missing episodes of a run with the same config digest.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import shutil
import signal
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from autopath_data.errors import AutoPathError
from autopath_data.evaluate.config import EvalSuiteConfig, config_from_dict
from autopath_data.evaluate.episode import run_episode
from autopath_data.evaluate.metrics import episode_metrics
from autopath_data.evaluate.records import MARKER, episode_name, load_arrays, save_episode
from autopath_data.pipeline.executors import stop_pool, stop_with_parent

_CTX: dict[str, Any] = {}


# --------------------------------------------------------------------- one episode
def _policy(cfg: EvalSuiteConfig, ckpt: str | None):
    key = (cfg.digest(), ckpt)
    if _CTX.get("key") != key:
        from autopath_data.evaluate.methods import make_policy

        _CTX["policy"] = make_policy(cfg, ckpt)
        _CTX["key"] = key
    return _CTX["policy"]


def _title(cfg: EvalSuiteConfig, m: dict[str, Any]) -> str:
    w = m["world"]
    return (
        f"{cfg.suite} {cfg.method} ep {m['index']}  {m['status']}  "
        f"{m['length']:.1f} m {m['time']:.1f} s  ({w['family']} {w['seed']})"
    )


def run_one(cfg: EvalSuiteConfig, index: int, ckpt: str | None, out: str | None) -> dict:
    """Run episode ``index``, save it under ``out`` (when given) with its picture, and
    return its metrics plus its cycle times (``_planner_ms``)."""
    from autopath_data.evaluate.suites import build_world

    policy = _policy(cfg, ckpt)
    world = build_world(cfg, index)
    res = run_episode(cfg, index, policy, world)
    m = episode_metrics(res, cfg)
    if out is not None:
        o = Path(out)
        save_episode(o, res, m)
        if cfg.output.pictures:
            from autopath_data.evaluate.plots import EpisodeScene, episode_picture

            scene = EpisodeScene(world, res.arrays, res.status, _title(cfg, m), cfg.robot.radius,
                                 cfg.crowd.radius)  # fmt: skip
            episode_picture(scene, o / "pictures" / f"{episode_name(index)}.png")
    return {**m, "_planner_ms": res.arrays["planner_ms"].tolist()}


@contextlib.contextmanager
def one_torch_thread(cfg: EvalSuiteConfig):
    """One torch thread while episodes run in this process, as in every worker: the prior's
    sums then come out the same to the last bit whatever ``--workers`` (with torch's default
    two threads a crowd55 episode drifted 1e-6 m and then ended differently)."""
    if cfg.planner_method is None:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _worker_init(parent: int, cfg_dict: dict, ckpt: str | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop_with_parent(parent)
    cfg = config_from_dict(cfg_dict)
    if cfg.planner_method is not None:  # one torch thread per worker process
        import torch

        torch.set_num_threads(1)
    _CTX["cfg"] = cfg
    _CTX["ckpt"] = ckpt


def _worker_run(index: int, out: str | None) -> dict:
    return run_one(_CTX["cfg"], index, _CTX["ckpt"], out)


# ------------------------------------------------------------------------ the run
def prepare_out(out: Path, cfg: EvalSuiteConfig, ckpt: str | None, resume: bool, overwrite: bool):
    """Make ``out`` this run's directory; the indices of the episodes already finished."""
    marker = out / MARKER
    done: set[int] = set()
    if out.exists() and any(out.iterdir()):
        if not marker.exists():
            raise AutoPathError(f"{out}: exists, is not empty and is not an autopath-eval run")
        if resume:
            prev = json.loads(marker.read_text())
            if prev.get("digest") != cfg.digest() or prev.get("ckpt") != ckpt:
                raise AutoPathError(
                    f"{out}: --resume needs the same config and checkpoint (digest "
                    f"{prev.get('digest')} vs {cfg.digest()})"
                )
            for p in (out / "episodes").glob("*.json"):
                if p.stem.isdigit():
                    done.add(int(p.stem))
        elif overwrite:
            shutil.rmtree(out)
        else:
            raise AutoPathError(f"{out}: already holds a run; use --resume or --overwrite")
    out.mkdir(parents=True, exist_ok=True)
    marker.write_text(
        json.dumps(
            {"digest": cfg.digest(), "ckpt": ckpt, "config": cfg.to_dict()}, indent=1, default=str
        )
    )
    return done


def load_finished(out: Path, indices: list[int]) -> list[dict]:
    """The saved metrics (with cycle times) of finished episodes."""
    rows = []
    for i in indices:
        doc = json.loads((out / "episodes" / f"{episode_name(i)}.json").read_text())
        m = doc["metrics"]
        try:
            m["_planner_ms"] = load_arrays(out, i)["planner_ms"].tolist()
        except (OSError, KeyError, ValueError):
            m["_planner_ms"] = []
        rows.append(m)
    return rows


def run_suite(
    cfg: EvalSuiteConfig,
    out: str | Path | None = None,
    ckpt: str | None = None,
    workers: int = 1,
    progress: bool = True,
    resume: bool = False,
    overwrite: bool = False,
    on_episode: Callable[[dict], None] | None = None,
) -> dict[str, Any]:
    """Run ``cfg.episodes`` episodes; returns the summary (see :func:`.report.build_summary`).

    ``out`` None: nothing is written (metrics only). KeyboardInterrupt is re-raised after the
    finished episodes' summary is written (``partial``: True)."""
    from autopath_data.evaluate.report import build_summary, make_gifs, write_summary

    if not 1 <= workers <= 64:
        raise AutoPathError(f"--workers must be in 1..64, got {workers}")
    from autopath_data.evaluate.methods import check_method

    check_method(cfg)  # a bad [planner] key fails here, before the run directory is made
    o = Path(out) if out is not None else None
    done = prepare_out(o, cfg, ckpt, resume, overwrite) if o is not None else set()
    todo = [i for i in range(cfg.episodes) if i not in done]
    rows = load_finished(o, sorted(done)) if o is not None and done else []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=cfg.episodes, initial=len(done), unit="ep", desc=f"{cfg.suite} {cfg.method}"
        )

    def take(m: dict) -> None:
        rows.append(m)
        if on_episode is not None:
            on_episode(m)
        if bar is not None:
            ok = sum(r["success"] for r in rows)
            bar.set_postfix(SR=f"{ok / len(rows):.2f}", refresh=False)
            bar.update(1)

    interrupted = False
    out_s = str(o) if o is not None else None
    try:
        if workers == 1 or len(todo) <= 1:
            with one_torch_thread(cfg):
                for i in todo:
                    take(run_one(cfg, i, ckpt, out_s))
        else:
            _run_pool(cfg, todo, ckpt, out_s, workers, take)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
    rows.sort(key=lambda r: r["index"])
    summary = build_summary(cfg, rows, ckpt, partial=interrupted or len(rows) < cfg.episodes)
    if o is not None:
        write_summary(o, summary)
        if not interrupted and cfg.output.gifs:
            make_gifs(o, cfg, rows)
    if interrupted:
        raise KeyboardInterrupt
    return summary


def _run_pool(cfg, todo, ckpt, out, workers, take) -> None:
    ctx = mp.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(todo)),
        mp_context=ctx,
        initializer=_worker_init,
        initargs=(os.getpid(), cfg.to_dict(), ckpt),
    )
    try:
        futures = {pool.submit(_worker_run, i, out): i for i in todo}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in sorted(finished, key=lambda f: futures[f]):
                exc = f.exception()
                if exc is not None:
                    raise AutoPathError(
                        f"episode {futures[f]} failed: {type(exc).__name__}: {exc}"
                    ) from exc
                take(f.result())
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)
