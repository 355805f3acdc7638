"""Run reports: ``summary.json``, a ``summary.md`` table, GIFs, and tables merging runs.

Columns (the paper's Table I, plus what a reader needs to trust it): SR (95 % Wilson
interval), Len (m), Time (s), Vel (m/s) and Turn (deg/m) as means over successful episodes,
static / pedestrian collisions, timeouts, planner ms per cycle (mean and p95), and the BARN
score on the barn suite.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.errors import AutoPathError
from autopath_data.evaluate.config import EvalSuiteConfig
from autopath_data.evaluate.metrics import summarize

COLUMNS = (
    ("Suite", "suite"),
    ("Method", "method"),
    ("N", "episodes"),
    ("SR", "SR"),
    ("Len (m)", "length"),
    ("Time (s)", "time"),
    ("Vel (m/s)", "velocity"),
    ("Turn (deg/m)", "turn"),
    ("Coll. s/p", "collisions"),
    ("Timeouts", "timeouts"),
    ("ms/cycle", "planner_ms"),
    ("BARN", "barn_score"),
)


def build_summary(
    cfg: EvalSuiteConfig, rows: Sequence[dict[str, Any]], ckpt: str | None, partial: bool = False
) -> dict[str, Any]:
    """The run's summary: what ran, the suite metrics and every episode's metrics."""
    ms = np.concatenate([np.asarray(r.get("_planner_ms", []), float) for r in rows] or [[]])
    episodes = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    return {
        "suite": cfg.suite,
        "method": cfg.method,
        "seed": cfg.seed,
        "episodes_planned": cfg.episodes,
        "ckpt": ckpt,
        "digest": cfg.digest(),
        "partial": bool(partial),
        "metrics": summarize(episodes, ms),
        "episodes": episodes,
    }


def _fmt(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def table_row(summary: dict[str, Any]) -> dict[str, str]:
    """One table row (column title -> text) of a summary."""
    m = summary["metrics"]
    lo, hi = m.get("SR_ci95", [None, None])
    ms = _fmt(m.get("planner_ms"), 1)
    if m.get("planner_ms_p95") is not None:
        ms += f" (p95 {m['planner_ms_p95']:.1f})"
    cells = {
        "Suite": summary["suite"],
        "Method": summary["method"] + (" (partial)" if summary.get("partial") else ""),
        "N": str(m["episodes"]),
        "SR": f"{m['SR']:.2f} [{_fmt(lo)}, {_fmt(hi)}]",
        "Len (m)": _fmt(m.get("length")),
        "Time (s)": _fmt(m.get("time")),
        "Vel (m/s)": _fmt(m.get("velocity")),
        "Turn (deg/m)": _fmt(m.get("turn"), 1),
        "Coll. s/p": f"{m['collisions_static']}/{m['collisions_pedestrian']}",
        "Timeouts": str(m["timeouts"]),
        "ms/cycle": ms,
        "BARN": _fmt(m.get("barn_score"), 3),
    }
    return cells


def markdown_table(summaries: Sequence[dict[str, Any]]) -> str:
    """A paper-style markdown table, one row per run (BARN column only when a run has it)."""
    rows = [table_row(s) for s in summaries]
    cols = [c for c, _ in COLUMNS]
    if not any("barn_score" in s["metrics"] for s in summaries):
        cols.remove("BARN")
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(r[c] for c in cols) + " |")
    return "\n".join(lines) + "\n"


def write_summary(out: Path, summary: dict[str, Any]) -> None:
    """``summary.json`` and ``summary.md`` in ``out``."""
    out = Path(out)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    m = summary["metrics"]
    text = [
        f"# {summary['suite']} / {summary['method']}"
        + (" (partial)" if summary["partial"] else ""),
        "",
        f"seed {summary['seed']}, {m['episodes']} of {summary['episodes_planned']} episodes, "
        f"checkpoint {summary['ckpt'] or '-'}, config digest {summary['digest']}",
        "",
        markdown_table([summary]),
        "Len, Time, Vel and Turn are means over successful episodes; SR with its 95 % Wilson "
        "interval; Coll. s/p = episodes ended by a static / pedestrian collision.",
        "",
        "| episode | world | status | Len (m) | Time (s) | ms/cycle |",
        "|---|---|---|---|---|---|",
    ]
    for e in summary["episodes"]:
        w = e["world"]
        text.append(
            f"| {e['index']} | {w['family']} {w['seed']} | {e['status']} | {e['length']:.2f} | "
            f"{e['time']:.1f} | {_fmt(e['planner_ms'], 1)} |"
        )
    (out / "summary.md").write_text("\n".join(text) + "\n")


def read_summary(path: str | Path) -> dict[str, Any]:
    """A run's summary from its directory (or its summary.json)."""
    p = Path(path)
    f = p / "summary.json" if p.is_dir() else p
    try:
        return json.loads(f.read_text())
    except FileNotFoundError:
        raise AutoPathError(f"{p}: no summary.json (not an autopath-eval run?)") from None
    except json.JSONDecodeError as e:
        raise AutoPathError(f"{f}: not a valid summary ({e})") from None


def merge(paths: Sequence[str | Path]) -> str:
    """One markdown table of several runs (in the order given)."""
    return markdown_table([read_summary(p) for p in paths])


def choose_gifs(rows: Sequence[dict[str, Any]], n: int) -> list[int]:
    """The episodes to animate: failures first, then successes, lowest index first."""
    fail = [r["index"] for r in rows if not r["success"]]
    ok = [r["index"] for r in rows if r["success"]]
    picks = fail[: max(n - 1, 1)] if fail else []
    picks += ok[: n - len(picks)]
    picks += fail[len(picks) : n]
    return sorted(set(picks[:n]))


def make_gifs(out: Path, cfg: EvalSuiteConfig, rows: Sequence[dict[str, Any]]) -> list[Path]:
    """GIFs of the chosen episodes (``output.gifs``) under ``out/gifs``."""
    from autopath_data.evaluate.plots import EpisodeScene, episode_gif
    from autopath_data.evaluate.records import episode_name, load_arrays
    from autopath_data.evaluate.suites import build_world

    made = []
    by_index = {r["index"]: r for r in rows}
    for i in choose_gifs(rows, cfg.output.gifs):
        a = load_arrays(out, i)
        path = Path(out) / "gifs" / f"{episode_name(i)}.gif"
        scene = EpisodeScene(build_world(cfg, i), a, by_index[i]["status"], f"{cfg.method} ep {i}",
                             cfg.robot.radius, cfg.crowd.radius)  # fmt: skip
        episode_gif(scene, path, cfg.output.gif_stride, cfg.robot.dt)
        made.append(path)
    return made
