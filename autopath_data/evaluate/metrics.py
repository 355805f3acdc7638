"""Episode and suite metrics, in the paper's words (Table I) plus the BARN challenge score.

Per episode: ``success``; ``length`` (m, the executed path: the sum of the arcs' lengths);
``time`` (s, until the episode ended); ``velocity`` (m/s, length / time); ``turn`` (deg/m,
the accumulated absolute heading change, turning on the spot included, per metre driven);
``planner_ms`` (mean wall time of the policy's ``act`` per cycle); the minimum static
clearance and pedestrian gap (m); and on BARN ``barn_score = success * t_opt /
clip(time, 4 t_opt, 8 t_opt)`` with ``t_opt`` = the challenge's reference path length /
``barn_speed`` (2 m/s, the challenge's).

Per suite: ``SR`` (with its 95 % Wilson interval), the means of length, time, velocity and
turn over the *successful* episodes (as the paper reports them), the counts of static and
pedestrian collisions and of timeouts, the planner time per cycle over every cycle (mean,
median, p95) and the mean BARN score over all episodes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from autopath_data.evaluate.config import EvalSuiteConfig
from autopath_data.evaluate.episode import EpisodeResult
from autopath_data.evaluate.suites import barn_reference_length


def barn_score(success: bool, t: float, t_opt: float) -> float:
    """The BARN challenge's score of one run: success * t_opt / clip(t, 4 t_opt, 8 t_opt)."""
    if not success or not (t_opt > 0):
        return 0.0
    return float(t_opt / min(max(t, 4.0 * t_opt), 8.0 * t_opt))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a proportion k / n (0, 0 for n = 0)."""
    if n == 0:
        return 0.0, 0.0
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def episode_metrics(res: EpisodeResult, cfg: EvalSuiteConfig) -> dict[str, Any]:
    """The metrics of one episode (plain JSON-able values)."""
    a = res.arrays
    cmd = a["cmd"]
    dt = cfg.robot.dt
    n = len(cmd)
    moved = cmd[:, 0] * dt
    turned = np.abs(cmd[:, 1]) * dt
    if res.status.startswith("collision") and n:  # the colliding period was not driven
        moved, turned = moved[:-1], turned[:-1]
    length = float(np.abs(moved).sum())
    t = float(a["t"][-1]) if len(a["t"]) else 0.0
    ms = a["planner_ms"][np.isfinite(a["planner_ms"])]
    out: dict[str, Any] = {
        "index": res.spec.index,
        "world": {"family": res.spec.world[0], "seed": res.spec.world[1]},
        "status": res.status,
        "success": res.status == "success",
        "length": length,
        "time": t,
        "velocity": length / t if t > 0 else 0.0,
        "turn": float(np.degrees(turned.sum()) / length) if length > 1e-6 else 0.0,
        "cycles": n,
        "planner_ms": float(ms.mean()) if len(ms) else float("nan"),
        "feasible_fraction": float(np.mean(a["feasible"])) if n else float("nan"),
        "shield_cycles": int(np.sum(a["shield"])),
        "min_static_clearance": float(np.min(a["static_clearance"])),
        "min_ped_gap": float(np.min(a["ped_gap"])) if len(a["ped_gap"]) else float("inf"),
        "route_length": res.info.get("route_length"),
        "reachable": res.info.get("reachable"),
        "time_limit": res.info.get("time_limit"),
        "wall_s": res.info.get("wall_s"),
    }
    if res.spec.world[0] == "barn":
        ref = barn_reference_length(res.spec.world[1])
        t_opt = ref / cfg.barn_speed
        out["barn_t_opt"] = t_opt
        out["barn_score"] = barn_score(out["success"], t, t_opt)
    return out


def _mean(xs: Sequence[float]) -> float | None:
    v = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
    return float(np.mean(v)) if v else None


def summarize(
    episodes: Sequence[dict[str, Any]], planner_ms: np.ndarray | None = None
) -> dict[str, Any]:
    """Suite metrics from episode metrics (see the module docstring). ``planner_ms``: every
    cycle's time (ms) for the median and p95 (else from the episodes' means only)."""
    n = len(episodes)
    ok = [e for e in episodes if e["success"]]
    k = len(ok)
    lo, hi = wilson(k, n)
    status = [e["status"] for e in episodes]
    out: dict[str, Any] = {
        "episodes": n,
        "SR": k / n if n else 0.0,
        "SR_ci95": [lo, hi],
        "length": _mean([e["length"] for e in ok]),
        "time": _mean([e["time"] for e in ok]),
        "velocity": _mean([e["velocity"] for e in ok]),
        "turn": _mean([e["turn"] for e in ok]),
        "collisions_static": status.count("collision_static"),
        "collisions_pedestrian": status.count("collision_pedestrian"),
        "timeouts": status.count("timeout"),
        "unreachable": sum(1 for e in episodes if e.get("reachable") is False),
    }
    cycles = sum(e["cycles"] for e in episodes)
    w = [e["planner_ms"] * e["cycles"] for e in episodes if math.isfinite(e["planner_ms"])]
    out["planner_ms"] = float(sum(w) / cycles) if cycles and w else None
    if planner_ms is not None and len(planner_ms):
        pm = np.asarray(planner_ms, dtype=np.float64)
        pm = pm[np.isfinite(pm)]
        if len(pm):
            out["planner_ms_p50"] = float(np.median(pm))
            out["planner_ms_p95"] = float(np.percentile(pm, 95))
    if episodes and "barn_score" in episodes[0]:
        out["barn_score"] = _mean([e["barn_score"] for e in episodes])
    out["wall_s"] = _mean([e.get("wall_s") for e in episodes])
    return out
