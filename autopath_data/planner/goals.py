"""Circle-based multi-goal sampling and the goal-aligned canonical states of each goal.

Provisional goals (paper Sec. III-E): K directions evenly spaced on the circle of radius
rho around the robot, **starting at the nominal goal's direction** (so the nominal goal is
always goal 0 and the others are ``psi_0 + 2 pi k / K``). The candidates are spread over the
goals as evenly as possible: each goal gets ``C // K`` and the ``C % K`` goals nearest in angle
to the nominal direction get one more (110 over 20: the nominal goal and its 9 nearest
neighbours draw 6 samples, the other 10 draw 5).

Canonical states: for every goal k the robot-frame scan points are rotated by ``R(-psi_k)``,
rasterised and distance-transformed by exactly the dataset's code path
(:func:`autopath_data.canonical.canonical_sdf`, batched over the K frames), then quantised
and decoded by the dataset's SDF codec, so the prior sees the values a stored pair holds.
"""

from __future__ import annotations

import math

import numpy as np

from autopath_data.canonical.config import CanonicalConfig
from autopath_data.canonical.sdf import canonical_sdf
from autopath_data.geometry import wrap_angle


def provisional_directions(psi_nominal: float, k: int) -> np.ndarray:
    """K goal directions [K] (rad, robot frame, wrapped to [-pi, pi)): the nominal one first,
    then every ``2 pi / K`` counter-clockwise."""
    return wrap_angle(psi_nominal + 2.0 * math.pi * np.arange(k) / k)


def spread_candidates(total: int, k: int) -> np.ndarray:
    """Samples per goal [K] summing to ``total``: ``total // K`` each, one more for the
    ``total % K`` goals nearest in angle to the nominal goal (goal 0; ties: the
    counter-clockwise one first)."""
    base, extra = divmod(int(total), int(k))
    idx = np.arange(k)
    dist = np.minimum(idx, k - idx)  # angular steps from goal 0
    order = np.lexsort((idx > k / 2, dist))  # nearest first, counter-clockwise before
    counts = np.full(k, base, dtype=np.int64)
    counts[order[:extra]] += 1
    return counts


def goal_points(psi: np.ndarray, rho: float) -> np.ndarray:
    """Goal positions [K, 2] (m, robot frame) on the circle of radius ``rho``."""
    psi = np.asarray(psi, dtype=np.float64)
    return rho * np.stack([np.cos(psi), np.sin(psi)], -1)


def canonical_states(
    points_robot: np.ndarray, psi: np.ndarray, config: CanonicalConfig
) -> np.ndarray:
    """Goal-aligned SDFs [K, ny, nx] float32 (m) of one scan for K goal directions.

    ``points_robot`` [B, 2]: the scan's hit points in the robot frame (NaN: no return).
    The dataset's rasterisation and EDT (``canonical_sdf``) on the K frames at once, then the
    codec's quantisation round trip (``decode(encode(.))``), as the loader returns stored SDFs.
    """
    pts = np.asarray(points_robot, dtype=np.float64).reshape(-1, 2)
    psi = np.asarray(psi, dtype=np.float64).reshape(-1)
    batch = np.ascontiguousarray(np.broadcast_to(pts, (len(psi), *pts.shape)))
    d = canonical_sdf(batch, psi, config)
    return config.codec.decode(config.codec.encode(d))
