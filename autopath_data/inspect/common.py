"""Helpers shared by the inspection commands and their pictures (numpy only; imported at module
level by both ``dataset_cmd`` and ``plots``, so neither imports the other): the expert segment
in the canonical frame, the progress bar of the long commands, and options added from a
table (one place per option)."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator

import numpy as np


def canonical_segment(
    points: np.ndarray, pose: np.ndarray, frame_yaw: float, arclength: float, local_goal: np.ndarray
) -> np.ndarray:
    """The expert path from the pose's arclength to the point nearest the local goal, in the
    canonical frame (origin at the pose, x towards the local goal)."""
    pts = np.asarray(points, np.float64)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    i0 = int(np.searchsorted(s, arclength, side="right") - 1)
    i1 = int(np.argmin(np.linalg.norm(pts - np.asarray(local_goal)[None], axis=1)))
    seg = np.vstack([np.asarray(pose[:2])[None], pts[i0 + 1 : max(i1, i0 + 1) + 1]])
    c, sn = np.cos(frame_yaw), np.sin(frame_yaw)
    d = seg - np.asarray(pose[:2])[None]
    return np.stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]], 1)


@contextlib.contextmanager
def progress_bar(total: int, desc: str, enabled: bool = True) -> Iterator[Callable[[int], None]]:
    """A tqdm bar on stderr (``unit`` shards) while inside; yields ``update(k)``. Shown only when
    ``enabled`` and stderr is a terminal, so piped output and error lines stay clean."""
    from tqdm import tqdm

    show = enabled and sys.stderr.isatty()
    bar = tqdm(total=total, desc=desc, unit="shard", disable=not show, leave=False, file=sys.stderr)
    try:
        yield bar.update
    finally:
        bar.close()


def add_options(parser, table: dict[str, dict], names) -> None:
    """Add the options ``names`` of ``table`` (flag -> ``add_argument`` keywords) to
    ``parser``; a name may be ``(flag, overrides)`` to change some keywords (its help)."""
    for opt in names:
        flag, extra = (opt, {}) if isinstance(opt, str) else opt
        parser.add_argument(flag, **{**table[flag], **extra})
