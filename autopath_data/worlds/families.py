"""World families: procedural generators and importers, each deterministic from (params, seed).

``make_world(family, params, seed, resolution)`` validates ``params`` into the family's frozen
config dataclass (unknown keys, wrong types and out-of-range values raise
:class:`ConfigError` naming ``world.params.<key>``) and builds a :class:`World`. Every random
draw comes from ``np.random.default_rng(SeedSequence([seed, attempt]))``. Procedural worlds
span ``[0, size] x [0, size]`` m; walls are boxes (the bounds are not obstacles).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from autopath_data.config import (
    build,
    check,
    check_range,
    check_settings,
    fraction,
    setting,
    to_dict,
)
from autopath_data.errors import ConfigError, WorldError
from autopath_data.worlds import barn, rosmap
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.primitives import grid_to_boxes
from autopath_data.worlds.world import (
    DEFAULT_RESOLUTION,
    MAX_GRID_NODES,
    MAX_RESOLUTION,
    MIN_RESOLUTION,
    World,
    grid_shape,
)

# Procedural worlds span [0, size]^2 m (docs/reliability.md, "Bounded inputs").
MAX_WORLD_SIZE = 1000.0

# ----------------------------------------------------------------------------- helpers


def family_rng(seed: int, attempt: int = 0) -> np.random.Generator:
    """The generator for try ``attempt`` of world ``seed`` (independent streams per attempt)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(attempt)]))


def border_walls(xmin: float, ymin: float, xmax: float, ymax: float, t: float) -> np.ndarray:
    """Four wall boxes [4, 5] of thickness ``t`` m lying inside the rectangle's edge."""
    w, h = xmax - xmin, ymax - ymin
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    return np.array(
        [
            [cx, ymin + t / 2, w, t, 0.0],
            [cx, ymax - t / 2, w, t, 0.0],
            [xmin + t / 2, cy, t, h, 0.0],
            [xmax - t / 2, cy, t, h, 0.0],
        ]
    )


def footprint_free_components(occ: np.ndarray, cell: float, radius: float) -> np.ndarray:
    """4-connected labels [ny, nx] of cells where a disc of ``radius`` m fits (0 = not free).

    A cell is free when the distance from its centre to the nearest occupied cell's edge
    (centre distance minus half a cell, conservative) is at least ``radius``.
    """
    if not occ.any():
        labels = np.ones(occ.shape, dtype=np.int32)
        return labels
    dist = ndimage.distance_transform_edt(~occ) * cell - 0.5 * cell
    labels, _ = ndimage.label(dist >= radius)
    return labels.astype(np.int32)


def connected_fraction(labels: np.ndarray) -> tuple[float, int]:
    """(share of free cells in the largest component, number of free cells)."""
    counts = np.bincount(labels.ravel())[1:]
    total = int(counts.sum())
    return (float(counts.max()) / total if total else 0.0), total


def _check_order(cfg: Any, name_lo: str, name_hi: str) -> None:
    """ConfigError(name_hi, ...) unless setting ``name_hi`` >= ``name_lo``."""
    lo, hi = getattr(cfg, name_lo), getattr(cfg, name_hi)
    check(hi >= lo, name_hi, f"must be >= {name_lo} ({lo}), got {hi}")


# ------------------------------------------------------------------------ random_dense


@dataclass(frozen=True)
class RandomDenseConfig:
    """The paper's "random dense static" scene: random circles and yawed boxes (metres).

    Obstacles are added until their union is expected to cover ``density`` of the area
    inside the walls (or ``max_obstacles`` is reached). A layout is kept when the
    largest free component for a disc of ``robot_radius`` m holds at least ``min_connected``
    of the free space; otherwise the next attempt's seed is tried, up to ``max_tries``.
    """

    size: float = setting(10.0, gt=0, le=MAX_WORLD_SIZE, unit="m")
    density: float = setting(0.2, ge=0, le=0.6)
    circle_fraction: float = fraction(0.5)
    radius_min: float = setting(0.1, gt=0, le=100, unit="m")
    radius_max: float = setting(0.35, gt=0, le=100, unit="m")
    side_min: float = setting(0.2, gt=0, le=100, unit="m")
    side_max: float = setting(0.7, gt=0, le=100, unit="m")
    walls: bool = True
    wall_thickness: float = setting(0.1, gt=0, le=10, unit="m")
    max_obstacles: int = setting(1000, ge=0, le=10**6)
    robot_radius: float = setting(0.2, gt=0, le=10, unit="m")
    min_connected: float = setting(0.8, gt=0, le=1)
    max_tries: int = setting(20, ge=1, le=10**4)

    def __post_init__(self) -> None:
        check_settings(self)
        _check_order(self, "radius_min", "radius_max")
        _check_order(self, "side_min", "side_max")


def _random_dense_layout(cfg: RandomDenseConfig, rng: np.random.Generator):
    """Circles [K, 3] and boxes [K, 5] of one draw.

    Uniformly placed shapes of total area S cover ``1 - exp(-S / A)`` of an area A on
    average, so shapes are added until S reaches ``-A ln(1 - density)``.
    """
    s = cfg.size
    t = cfg.wall_thickness if cfg.walls else 0.0
    m = cfg.max_obstacles
    is_circle = rng.random(m) < cfg.circle_fraction
    xy = rng.uniform(t, s - t, (m, 2))
    r = rng.uniform(cfg.radius_min, cfg.radius_max, m)
    lw = rng.uniform(cfg.side_min, cfg.side_max, (m, 2))
    yaw = rng.uniform(0, np.pi, m)
    area = np.where(is_circle, np.pi * r**2, lw[:, 0] * lw[:, 1])
    need = -((s - 2 * t) ** 2) * np.log1p(-cfg.density)
    k = int(np.searchsorted(np.cumsum(area), need)) + 1 if cfg.density > 0 else 0
    k = min(k, m)
    c, b = is_circle[:k], ~is_circle[:k]
    circles = np.c_[xy[:k][c], r[:k][c]]
    boxes = np.c_[xy[:k][b], lw[:k][b], yaw[:k][b]]
    return circles.reshape(-1, 3), boxes.reshape(-1, 5)


def _build_random_dense(cfg: RandomDenseConfig, seed: int, resolution: float) -> World:
    best = 0.0
    disc = Footprint(kind="disc", radius=cfg.robot_radius)
    s = cfg.size
    walls = border_walls(0, 0, s, s, cfg.wall_thickness) if cfg.walls else np.zeros((0, 5))
    for attempt in range(cfg.max_tries):
        circles, boxes = _random_dense_layout(cfg, family_rng(seed, attempt))
        w = World(
            (0.0, 0.0, s, s),
            circles=circles,
            boxes=np.concatenate([walls, boxes]),
            resolution=resolution,
        )
        frac, total = connected_fraction(disc.free_components(w))
        best = max(best, frac)
        if total and frac >= cfg.min_connected:
            return w
    raise WorldError(
        f"random_dense: no layout with free space connected for a {cfg.robot_radius} m disc in "
        f"{cfg.max_tries} tries (seed {seed}, best largest-component share {best:.3f}); "
        "lower density or min_connected"
    )


# -------------------------------------------------------------------------------- rects


@dataclass(frozen=True)
class RectsConfig:
    """PC-Planner 2D: ``n`` axis-aligned rectangles, sides U(size*side_min_frac,
    size*side_max_frac), at least ``min_gap`` m apart (and from the walls); border walls.
    ``min_gap`` None means 0.1 * size (PC-Planner's 0.1 in the unit box)."""

    size: float = setting(10.0, gt=0, le=MAX_WORLD_SIZE, unit="m")
    n: int = setting(10, ge=0, le=500)
    side_min_frac: float = setting(0.05, gt=0, lt=1)
    side_max_frac: float = setting(0.2, gt=0, lt=1)
    min_gap: float | None = None
    walls: bool = True
    wall_thickness: float = setting(0.1, gt=0, le=10, unit="m")
    max_tries: int = setting(20000, ge=1, le=10**6)

    def __post_init__(self) -> None:
        check_settings(self)
        _check_order(self, "side_min_frac", "side_max_frac")
        if self.min_gap is not None:  # at most the world's side
            check_range(self.min_gap, "min_gap", 0, self.size, unit="m")


def _place_rects(cfg: RectsConfig, rng: np.random.Generator, gap: float, tries: int):
    """Rectangles [n, 4] (x0, y0, x1, y1) by rejection sampling, or None when jammed."""
    s = cfg.size
    t = cfg.wall_thickness if cfg.walls else 0.0
    lo, hi = t + (gap if cfg.walls else 0.0), s - t - (gap if cfg.walls else 0.0)
    wh = rng.uniform(cfg.side_min_frac * s, cfg.side_max_frac * s, (tries, 2))
    u = rng.random((tries, 2))
    placed: list[tuple[float, float, float, float]] = []
    for (w, h), (ux, uy) in zip(wh.tolist(), u.tolist(), strict=True):
        if len(placed) == cfg.n:
            break
        if hi - lo < max(w, h):
            continue
        x0 = lo + ux * (hi - lo - w)
        y0 = lo + uy * (hi - lo - h)
        x1, y1 = x0 + w, y0 + h
        if all(
            x0 >= p[2] + gap or x1 <= p[0] - gap or y0 >= p[3] + gap or y1 <= p[1] - gap
            for p in placed
        ):
            placed.append((x0, y0, x1, y1))
    return np.array(placed).reshape(-1, 4) if len(placed) == cfg.n else None


def _build_rects(cfg: RectsConfig, seed: int, resolution: float) -> World:
    s = cfg.size
    gap = 0.1 * s if cfg.min_gap is None else cfg.min_gap
    # A jammed layout restarts from a fresh attempt seed rather than retrying forever.
    per_attempt = max(50 * cfg.n, 200)
    placed = None
    for attempt in range(max(cfg.max_tries // per_attempt, 1)):
        placed = _place_rects(cfg, family_rng(seed, attempt), gap, per_attempt)
        if placed is not None:
            break
    if placed is None:
        raise WorldError(
            f"rects: cannot place {cfg.n} rectangles {gap} m apart in {cfg.max_tries} tries "
            f"(seed {seed}); lower n, min_gap or side_max_frac"
        )
    boxes = np.stack(
        [
            0.5 * (placed[:, 0] + placed[:, 2]),
            0.5 * (placed[:, 1] + placed[:, 3]),
            placed[:, 2] - placed[:, 0],
            placed[:, 3] - placed[:, 1],
            np.zeros(len(placed)),
        ],
        1,
    )
    walls = border_walls(0, 0, s, s, cfg.wall_thickness) if cfg.walls else np.zeros((0, 5))
    return World((0.0, 0.0, s, s), boxes=np.concatenate([walls, boxes]), resolution=resolution)


# ----------------------------------------------------------------------------- cellular


@dataclass(frozen=True)
class CellularConfig:
    """BARN-style cellular automaton on a grid of about ``cell`` m squares (the cell is
    adjusted to ``size / round(size / cell)`` so the grid spans the world exactly).

    Initial fill ~ U(fill_min, fill_max), then U{smooth_min..smooth_max} passes of: a cell
    becomes filled with >= ``fill_threshold`` of its 8 neighbours filled, empty with
    <= ``clear_threshold`` (BARN's rule; with ``walls`` the outer ring is filled and counts).
    A map is kept only when the largest free component for a disc of ``robot_radius`` m
    holds at least ``min_connected`` of the free cells; otherwise the next attempt's seed is
    tried, up to ``max_tries``.
    """

    size: float = setting(10.0, gt=0, le=MAX_WORLD_SIZE, unit="m")
    cell: float = setting(0.15, gt=0, le=MAX_WORLD_SIZE / 4, unit="m")
    fill_min: float = fraction(0.15)
    fill_max: float = fraction(0.30)
    smooth_min: int = setting(2, ge=0, le=100)
    smooth_max: int = setting(4, ge=0, le=100)
    fill_threshold: int = setting(5, ge=0, le=8)
    clear_threshold: int = setting(1, ge=0, le=8)
    walls: bool = True
    robot_radius: float = setting(0.2, gt=0, le=10, unit="m")
    min_connected: float = setting(0.99, gt=0, le=1)
    max_tries: int = setting(50, ge=1, le=10**4)

    def __post_init__(self) -> None:
        check_settings(self)
        check(self.size / self.cell >= 4, "cell", f"must be <= size / 4, got {self.cell}")
        _check_order(self, "fill_min", "fill_max")
        _check_order(self, "smooth_min", "smooth_max")
        check(
            self.clear_threshold < self.fill_threshold,
            "clear_threshold",
            f"must be < fill_threshold ({self.fill_threshold}), got {self.clear_threshold}",
        )
        # the connectivity raster has (size / cell * ceil(cell / 0.05))^2 cells
        n = int(round(self.size / self.cell))
        fine = n * max(int(np.ceil(self.cell / 0.05)), 1)
        check(
            fine * fine <= MAX_GRID_NODES,
            "cell",
            f"the connectivity raster would have {fine} x {fine} cells, more than "
            f"{MAX_GRID_NODES:_} (lower size)",
        )


_KERNEL8 = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=np.int16)


def ca_step(
    occ: np.ndarray, fill_threshold: int = 5, clear_threshold: int = 1, walls: bool = True
) -> np.ndarray:
    """One smoothing pass: filled with >= ``fill_threshold`` of 8 neighbours filled, empty with
    <= ``clear_threshold``, else unchanged; outside the grid counts as filled when ``walls``."""
    cnt = ndimage.convolve(occ.astype(np.int16), _KERNEL8, mode="constant", cval=int(walls))
    return np.where(cnt >= fill_threshold, True, np.where(cnt <= clear_threshold, False, occ))


def cellular_grid(cfg: CellularConfig, rng: np.random.Generator) -> np.ndarray:
    """One cellular-automaton occupancy grid [n, n] (bool, row = y) drawn from ``rng``."""
    n = int(round(cfg.size / cfg.cell))
    fill = rng.uniform(cfg.fill_min, cfg.fill_max)
    passes = int(rng.integers(cfg.smooth_min, cfg.smooth_max + 1))
    occ = rng.random((n, n)) < fill
    ring = np.zeros((n, n), dtype=bool)
    ring[[0, -1], :] = True
    ring[:, [0, -1]] = True
    if cfg.walls:
        occ |= ring
    for _ in range(passes):
        occ = ca_step(occ, cfg.fill_threshold, cfg.clear_threshold, cfg.walls)
        if cfg.walls:
            occ |= ring
    return occ


def _build_cellular(cfg: CellularConfig, seed: int, resolution: float) -> World:
    # Check connectivity on a sub-cell raster (cheap) before paying for the SDF build.
    sub = max(int(np.ceil(cfg.cell / 0.05)), 1)
    best = 0.0
    for attempt in range(cfg.max_tries):
        occ = cellular_grid(cfg, family_rng(seed, attempt))
        fine = np.repeat(np.repeat(occ, sub, 0), sub, 1)
        cell = cfg.size / occ.shape[0]
        frac, total = connected_fraction(
            footprint_free_components(fine, cell / sub, cfg.robot_radius)
        )
        best = max(best, frac)
        if total and frac >= cfg.min_connected:
            boxes = grid_to_boxes(occ, (0.0, 0.0), cfg.size / occ.shape[0])
            return World((0.0, 0.0, cfg.size, cfg.size), boxes=boxes, resolution=resolution)
    raise WorldError(
        f"cellular: no map with free space connected for a {cfg.robot_radius} m disc in "
        f"{cfg.max_tries} tries (seed {seed}, best largest-component share {best:.3f}); "
        "lower fill_max or robot_radius"
    )


# -------------------------------------------------------------------------------- rooms


@dataclass(frozen=True)
class RoomsConfig:
    """Rooms on a jittered ``rows`` x ``cols`` grid, thin walls with door gaps, and an
    optional corridor (a band ``corridor_width`` m tall between two room rows that every
    neighbouring room opens onto). Doors form a random spanning tree (every room reachable)
    plus extra doors with probability ``extra_door_prob``."""

    size: float = setting(10.0, gt=0, le=MAX_WORLD_SIZE, unit="m")
    rows: int = setting(3, ge=1, le=100)
    cols: int = setting(3, ge=1, le=100)
    wall_thickness: float = setting(0.1, gt=0, le=10, unit="m")
    door_width: float = setting(0.8, gt=0, le=MAX_WORLD_SIZE, unit="m")
    jitter: float = setting(0.2, ge=0, lt=0.5)
    corridor: bool = True
    corridor_width: float = setting(1.0, gt=0, le=MAX_WORLD_SIZE, unit="m")
    extra_door_prob: float = fraction(0.3)
    robot_radius: float = setting(0.2, gt=0, le=10, unit="m")

    def __post_init__(self) -> None:
        check_settings(self)
        check(
            self.door_width >= 2 * self.robot_radius,
            "door_width",
            f"must be >= 2 * robot_radius ({2 * self.robot_radius} m), got {self.door_width}",
        )
        for name in ("door_width", "corridor_width"):  # at most the world's side
            check_range(getattr(self, name), name, 0, self.size, lo_open=True, unit="m")
        check(
            self.corridor_width >= 2 * self.robot_radius + self.wall_thickness,
            "corridor_width",
            "must be >= 2 * robot_radius + wall_thickness",
        )
        band = self.size - (self.corridor_width if self.corridor else 0.0)
        need = self.door_width + 2 * self.wall_thickness + 0.1
        room = min(band / self.rows, self.size / self.cols) * (1 - 2 * self.jitter)
        check(
            room >= need, "size", f"rooms would be {room:.2f} m, too small for doors ({need:.2f} m)"
        )


def _splits(rng: np.random.Generator, total: float, n: int, jitter: float) -> np.ndarray:
    base = np.linspace(0.0, total, n + 1)
    base[1:-1] += rng.uniform(-jitter, jitter, n - 1) * total / n
    return base


def _build_rooms(cfg: RoomsConfig, seed: int, resolution: float) -> World:
    rng = family_rng(seed)
    s, t, door = cfg.size, cfg.wall_thickness, cfg.door_width
    xb = _splits(rng, s, cfg.cols, cfg.jitter)
    if cfg.corridor:
        yr = _splits(rng, s - cfg.corridor_width, cfg.rows, cfg.jitter)
        k = int(rng.integers(1, cfg.rows)) if cfg.rows >= 2 else int(rng.integers(0, 2))
        yb = np.concatenate([yr[: k + 1], yr[k:] + cfg.corridor_width])
        corridor_band = k
    else:
        yb = _splits(rng, s, cfg.rows, cfg.jitter)
        corridor_band = -1
    nb = len(yb) - 1

    def node(b: int, c: int) -> int:
        return -1 if b == corridor_band else b * cfg.cols + c

    # Wall segments between neighbouring spaces: (orientation, coord, lo, hi, node_a, node_b).
    segs = []
    for b in range(nb):
        if b == corridor_band:
            continue
        for c in range(cfg.cols - 1):
            segs.append(("v", xb[c + 1], yb[b], yb[b + 1], node(b, c), node(b, c + 1)))
    for b in range(nb - 1):
        for c in range(cfg.cols):
            segs.append(("h", yb[b + 1], xb[c], xb[c + 1], node(b, c), node(b + 1, c)))
    # Random spanning tree (Kruskal on shuffled edges); the corridor is node -1.
    parent: dict[int, int] = {}

    def find(a: int) -> int:
        while parent.setdefault(a, a) != a:
            a = parent[a]
        return a

    has_door = np.zeros(len(segs), dtype=bool)
    for e in rng.permutation(len(segs)):
        a, b = find(segs[e][4]), find(segs[e][5])
        if a != b:
            parent[a] = b
            has_door[e] = True
    extra = rng.random(len(segs)) < cfg.extra_door_prob
    to_corridor = np.array([seg[4] == -1 or seg[5] == -1 for seg in segs], dtype=bool)
    has_door |= extra | to_corridor
    door_pos = rng.random(len(segs))
    boxes = [border_walls(0, 0, s, s, t)]
    for e, (o, coord, lo, hi, _, _) in enumerate(segs):
        lo, hi = lo - t / 2, hi + t / 2  # close the corners
        pieces = [(lo, hi)]
        if has_door[e]:
            a, b = lo + t + door / 2 + 0.05, hi - t - door / 2 - 0.05
            mid = a + door_pos[e] * max(b - a, 0.0)
            pieces = [(lo, mid - door / 2), (mid + door / 2, hi)]
        for p0, p1 in pieces:
            if p1 - p0 <= 1e-9:
                continue
            c, ln = 0.5 * (p0 + p1), p1 - p0
            boxes.append(
                np.array([[c, coord, ln, t, 0.0]] if o == "h" else [[coord, c, t, ln, 0.0]])
            )
    return World((0.0, 0.0, s, s), boxes=np.concatenate(boxes), resolution=resolution)


# ------------------------------------------------------------------------------ registry


def _square(cfg: Any) -> tuple[float, float, float, float]:
    """Bounds of a procedural world: ``[0, size] x [0, size]`` m."""
    return (0.0, 0.0, float(cfg.size), float(cfg.size))


@dataclass(frozen=True)
class Family:
    """A registered family: its config class, ``builder(config, seed, resolution) -> World``,
    a one-line description and, when the bounds follow from the config alone (procedural
    worlds), ``bounds(config)`` so that a huge grid is refused before anything is built."""

    config: type
    builder: Callable[[Any, int, float], World]
    description: str
    bounds: Callable[[Any], tuple[float, float, float, float]] | None = None

    def parse(self, params: Any = None, field: str = "world.params") -> Any:
        """The typed config from a params table (or the config itself, returned as is)."""
        if isinstance(params, self.config):
            return params
        return build(self.config, params or {}, field=field)

    def check_grid(self, cfg: Any, resolution: float, field: str = "resolution") -> None:
        """ConfigError(field, ...) when the world's grid would be too large (known bounds only)."""
        if self.bounds is None:
            return
        try:
            grid_shape(self.bounds(cfg), float(resolution))
        except WorldError as e:
            raise ConfigError(field, str(e)) from None


FAMILIES: dict[str, Family] = {}


def register_family(
    name: str,
    config: type,
    builder: Callable[[Any, int, float], World] | None = None,
    *,
    description: str = "",
    bounds: Callable[[Any], tuple[float, float, float, float]] | None = None,
    replace: bool = False,
) -> Any:
    """Register world family ``name``; returns its :class:`Family`.

    Without ``builder`` it returns a decorator registering the decorated function. A recipe's
    ``world.family`` may then name it, with ``[world.params]`` keys of ``config``. ValueError
    for a name already registered (unless ``replace``).
    """
    if builder is None:

        def decorate(fn: Callable[[Any, int, float], World]) -> Callable[[Any, int, float], World]:
            register_family(
                name, config, fn, description=description, bounds=bounds, replace=replace
            )
            return fn

        return decorate
    if not name:
        raise ValueError("a family needs a name")
    if name in FAMILIES and not replace:
        raise ValueError(f"family {name!r} is already registered")
    FAMILIES[name] = entry = Family(config, builder, description, bounds)
    return entry


def unregister_family(name: str) -> None:
    """Remove family ``name`` (no error if it is not registered)."""
    FAMILIES.pop(name, None)


# The built-in families, one call each (this order is the order ``FAMILIES`` lists them in).
register_family(
    "random_dense",
    RandomDenseConfig,
    _build_random_dense,
    description="paper's random dense static: circles and yawed boxes",
    bounds=_square,
)
register_family(
    "rects",
    RectsConfig,
    _build_rects,
    description="PC-Planner 2D: N axis-aligned rectangles, min gap",
    bounds=_square,
)
register_family(
    "cellular",
    CellularConfig,
    _build_cellular,
    description="BARN-style cellular automaton, connected",
    bounds=_square,
)
register_family(
    "rooms",
    RoomsConfig,
    _build_rooms,
    description="rooms joined by doors, optional corridor",
    bounds=_square,
)
register_family(
    "barn", barn.BarnConfig, barn.build_barn, description="the 300 real BARN worlds (seed = index)"
)
register_family(
    "rosmap",
    rosmap.RosMapConfig,
    rosmap.build_rosmap,
    description="ROS map_server PGM + YAML (params.path)",
)


def family_entry(family: str, field: str = "world.family") -> Family:
    """The registered family; ConfigError(field, "unknown family ... (known: ...)") if none."""
    if family not in FAMILIES:
        raise ConfigError(
            field, f"unknown family {family!r} (known: {', '.join(sorted(FAMILIES))})"
        )
    return FAMILIES[family]


def family_config(family: str, params: Any = None) -> Any:
    """The validated config dataclass of ``family`` built from ``params`` (a table, or already
    the family's config)."""
    if family not in FAMILIES:
        raise ConfigError(
            "world.family", f"unknown family {family!r} (known: {', '.join(FAMILIES)})"
        )
    return FAMILIES[family].parse(params)


def make_world(
    family: str, params: Any, seed: int, resolution: float = DEFAULT_RESOLUTION
) -> World:
    """Build the world of ``family`` from ``params`` (a table or the family's config) and
    ``seed`` (deterministic).

    ``resolution`` (m) is the SDF / occupancy grid spacing. Raises ConfigError for an unknown
    family, bad params or seed, WorldError when the world cannot be built or loaded.
    """
    cfg = family_config(family, params)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError("seed", f"must be an integer >= 0, got {seed!r}")
    check_range(int(seed), "seed", 0, 2**63, hi_open=True)
    if not (isinstance(resolution, (int, float)) and resolution > 0):
        raise ConfigError("resolution", f"must be > 0 m, got {resolution!r}")
    check_range(resolution, "resolution", MIN_RESOLUTION, MAX_RESOLUTION, unit="m")
    entry = FAMILIES[family]
    entry.check_grid(cfg, resolution)  # procedural worlds: a huge grid fails before building
    world = entry.builder(cfg, int(seed), float(resolution))
    world.family, world.seed, world.params = family, int(seed), to_dict(cfg)
    return world
