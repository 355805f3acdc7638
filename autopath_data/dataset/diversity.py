"""How diverse a dataset is: near-duplicate and featureless SDF windows, worlds, goals per world.

Measured on a seeded random subset of ``samples`` windows (uint8 codes as stored):

- *near-duplicate*: a window whose mean absolute code difference to another window of the
  subset is at most ``tolerance`` codes per cell (1 code = the codec quantum, 0.01 m by
  default). Found exactly without comparing every pair cell by cell: the mean absolute
  difference of two windows is at least the mean absolute difference of their block means
  (triangle inequality on each block), so only pairs whose block-mean distance is within the
  tolerance are compared in full.
- *featureless*: every cell at the codec's top code (nothing within ``hi`` of the robot's
  window, e.g. 2.0 m everywhere).
- *worlds* and *goals per world*: distinct ``paths/world_index`` values, and distinct goals
  (``paths/goal`` rounded to 1 mm) per world.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

BLOCK = 7  # 105 = 15 x 7: block means over 7 x 7 cells


@dataclass(frozen=True)
class DiversityReport:
    """Fractions in [0, 1] of the ``samples`` windows measured."""

    samples: int
    near_duplicate: float
    featureless: float
    tolerance_codes: float
    worlds: int
    goals_per_world_min: int
    goals_per_world_median: float
    paths: int

    def to_dict(self) -> dict:
        return asdict(self)


def _block_means(codes: np.ndarray, block: int) -> np.ndarray:
    n, ny, nx = codes.shape
    by, bx = ny // block, nx // block
    c = codes[:, : by * block, : bx * block].astype(np.float32)
    return c.reshape(n, by, block, bx, block).mean(axis=(2, 4)).reshape(n, -1)


def near_duplicates(codes: np.ndarray, tolerance: float = 1.0, chunk: int = 256) -> np.ndarray:
    """bool [N]: window i has another window j != i with mean |codes_i - codes_j| <= tolerance.

    ``codes``: uint8 [N, ny, nx]. Exact (see the module docstring for the pruning bound).
    """
    codes = np.asarray(codes)
    n = len(codes)
    out = np.zeros(n, dtype=bool)
    if n < 2:
        return out
    block = BLOCK if min(codes.shape[1:]) >= BLOCK else 1
    m = _block_means(codes, block)
    # Cells outside the block tiling are not in the bound: scale it to stay a lower bound.
    covered = (codes.shape[1] // block) * (codes.shape[2] // block) * block * block
    scale = covered / (codes.shape[1] * codes.shape[2])
    flat = codes.reshape(n, -1).astype(np.int16)
    for a in range(0, n, chunk):
        lb = np.abs(m[a : a + chunk, None, :] - m[None, :, :]).mean(-1) * scale
        for i, j in zip(*np.nonzero(lb <= tolerance + 1e-6), strict=True):
            i = a + int(i)
            if i == j or (out[i] and out[j]):
                continue
            if np.abs(flat[i] - flat[j]).mean() <= tolerance:
                out[i] = out[j] = True
    return out


def measure(ds, samples: int = 2000, seed: int = 0, tolerance: float = 1.0) -> DiversityReport:
    """Diversity of an open dataset (``open_dataset(...)``), from ``samples`` random windows."""
    n = len(ds)
    k = min(int(samples), n)
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(n, size=k, replace=False)) if k else np.zeros(0, np.int64)
    codes = np.asarray(ds.get(idx, fields=("sdf",), decode=False)["sdf"]) if k else None
    codec = ds.sdf_codec
    top = int(round((codec["hi"] - codec["lo"]) / codec["quantum"]))
    featureless = float((codes.reshape(k, -1) >= top).all(1).mean()) if k else 0.0
    dup = float(near_duplicates(codes, tolerance).mean()) if k else 0.0
    widx = np.asarray(ds.paths["world_index"][:])
    goals = np.round(np.asarray(ds.paths["goal"][:], dtype=np.float64) * 1000).astype(np.int64)
    per_world = []
    for w in np.unique(widx):
        g = goals[widx == w]
        per_world.append(len(np.unique(g, axis=0)))
    return DiversityReport(
        samples=k,
        near_duplicate=dup,
        featureless=featureless,
        tolerance_codes=float(tolerance),
        worlds=int(len(per_world)),
        goals_per_world_min=int(min(per_world)) if per_world else 0,
        goals_per_world_median=float(np.median(per_world)) if per_world else 0.0,
        paths=int(len(widx)),
    )
