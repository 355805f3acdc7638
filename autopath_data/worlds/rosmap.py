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
from autopath_data.worlds.primitives import grid_to_boxes
from autopath_data.worlds.world import MAX_COORDINATE, World, grid_shape

_PGM_TOKEN = re.compile(rb"(?:\s|#[^\n]*\n?)*([^\s#]+)")

# Bounds on imported maps (docs/reliability.md, "Bounded inputs"), checked from the headers
# before any pixel is decoded or any grid is allocated.
MAX_MAP_PIXELS = 50_000_000  # image width x height (e.g. 7000 x 7000)
MAX_MAP_BOXES = 1_000_000  # obstacle rectangles after merging pixel runs
MAX_YAML_BYTES = 1 << 20
MIN_MAP_RESOLUTION = 1e-3  # m / pixel
MAX_MAP_RESOLUTION = 10.0  # m / pixel
_PGM_HEAD_BYTES = 1 << 16  # magic, size, maxval and comments must fit in the first 64 KiB


def _check_pixels(path: Path, w: int, h: int) -> None:
    if w * h > MAX_MAP_PIXELS:
        raise WorldError(
            f"{path}: map image of {w} x {h} = {w * h:_} pixels is larger than "
            f"{MAX_MAP_PIXELS:_} pixels"
        )


def _pgm_header(path: Path, f: Any) -> tuple[bytes, int, int, int, int]:
    """(magic, width, height, maxval, offset after maxval) from an open PGM file."""
    head = f.read(_PGM_HEAD_BYTES)
    magic = head[:2]
    if magic not in (b"P5", b"P2"):
        raise WorldError(f"{path}: not a PGM image (magic {magic!r}, expected P5 or P2)")
    pos, vals = 2, []
    for _ in range(3):
        m = _PGM_TOKEN.match(head, pos)
        cut = m is not None and m.end() >= len(head) == _PGM_HEAD_BYTES
        if not m or not m.group(1).isdigit() or cut:
            raise WorldError(f"{path}: malformed PGM header")
        vals.append(int(m.group(1)))
        pos = m.end()
    w, h, maxval = vals
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise WorldError(f"{path}: bad PGM size {w}x{h} or maxval {maxval}")
    return magic, w, h, maxval, pos


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of a PGM or PIL-readable image from its header only (no pixel decoded)."""
    path = Path(path)
    if path.suffix.lower() == ".pgm":
        try:
            with open(path, "rb") as f:
                return _pgm_header(path, f)[1:3]
        except OSError as e:
            raise WorldError(f"{path}: cannot read map image ({e.strerror or e})") from None
    return _pil_call(path, lambda im: im.size)


def read_pgm(path: str | Path) -> np.ndarray:
    """Pixel values [H, W] (uint8, row 0 = top; 16-bit images scaled) of a binary (P5) or
    ASCII (P2) PGM.

    The header is parsed and the size checked against ``MAX_MAP_PIXELS`` before the pixels are
    read; WorldError names the file for anything that is not a readable PGM of that size.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            magic, w, h, maxval, pos = _pgm_header(path, f)
            _check_pixels(path, w, h)
            dtype = np.dtype(np.uint8) if maxval < 256 else np.dtype(">u2")
            n = w * h * dtype.itemsize
            if magic == b"P5":
                f.seek(pos + 1)  # exactly one whitespace byte after maxval
                raw = f.read(n)
            else:
                f.seek(pos)
                raw = f.read(w * h * 16 + _PGM_HEAD_BYTES)  # digits and whitespace per pixel
    except OSError as e:
        raise WorldError(f"{path}: cannot read map image ({e.strerror or e})") from None
    if magic == b"P5":
        if len(raw) < n:
            raise WorldError(f"{path}: PGM truncated ({len(raw)} of {n} pixel bytes)")
        img = np.frombuffer(raw, dtype=dtype, count=w * h).reshape(h, w)
    else:
        try:
            img = np.array(raw.split()[: w * h], dtype=np.int64)
        except (ValueError, OverflowError):
            raise WorldError(f"{path}: non-numeric pixel in ASCII PGM") from None
        if len(img) < w * h:
            raise WorldError(f"{path}: PGM truncated ({len(img)} of {w * h} pixels)")
        img = np.clip(img, 0, maxval).reshape(h, w)
    if maxval == 255:
        return img.astype(np.uint8)
    return np.round(img.astype(np.float32) * np.float32(255.0 / maxval)).astype(np.uint8)


def write_pgm(path: str | Path, img: np.ndarray) -> Path:
    """Write ``img[H, W]`` (uint8, row 0 = top) as a binary P5 PGM."""
    path = Path(path)
    img = np.ascontiguousarray(img, dtype=np.uint8)
    h, w = img.shape
    path.write_bytes(f"P5\n# autopath-data\n{w} {h}\n255\n".encode() + img.tobytes())
    return path


def _pil_call(path: Path, fn: Any) -> Any:
    """``fn(image)`` on the lazily opened PIL image; every failure a WorldError naming the file
    (PIL's decompression-bomb warning is an error here)."""
    import warnings

    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                return fn(im)
    except WorldError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise WorldError(f"{path}: map image too large ({e})") from None
    except OSError as e:
        raise WorldError(f"{path}: cannot read map image ({e.strerror or e})") from None
    except Exception as e:  # PIL plugins raise several types on corrupt files
        raise WorldError(f"{path}: cannot read map image ({type(e).__name__}: {e})") from None


def read_image_gray(path: str | Path, max_pixels: int = MAX_MAP_PIXELS) -> np.ndarray:
    """A PNG / other PIL image as uint8 gray values [H, W] (row 0 = top).

    The size is read from the header (PIL opens lazily) and checked against ``max_pixels``
    before any pixel is decoded; PIL's decompression-bomb warning and error, and any decoding
    failure, become a WorldError naming the file.
    """
    path = Path(path)

    def load(im: Any) -> np.ndarray:
        w, h = im.size
        if w * h > max_pixels:
            raise WorldError(
                f"{path}: map image of {w} x {h} = {w * h:_} pixels is larger than "
                f"{max_pixels:_} pixels"
            )
        return np.asarray(im.convert("L"), dtype=np.uint8)

    return _pil_call(path, load)


def _load_image(path: Path) -> np.ndarray:
    if path.suffix.lower() == ".pgm":
        return read_pgm(path)
    return read_image_gray(path)


@dataclass(frozen=True)
class RosMap:
    """A loaded map: ``occupied`` / ``unknown`` [H, W] (row 0 = top) and its placement."""

    occupied: np.ndarray
    unknown: np.ndarray
    resolution: float
    origin: tuple[float, float, float]


@dataclass(frozen=True)
class RosMapMeta:
    """A map YAML's settings, validated; ``image`` is the resolved image path."""

    image: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str


def read_rosmap_meta(yaml_path: str | Path) -> RosMapMeta:
    """Read and check a map_server YAML (no pixel read). WorldError naming the file unless it is
    a mapping with ``image``, a finite ``resolution`` in [0.001, 10] m / pixel, a finite
    ``origin`` within +-10^6 m (yaw within +-2 pi) and thresholds in [0, 1]."""
    yaml_path = Path(yaml_path)
    try:
        with open(yaml_path, "rb") as f:
            data = f.read(MAX_YAML_BYTES + 1)
    except OSError as e:
        raise WorldError(f"{yaml_path}: cannot read map YAML ({e.strerror or e})") from None
    if len(data) > MAX_YAML_BYTES:
        raise WorldError(f"{yaml_path}: not a map YAML (larger than {MAX_YAML_BYTES:_} bytes)")
    try:
        meta = yaml.safe_load(data.decode("utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError, RecursionError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise WorldError(f"{yaml_path}: not a map YAML ({first})") from None
    if not isinstance(meta, dict):
        raise WorldError(f"{yaml_path}: not a map YAML (expected a mapping of keys)")
    missing = [k for k in ("image", "resolution", "origin") if k not in meta]
    if missing:
        raise WorldError(f"{yaml_path}: not a map YAML (missing {', '.join(missing)})")

    def num(key: str, default: Any, lo: float, hi: float, unit: str = "") -> float:
        v = meta.get(key, default)
        if isinstance(v, bool) and key != "negate" or not isinstance(v, (int, float)):
            raise WorldError(f"{yaml_path}: {key} must be a number, got {v!r}")
        try:
            x = float(v)
        except OverflowError:
            x = float("inf")
        if not (np.isfinite(x) and lo <= x <= hi):
            raise WorldError(f"{yaml_path}: {key} must be in [{lo:g}, {hi:g}]{unit}, got {v}")
        return x

    res = num("resolution", None, MIN_MAP_RESOLUTION, MAX_MAP_RESOLUTION, " m / pixel")
    origin = meta["origin"]
    if (
        not isinstance(origin, (list, tuple))
        or len(origin) not in (2, 3)
        or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) <= MAX_COORDINATE
            for v in origin
        )
    ):
        raise WorldError(
            f"{yaml_path}: origin must be [x, y, yaw] of finite numbers within "
            f"+-{MAX_COORDINATE:g} m, got {origin!r}"
        )
    ox, oy, oyaw = (float(v) for v in (*origin, 0.0)[:3])
    if not abs(oyaw) <= 2 * np.pi:
        raise WorldError(f"{yaml_path}: origin yaw must be in [-2 pi, 2 pi] rad, got {oyaw}")
    negate = bool(num("negate", 0, 0, 1))
    occ_t = num("occupied_thresh", 0.65, 0.0, 1.0)
    free_t = num("free_thresh", 0.196, 0.0, 1.0)
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise WorldError(f"{yaml_path}: mode must be trinary, scale or raw, got {mode!r}")
    if not isinstance(meta["image"], str) or not meta["image"]:
        raise WorldError(f"{yaml_path}: image must be a file name, got {meta['image']!r}")
    return RosMapMeta(
        yaml_path.parent / meta["image"], res, (ox, oy, oyaw), negate, occ_t, free_t, mode
    )


def read_rosmap(yaml_path: str | Path) -> RosMap:
    """Read a map_server YAML and its image; WorldError naming the file when it is not a map
    (or its image has more than ``MAX_MAP_PIXELS`` pixels, checked before decoding)."""
    meta = read_rosmap_meta(yaml_path)
    img = _load_image(meta.image)  # uint8 [H, W]
    # per-value lookup tables: no float copy of the image
    v = np.arange(256, dtype=np.float64)
    if meta.mode == "raw":
        occ_lut = (v > meta.occupied_thresh * 100) & (v <= 100)
        unk_lut = v > 100
    else:
        p = v / 255.0 if meta.negate else (255.0 - v) / 255.0
        occ_lut = p > meta.occupied_thresh
        unk_lut = ~occ_lut & (p >= meta.free_thresh)
    return RosMap(occ_lut[img], unk_lut[img], meta.resolution, meta.origin)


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

    meta = read_rosmap_meta(cfg.path)
    w, h = image_size(meta.image)  # header only
    _check_pixels(meta.image, w, h)
    ox, oy, yaw = meta.origin
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64) * meta.resolution
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    cw = corners @ rot.T + (ox, oy)
    lo, hi = cw.min(0), cw.max(0)
    try:  # the world grid (map extent / world resolution), before any pixel is decoded
        grid_shape((lo[0], lo[1], hi[0], hi[1]), resolution)
    except WorldError as e:
        raise WorldError(f"{cfg.path}: {e}") from None
    m = read_rosmap(cfg.path)
    occ = m.occupied | (m.unknown if cfg.unknown == "occupied" else False)
    grid = occ[::-1]  # row 0 = bottom (y up)
    boxes = grid_to_boxes(grid, (0.0, 0.0), m.resolution)
    if len(boxes) > MAX_MAP_BOXES:
        raise WorldError(
            f"{cfg.path}: map has {len(boxes):_} obstacle rectangles after merging, more than "
            f"{MAX_MAP_BOXES:_}"
        )
    if len(boxes):
        boxes[:, :2] = boxes[:, :2] @ rot.T + (ox, oy)
        boxes[:, 4] = yaw
    return World((lo[0], lo[1], hi[0], hi[1]), boxes=boxes, resolution=resolution)
