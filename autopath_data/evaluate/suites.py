"""Evaluation suites: their worlds and episodes, each a function of (config, episode index).

- ``static-dense``: the paper's random dense static scene, the ``random_dense`` family with
  the ``paper`` recipe's parameters (10 x 10 m, density 0.2), on held-out world seeds.
- ``crowd35`` / ``crowd55``: 35 / 55 social-force pedestrians in 20 x 10 m buildings
  (:func:`build_hall`: a walled hall with partial partition walls, pillars and tables; the
  paper's Autolab / Cumberland / Freiburg scenes are 20 x 10 m buildings).
- ``barn``: the real BARN worlds (the challenge's 50 test worlds by default), its start and
  goal, goal tolerance 1 m, 100 s, and its score.

Held-out seeds: world ``w`` of a suite with seed ``S`` is built from
``SeedSequence(S, spawn_key=(EVAL_STREAM, w))``, a stream no ``autopath-gen`` run draws from
(its worlds use spawn keys (0, w)): evaluation worlds are never training worlds, up to a
2^-63 collision that ``check_held_out`` rules out against a given dataset. Episode ``i``'s
start, waypoints and crowd come from ``SeedSequence(S, spawn_key=(EPISODE_STREAM, i))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from autopath_data.config import build, check_range, check_settings, setting, to_dict
from autopath_data.errors import AutoPathError
from autopath_data.evaluate.config import (  # noqa: F401 (the presets: re-exported)
    HALL,
    SUITE_PRESETS,
    EvalSuiteConfig,
    suite_preset,
)
from autopath_data.worlds import barn
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

EVAL_STREAM = 7  # world seeds
EPISODE_STREAM = 8  # starts, waypoints, crowds
# Start and waypoints lie in one free component for the disc grown by this much (m): the
# margin the dataset recipes connect their queries with (queries.component_margin).
CONNECT_MARGIN = 0.02
PAIR_TRIES = 50
# Replacement worlds tried (seeds from the same stream) when a world holds no episode of the
# suite's shape (e.g. no waypoints 6-10 m apart in its main free component).
WORLD_TRIES = 8


# ------------------------------------------------------------------------- seeds
def eval_world_seed(seed: int, world_index: int, attempt: int = 0) -> int:
    """The seed (< 2**63) of evaluation world ``world_index`` of a suite with ``seed``
    (``attempt`` > 0: its replacements, see :data:`WORLD_TRIES`)."""
    key = (EVAL_STREAM, int(world_index)) + ((int(attempt),) if attempt else ())
    ss = np.random.SeedSequence(int(seed), spawn_key=key)
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def episode_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of episode ``index`` (start, waypoints, crowd)."""
    return np.random.default_rng(
        np.random.SeedSequence(int(seed), spawn_key=(EPISODE_STREAM, index))
    )


# ------------------------------------------------------------------------ worlds
@dataclass(frozen=True)
class HallConfig:
    """A 20 x 10 m walled building for the crowd suites: ``partitions`` partial walls from the
    long sides (each leaving at least ``opening`` m free across the hall), ``pillars`` square
    pillars and ``tables`` round tables, none closer than ``gap`` m to another or to a wall."""

    length: float = setting(20.0, ge=2, le=200, unit="m")
    width: float = setting(10.0, ge=2, le=200, unit="m")
    wall_thickness: float = setting(0.15, ge=0.01, le=1, unit="m")
    partitions: int = setting(2, ge=0, le=20)
    partition_min: float = setting(2.0, ge=0, le=100, unit="m")
    partition_max: float = 4.0  # in [partition_min, 100] m
    opening: float = setting(4.0, ge=0.5, le=100, unit="m")
    pillars: int = setting(6, ge=0, le=200)
    pillar_min: float = setting(0.3, ge=0.05, le=5, unit="m")
    pillar_max: float = 0.7  # in [pillar_min, 5] m
    tables: int = setting(4, ge=0, le=200)
    table_min: float = setting(0.25, ge=0.05, le=5, unit="m")
    table_max: float = 0.5  # in [table_min, 5] m
    gap: float = setting(1.2, ge=0.5, le=10, unit="m")

    def __post_init__(self) -> None:
        check_settings(self)
        check_range(self.partition_max, "partition_max", self.partition_min, 100, unit="m")
        check_range(self.pillar_max, "pillar_max", self.pillar_min, 5, unit="m")
        check_range(self.table_max, "table_max", self.table_min, 5, unit="m")


def build_hall(cfg: HallConfig, seed: int, resolution: float) -> World:
    """A hall world (see :class:`HallConfig`), deterministic from ``seed``."""
    from autopath_data.worlds.families import border_walls, family_rng

    rng = family_rng(seed)
    L, W, t = cfg.length, cfg.width, cfg.wall_thickness
    boxes = [border_walls(0.0, 0.0, L, W, t)]
    # partitions: alternate sides, spread along the length
    xs = np.linspace(0, L, cfg.partitions + 2)[1:-1]
    for k, x in enumerate(xs):
        x = float(x + rng.uniform(-0.1, 0.1) * L / (cfg.partitions + 1))
        ln = float(min(rng.uniform(cfg.partition_min, cfg.partition_max), W - cfg.opening - t))
        if ln <= 0:
            continue
        from_top = (k + int(rng.integers(0, 2))) % 2 == 1
        y = W - t - ln / 2 if from_top else t + ln / 2
        boxes.append(np.array([[x, y, t, ln, 0.0]]))
    placed: list[tuple[float, float, float]] = []  # (x, y, bounding radius)
    walls = np.concatenate(boxes)

    def clear(x: float, y: float, r: float) -> bool:
        if not (
            t + cfg.gap + r <= x <= L - t - cfg.gap - r
            and t + cfg.gap + r <= y <= W - t - cfg.gap - r
        ):
            return False
        for bx, by, bl, bw, _ in walls[4:]:
            if abs(x - bx) < bl / 2 + r + cfg.gap and abs(y - by) < bw / 2 + r + cfg.gap:
                return False
        return all(math.hypot(x - px, y - py) >= r + pr + cfg.gap for px, py, pr in placed)

    pillars, circles = [], []
    for kind, count in (("pillar", cfg.pillars), ("table", cfg.tables)):
        for _ in range(count):
            for _try in range(100):
                if kind == "pillar":
                    s = float(rng.uniform(cfg.pillar_min, cfg.pillar_max))
                    r = s / math.sqrt(2)
                else:
                    r = s = float(rng.uniform(cfg.table_min, cfg.table_max))
                x, y = float(rng.uniform(0, L)), float(rng.uniform(0, W))
                if clear(x, y, r):
                    placed.append((x, y, r))
                    if kind == "pillar":
                        pillars.append([x, y, s, s, float(rng.uniform(0, math.pi / 2))])
                    else:
                        circles.append([x, y, r])
                    break
    if pillars:
        boxes.append(np.asarray(pillars))
    return World(
        (0.0, 0.0, L, W),
        circles=np.asarray(circles).reshape(-1, 3),
        boxes=np.concatenate(boxes),
        resolution=resolution,
    )


def barn_world_indices(cfg: EvalSuiteConfig) -> tuple[int, ...]:
    """The BARN world indices a ``barn`` suite cycles through."""
    if cfg.world.barn_worlds == "test":
        return barn.BARN_TEST_WORLDS
    return tuple(range(barn.BARN_N_WORLDS))


def world_key(cfg: EvalSuiteConfig, index: int) -> tuple[str, int]:
    """(family, seed) of episode ``index``'s world: the suite's world ``index //
    episodes_per_world``, or its first replacement that holds all of its episodes."""
    fam = cfg.world.family
    if fam == "barn":
        ids = barn_world_indices(cfg)
        return fam, int(ids[index % len(ids)])
    w = index // cfg.episode.episodes_per_world
    return fam, eval_world_seed(cfg.seed, w, _world_plan(cfg, w)[0])


@lru_cache(maxsize=8)
def _cached_world(family: str, params_json: str, seed: int, resolution: float) -> World:
    import json

    params = json.loads(params_json)
    if family == HALL:
        world = build_hall(build(HallConfig, params, field="world.params"), seed, resolution)
        world.family, world.seed, world.params = HALL, seed, params
        return world
    from autopath_data.worlds.families import make_world

    return make_world(family, params, seed, resolution)


def _world(cfg: EvalSuiteConfig, family: str, seed: int) -> World:
    import json

    params = json.dumps(to_dict(cfg.world.params), sort_keys=True)
    return _cached_world(family, params, seed, cfg.world.resolution)


def build_world(cfg: EvalSuiteConfig, index: int) -> World:
    """Episode ``index``'s world (the last few are cached per process)."""
    return _world(cfg, *world_key(cfg, index))


_PLANS: dict[tuple[str, int], tuple[int, dict[int, Any]]] = {}


def _world_plan(cfg: EvalSuiteConfig, w: int) -> tuple[int, dict[int, EpisodeSpec]]:
    """(attempt, episode specs) of the suite's world ``w``: the first of its seeds (attempt 0,
    then the replacements) in which every one of its episodes can be laid out; cached."""
    import json

    ck = (json.dumps(to_dict(cfg), sort_keys=True, default=str), int(w))
    plan = _PLANS.get(ck)
    if plan is not None:
        return plan
    epw = cfg.episode.episodes_per_world
    err: AutoPathError | None = None
    for attempt in range(WORLD_TRIES):
        world = _world(cfg, cfg.world.family, eval_world_seed(cfg.seed, w, attempt))
        try:
            specs = {i: _lay_out(cfg, i, world) for i in range(w * epw, (w + 1) * epw)}
        except AutoPathError as e:  # no such episode in this world: try a replacement
            err = e
            continue
        if len(_PLANS) > 256:
            _PLANS.clear()
        plan = _PLANS[ck] = (attempt, specs)
        return plan
    raise AutoPathError(f"{err} (and in its {WORLD_TRIES - 1} replacement worlds)")


# ---------------------------------------------------------------------- episodes
@dataclass(frozen=True)
class EpisodeSpec:
    """Where episode ``index`` starts (``start`` = x, y, yaw) and the waypoints [W, 2] it visits
    (m, rad, world frame); ``world`` = (family, seed); ``crowd_seed`` seeds its pedestrians."""

    index: int
    world: tuple[str, int]
    start: np.ndarray
    waypoints: np.ndarray
    crowd_seed: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "world": {"family": self.world[0], "seed": self.world[1]},
            "start": [float(v) for v in self.start],
            "waypoints": np.asarray(self.waypoints).tolist(),
            "crowd_seed": self.crowd_seed,
        }


def _free_points(world: World, radius: float, n: int, rng: np.random.Generator) -> np.ndarray:
    x0, y0, x1, y1 = world.bounds
    p = np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)], 1)
    ok = world.in_bounds(p, margin=radius)
    ok[ok] = world.signed_distance(p[ok]) >= radius
    return p[ok]


def episode_spec(cfg: EvalSuiteConfig, index: int, world: World) -> EpisodeSpec:
    """Episode ``index``: a start pose and waypoints, each ``episode.clearance`` m clear of
    obstacles, consecutive ones ``min_distance``..``max_distance`` m apart and joined by an
    FMM route that keeps the route's margin (so no leg needs a gap only just wider than the
    robot); the start heading is the bearing to the first waypoint +- U(45 deg). BARN: its
    start and goal. For the suite's own world (:func:`build_world`) the spec is the one laid
    out when that world was chosen."""
    if cfg.world.family != "barn":
        attempt, specs = _world_plan(cfg, index // cfg.episode.episodes_per_world)
        spec = specs.get(index)
        if spec is not None and spec.world[1] == getattr(world, "seed", None):
            return spec
    return _lay_out(cfg, index, world)


def _lay_out(cfg: EvalSuiteConfig, index: int, world: World) -> EpisodeSpec:
    from autopath_data.solvers.fmm import FmmConfig, FmmSolver

    rng = episode_rng(cfg.seed, index)
    crowd_seed = int(rng.integers(0, 2**63 - 1))
    if cfg.world.family == "barn":
        key = world_key(cfg, index)
        start = np.asarray(barn.BARN_START, dtype=np.float64)
        return EpisodeSpec(index, key, start, np.asarray([barn.BARN_GOAL], float), crowd_seed)
    seed = getattr(world, "seed", None)
    w = index // cfg.episode.episodes_per_world
    key = (cfg.world.family, int(seed) if seed is not None else eval_world_seed(cfg.seed, w))
    ep = cfg.episode
    need = cfg.robot.radius + ep.clearance
    fp = Footprint("disc", radius=cfg.robot.radius)
    labels = fp.free_components(world, margin=CONNECT_MARGIN)
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    main = int(np.argmax(counts))
    if counts[main] == 0:
        raise AutoPathError(f"world {key}: no free space for the robot")
    fmm = FmmSolver(FmmConfig(margin=cfg.route.margin))

    def draw(n: int = 256) -> np.ndarray:
        for _ in range(100):
            c = _free_points(world, need, n, rng)
            c = c[fp.component_of(world, c, labels) == main]
            if len(c):
                return c
        raise AutoPathError(f"world {key}: no free point {need:g} m clear of obstacles")

    pts = [draw()[0]]
    for _ in range(PAIR_TRIES * (ep.waypoints + 1)):
        if len(pts) == ep.waypoints + 1:
            break
        c = draw(1024)
        d = np.hypot(*(c - pts[-1]).T)
        c = c[(d >= ep.min_distance) & (d <= ep.max_distance)]
        if len(c):
            # one FMM solve from the last point reaches every candidate (the disc is symmetric)
            t = fmm.optimal_cost(world, c, np.repeat(pts[-1][None], len(c), 0), fp)
            ok = np.nonzero(np.isfinite(t))[0]
            if len(ok):
                pts.append(c[ok[0]])
                continue
        pts = [draw()[0]]  # a poorly connected point: start again from a new one
    if len(pts) < ep.waypoints + 1:
        raise AutoPathError(
            f"world {key}: no waypoints {ep.min_distance}-{ep.max_distance} m apart with a "
            f"route keeping {cfg.route.margin} m; change episode.min_distance / max_distance"
        )
    p = np.asarray(pts)
    yaw = math.atan2(p[1, 1] - p[0, 1], p[1, 0] - p[0, 0]) + rng.uniform(-math.pi / 4, math.pi / 4)
    start = np.array([p[0, 0], p[0, 1], (yaw + math.pi) % (2 * math.pi) - math.pi])
    return EpisodeSpec(index, key, start, p[1:], crowd_seed)


def barn_reference_length(world_index: int) -> float:
    """The BARN challenge's reference length (m): start, its A* path, goal (as in its run.py)."""
    path = barn.barn_reference_path(world_index)
    pts = np.concatenate([[barn.BARN_START[:2]], path, [barn.BARN_GOAL]])
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


def check_held_out(cfg: EvalSuiteConfig, dataset: str) -> int:
    """The number of this suite's worlds checked against ``dataset``'s training worlds;
    AutoPathError when one of them is a training world (same family and seed). BARN worlds
    and other families are not comparable (0 checked)."""
    import autopath_data

    md = autopath_data.open_dataset(dataset).metadata
    recipe_world = (md.get("recipe") or {}).get("world") or {}
    seeds = ((md.get("provenance") or {}).get("seeds") or {}).get("worlds") or []
    if cfg.world.family == "barn" or recipe_world.get("family") != cfg.world.family:
        return 0
    n_worlds = math.ceil(cfg.episodes / cfg.episode.episodes_per_world)
    ours = {eval_world_seed(cfg.seed, w, a) for w in range(n_worlds) for a in range(WORLD_TRIES)}
    both = sorted(ours & {int(s) for s in seeds})
    if both:
        raise AutoPathError(f"evaluation world seeds {both[:3]} are training worlds of {dataset}")
    return n_worlds
