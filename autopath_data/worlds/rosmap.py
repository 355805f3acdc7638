"""ROS map_server maps (YAML + PGM): read as worlds, write PGM images.

The YAML keys follow map_server: ``image`` (path relative to the YAML file), ``resolution``
(m / pixel), ``origin`` [x, y, yaw] (the lower-left pixel's corner in the world, m, rad),
``negate``, ``occupied_thresh``, ``free_thresh``, optional ``mode`` (trinary, scale, raw).
Occupancy probability of a pixel value v (0..255) is ``(255 - v) / 255`` (``v / 255`` when
negated); above ``occupied_thresh`` is an obstacle, below ``free_thresh`` is free, between is
unknown. Image row 0 is the top of the map (largest y).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from autopath_data.config import check
from autopath_data.errors import WorldError
from autopath_data.worlds.world import World

_PGM_TOKEN = re.compile(rb"(?:\s|#[^\n]*\n?)*([^\s#]+)")


def read_pgm(path: str | Path) -> np.ndarray:
    """Pixel values [H, W] (uint8 or uint16, row 0 = top) of a binary (P5) or ASCII (P2) PGM."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise WorldError(f"{path}: cannot read map image ({e.strerror})") from None
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise WorldError(f"{path}: not a PGM image (magic {magic!r}, expected P5 or P2)")
    pos, head = 2, []
    for _ in range(3):
        m = _PGM_TOKEN.match(data, pos)
        if not m or not m.group(1).isdigit():
            raise WorldError(f"{path}: malformed PGM header")
        head.append(int(m.group(1)))
        pos = m.end()
    w, h, maxval = head
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise WorldError(f"{path}: bad PGM size {w}x{h} or maxval {maxval}")
    dtype = np.uint8 if maxval < 256 else np.dtype(">u2")
    if magic == b"P5":
        raw = data[pos + 1 :]  # exactly one whitespace byte after maxval
        n = w * h * np.dtype(dtype).itemsize
        if len(raw) < n:
            raise WorldError(f"{path}: PGM truncated ({len(raw)} of {n} pixel bytes)")
        img = np.frombuffer(raw[:n], dtype=dtype).reshape(h, w)
    else:
        try:
            vals = np.array(data[pos:].split(), dtype=np.int64)
        except ValueError:
            raise WorldError(f"{path}: non-numeric pixel in ASCII PGM") from None
        if len(vals) < w * h:
            raise WorldError(f"{path}: PGM truncated ({len(vals)} of {w * h} pixels)")
        img = vals[: w * h].reshape(h, w)
    img = img.astype(np.float64)
    return (
        np.round(img * (255.0 / maxval)).astype(np.uint8) if maxval != 255 else img.astype(np.uint8)
    )


def write_pgm(path: str | Path, img: np.ndarray) -> Path:
    """Write ``img[H, W]`` (uint8, row 0 = top) as a binary P5 PGM."""
    path = Path(path)
    img = np.ascontiguousarray(img, dtype=np.uint8)
    h, w = img.shape
    path.write_bytes(f"P5\n# autopath-data\n{w} {h}\n255\n".encode() + img.tobytes())
    return path


def _load_image(path: Path) -> np.ndarray:
    if path.suffix.lower() == ".pgm":
        return read_pgm(path)
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("L"), dtype=np.uint8)
    except (OSError, UnidentifiedImageError) as e:
        raise WorldError(f"{path}: cannot read map image ({e})") from None


@dataclass(frozen=True)
class RosMap:
    """A loaded map: ``occupied`` / ``unknown`` [H, W] (row 0 = top) and its placement."""

    occupied: np.ndarray
    unknown: np.ndarray
    resolution: float
    origin: tuple[float, float, float]


def read_rosmap(yaml_path: str | Path) -> RosMap:
    """Read a map_server YAML and its image; WorldError naming the file when it is not a map."""
    yaml_path = Path(yaml_path)
    try:
        meta = yaml.safe_load(yaml_path.read_text())
    except OSError as e:
        raise WorldError(f"{yaml_path}: cannot read map YAML ({e.strerror})") from None
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        first = str(e).strip().splitlines()[0]
        raise WorldError(f"{yaml_path}: not a map YAML ({first})") from None
    if not isinstance(meta, dict):
        raise WorldError(f"{yaml_path}: not a map YAML (expected a mapping of keys)")
    missing = [k for k in ("image", "resolution", "origin") if k not in meta]
    if missing:
        raise WorldError(f"{yaml_path}: not a map YAML (missing {', '.join(missing)})")

    def num(key: str, default: Any) -> float:
        v = meta.get(key, default)
        if isinstance(v, bool) and key != "negate" or not isinstance(v, (int, float)):
            raise WorldError(f"{yaml_path}: {key} must be a number, got {v!r}")
        return float(v)

    res = num("resolution", None)
    if not res > 0:
        raise WorldError(f"{yaml_path}: resolution must be > 0 m, got {res}")
    origin = meta["origin"]
    if (
        not isinstance(origin, (list, tuple))
        or len(origin) not in (2, 3)
        or not all(isinstance(v, (int, float)) and np.isfinite(v) for v in origin)
    ):
        raise WorldError(f"{yaml_path}: origin must be [x, y, yaw], got {origin!r}")
    ox, oy, oyaw = (float(v) for v in (*origin, 0.0)[:3])
    negate = bool(num("negate", 0))
    occ_t, free_t = num("occupied_thresh", 0.65), num("free_thresh", 0.196)
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise WorldError(f"{yaml_path}: mode must be trinary, scale or raw, got {mode!r}")
    if not isinstance(meta["image"], str):
        raise WorldError(f"{yaml_path}: image must be a file name, got {meta['image']!r}")
    img = _load_image(yaml_path.parent / meta["image"]).astype(np.float64)
    if mode == "raw":
        occupied, unknown = (img > occ_t * 100) & (img <= 100), img > 100
    else:
        p = img / 255.0 if negate else (255.0 - img) / 255.0
        occupied = p > occ_t
        unknown = ~occupied & (p >= free_t)
    return RosMap(occupied, unknown, res, (ox, oy, oyaw))


@dataclass(frozen=True)
class RosMapConfig:
    """ROS map importer: ``path`` to the YAML; ``unknown`` pixels count as occupied or free."""

    path: str = ""
    unknown: Literal["occupied", "free"] = "occupied"

    def __post_init__(self) -> None:
        check(bool(self.path), "path", "a map YAML file is required (params.path)")
        check(self.unknown in ("occupied", "free"), "unknown", "must be 'occupied' or 'free'")


def build_rosmap(cfg: RosMapConfig, seed: int, resolution: float) -> World:
    """The map as a world: occupied pixels merged into boxes; bounds = the map's extent."""
    from autopath_data.worlds.families import grid_to_boxes

    m = read_rosmap(cfg.path)
    occ = m.occupied | (m.unknown if cfg.unknown == "occupied" else False)
    grid = occ[::-1]  # row 0 = bottom (y up)
    ox, oy, yaw = m.origin
    boxes = grid_to_boxes(grid, (0.0, 0.0), m.resolution)
    h, w = grid.shape
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64) * m.resolution
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    if len(boxes):
        boxes[:, :2] = boxes[:, :2] @ rot.T + (ox, oy)
        boxes[:, 4] = yaw
    cw = corners @ rot.T + (ox, oy)
    lo, hi = cw.min(0), cw.max(0)
    return World((lo[0], lo[1], hi[0], hi[1]), boxes=boxes, resolution=resolution)
