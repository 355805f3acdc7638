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
from autopath_data.evaluate.metrics import summarize, wilson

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


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value of ``b`` and ``c`` discordant pairs (the binomial test of
    b successes in b + c trials at 1/2); 1 when there are none."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def _episodes_by_key(paths: Sequence[str | Path]) -> tuple[dict[tuple, tuple], list[dict]]:
    """{(suite, seed, index): (success, world seed)} over the runs, and their summaries."""
    out: dict[tuple, tuple] = {}
    summaries = []
    for p in paths:
        s = read_summary(p)
        summaries.append(s)
        for e in s["episodes"]:
            key = (s["suite"], s["seed"], e["index"])
            if key in out:
                raise AutoPathError(f"{p}: episode {e['index']} of {s['suite']} seed {s['seed']} "
                                    "is in two runs of the same side")  # fmt: skip
            out[key] = (bool(e["success"]), e["world"]["seed"])
    return out, summaries


def compare(a: Sequence[str | Path], b: Sequence[str | Path]) -> dict[str, Any]:
    """Methods A and B on the same episodes: runs pooled per side, episodes paired by (suite,
    seed, index) and checked to share their world. SR with its Wilson interval per side, the
    discordant pairs (A only / B only succeeded) and the exact McNemar p-value: how often
    chance alone splits them so unevenly (two-sided). Episodes of one side only are
    refused."""
    ea, sa = _episodes_by_key(a)
    eb, sb = _episodes_by_key(b)
    if set(ea) != set(eb):
        one = sorted(set(ea) ^ set(eb))[0]
        side = "A" if one in ea else "B"
        raise AutoPathError(f"episode {one[2]} of {one[0]} seed {one[1]} is only in side {side}: "
                            "compare runs of the same suites, seeds and episodes")  # fmt: skip
    both = only_a = only_b = 0
    for key, (ok_a, world) in ea.items():
        ok_b, world_b = eb[key]
        if world != world_b:
            raise AutoPathError(f"episode {key[2]} of {key[0]} seed {key[1]}: the two sides ran "
                                "other worlds (another suite config)")  # fmt: skip
        both += ok_a and ok_b
        only_a += ok_a and not ok_b
        only_b += ok_b and not ok_a
    n = len(ea)
    k_a, k_b = both + only_a, both + only_b

    def side(ss: list[dict], k: int) -> dict[str, Any]:
        return {"methods": sorted({s["method"] for s in ss}), "runs": len(ss), "successes": k,
                "SR": k / n if n else 0.0, "SR_ci95": list(wilson(k, n))}  # fmt: skip

    return {
        "episodes": n,
        "suites": sorted({k[0] for k in ea}),
        "seeds": sorted({k[1] for k in ea}),
        "a": side(sa, k_a),
        "b": side(sb, k_b),
        "both": both,
        "a_only": only_a,
        "b_only": only_b,
        "neither": n - both - only_a - only_b,
        "mcnemar_p": mcnemar_p(only_a, only_b),
    }


def compare_text(r: dict[str, Any]) -> str:
    """``compare``'s result as a short markdown report."""
    a, b = r["a"], r["b"]

    def sr(s):
        return f"{s['SR']:.3f} [{s['SR_ci95'][0]:.3f}, {s['SR_ci95'][1]:.3f}]"

    return (
        f"{r['episodes']} paired episodes ({', '.join(r['suites'])}; seeds "
        f"{', '.join(map(str, r['seeds']))})\n\n"
        "| side | runs | SR [95 % Wilson] |\n|---|---|---|\n"
        f"| A ({', '.join(a['methods'])}) | {a['runs']} | {sr(a)} |\n"
        f"| B ({', '.join(b['methods'])}) | {b['runs']} | {sr(b)} |\n\n"
        f"both succeeded {r['both']}, A only {r['a_only']}, B only {r['b_only']}, neither "
        f"{r['neither']}; exact McNemar p = {r['mcnemar_p']:.3g}\n"
    )
