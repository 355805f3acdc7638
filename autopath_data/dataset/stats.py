"""Streaming per-field statistics: count, min, max, mean, std and quantiles q01..q99.

Moments, min and max are exact (Chan et al. parallel merge in float64). Quantiles are exact
for uint8 codes (a 256-bin histogram) and, for float fields, computed from a deterministic
subsample of at most ``max_pool`` rows (exact while the field has fewer rows).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from autopath_data.fields import FieldSpec, stored_fields

QUANTILES = (0.01, 0.05, 0.10, 0.25, 0.50, 0.75, 0.90, 0.95, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)


def _out(v: np.ndarray, scalar: bool) -> Any:
    v = np.asarray(v, dtype=np.float64)
    return float(v.reshape(-1)[0]) if scalar else [float(x) for x in v.reshape(-1)]


class RunningStats:
    """Statistics per last-axis component of ``x[..., D]`` (``points[M, 64, 2]``: per x, y).

    ``scalar=True`` pools every element into one value (scalar fields).
    """

    def __init__(self, scalar: bool = False, max_pool: int = 200_000, seed: int = 0):
        self.scalar = scalar
        self.max_pool = int(max_pool)
        self.rng = np.random.default_rng(seed)
        self.n = 0
        self.mean: np.ndarray | None = None
        self.m2: np.ndarray | None = None
        self.lo: np.ndarray | None = None
        self.hi: np.ndarray | None = None
        self.pool: list[np.ndarray] = []
        self.pool_rows = 0
        self.keep_per_update = 4096

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        x = x.reshape(-1, 1) if (self.scalar or x.ndim == 1) else x.reshape(-1, x.shape[-1])
        if len(x) == 0:
            return
        m = len(x)
        mean = x.mean(0)
        m2 = ((x - mean) ** 2).sum(0)
        if self.n == 0:
            self.mean, self.m2, self.lo, self.hi = mean, m2, x.min(0), x.max(0)
        else:
            tot = self.n + m
            delta = mean - self.mean
            self.mean = self.mean + delta * (m / tot)
            self.m2 = self.m2 + m2 + delta**2 * (self.n * m / tot)
            self.lo = np.minimum(self.lo, x.min(0))
            self.hi = np.maximum(self.hi, x.max(0))
        self.n += m
        keep = (
            x
            if m <= self.keep_per_update
            else x[np.sort(self.rng.choice(m, self.keep_per_update, replace=False))]
        )
        self.pool.append(keep.astype(np.float32))
        self.pool_rows += len(keep)
        while self.pool_rows > self.max_pool:  # thin by half, and keep half as many from now on
            self.pool = [p[::2] for p in self.pool]
            self.pool_rows = sum(len(p) for p in self.pool)
            self.keep_per_update = max(1, self.keep_per_update // 2)

    def result(self) -> dict[str, Any]:
        if self.n == 0:
            return {"count": 0, "min": 0.0, "max": 0.0, "mean": 0.0, "std": 0.0}
        sc = self.scalar
        out: dict[str, Any] = {
            "count": int(self.n),
            "min": _out(self.lo, sc),
            "max": _out(self.hi, sc),
            "mean": _out(self.mean, sc),
            "std": _out(np.sqrt(self.m2 / self.n), sc),
        }
        qs = np.quantile(np.concatenate(self.pool, 0).astype(np.float64), QUANTILES, axis=0)
        for k, q in zip(QUANTILE_KEYS, qs, strict=True):
            out[k] = _out(q, sc)
        return out


class CodeStats:
    """Exact statistics of uint8 codes decoded as ``lo + quantum * code`` (pooled scalar)."""

    def __init__(self, lo: float, quantum: float):
        self.lo, self.quantum = float(lo), float(quantum)
        self.counts = np.zeros(256, dtype=np.int64)

    def update(self, codes: np.ndarray) -> None:
        self.counts += np.bincount(np.asarray(codes, dtype=np.uint8).reshape(-1), minlength=256)

    def result(self) -> dict[str, Any]:
        n = int(self.counts.sum())
        if n == 0:
            return {"count": 0, "min": 0.0, "max": 0.0, "mean": 0.0, "std": 0.0}
        v = self.lo + self.quantum * np.arange(256, dtype=np.float64)
        nz = np.nonzero(self.counts)[0]
        mean = float((self.counts * v).sum() / n)
        var = float((self.counts * (v - mean) ** 2).sum() / n)
        cdf = np.cumsum(self.counts) / n
        out: dict[str, Any] = {
            "count": n,
            "min": float(v[nz[0]]),
            "max": float(v[nz[-1]]),
            "mean": mean,
            "std": float(np.sqrt(var)),
        }
        for k, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
            out[k] = float(v[min(int(np.searchsorted(cdf, q)), 255)])
        return out


def make_accumulator(spec: FieldSpec, row_shape: tuple[int, ...], codec: dict[str, float] | None):
    """Accumulator for the field of ``spec`` whose rows have shape ``row_shape``: SDF codes
    (``sdf_code`` role) in metres through ``codec``, anything else per last-axis component."""
    if spec.sdf_code and codec is not None:
        return CodeStats(codec["lo"], codec["quantum"])
    return RunningStats(scalar=len(row_shape) == 0)


def compute_stats(
    group, meta: dict[str, Any], shards: list[int], progress: Callable[[int], None] | None = None
) -> dict[str, Any]:
    """Per-field stats of ``samples/*`` and ``paths/*`` (zarr ``group``) streamed shard by
    shard over the complete ``shards`` (``progress(1)`` after each): ``{"samples/rho": {...},
    ...}`` in schema order."""
    lay = meta["layout"]
    codec = meta["canonical"]["sdf_codec"]
    acc: dict[str, tuple[Any, Any, int]] = {}  # key -> (array, accumulator, rows per shard)
    for grp, rows in (("samples", lay["samples_per_shard"]), ("paths", lay["paths_per_shard"])):
        for spec in stored_fields(grp, lay):
            arr = group[spec.key]
            acc[spec.key] = (arr, make_accumulator(spec, tuple(arr.shape[1:]), codec), rows)
    for s in shards:
        for arr, a, rows in acc.values():
            a.update(arr[s * rows : (s + 1) * rows])
        if progress is not None:
            progress(1)
    return {k: a.result() for k, (_, a, _) in acc.items()}
