"""Stage II interaction contexts and one-step execution (paper Sec. III-D2).

Protocol. Worlds are a recipe's own training worlds (``recipe.world``'s family and params;
world w's seed as the generator derives it from ``run.seed``, or ``seed_offset + w``); the
training contexts use worlds ``[world_offset, world_offset + worlds)`` and the held-out
contexts of the learning curve the next ``eval_worlds`` indices (never the closed-loop
evaluation's held-out seeds, which come from another seed stream; see docs/training.md). In
each world, ``routes_per_world`` global reference routes: start / goal queries of the
recipe's query sampler between ``min_route_length`` and ``max_route_length`` m apart,
connected by the package's FMM solver on the static map (``starts_per_goal`` routes share one
solve), resampled every ``route_spacing`` m.

A route is walked from its fixed start: the robot sits on the route at arc length
``s_k = k * advance``, its yaw the route tangent (``CanonicalConfig.heading_delta``) drawn
through the recipe's heading model (``canonical.pairs.sample_headings``: the same mix of
tangent and uniform headings as the Stage I data; ``heading = "tangent"``: the tangent
itself); the nominal local goal is the route point ``lookahead`` further on (the route's end
when nearer), ``lookahead`` drawn once per route visit in [``lookahead_min``,
``lookahead_max``] (default: the recipe's [rho_min, rho_max]) so that rho stays constant as at
deployment; the walk ends when less than rho_min of the route remains, and the cursor is reset
to the fixed start of the next route. The previous action of a context is the action of the
previous trial of the same walk (none, i.e. zeros, at the start).

The canonical state is built by the dataset's own code: the LiDAR scan from the pose
(``canonical.lidar.Lidar.scan`` with the window), the goal-aligned SDF
(``canonical.sdf.canonical_sdf``, or ``map_sdf`` for ``mode = "map"``), quantised by the
recipe's SDF codec and decoded as the loader does, rho, the previous action.

Execution (the default, ``execution = "decoded"`` in Stage II): the decoded path tau = D(a)
placed in the world at the pose and the frame's yaw, swept once by the footprint with the
package's exact fcl check (``canonical.pairs.actions_free``: the bounds test and the
``PathValidator`` sweep of the spline's polyline with the footprint grown by the
spline-to-chord bound). Success: that sweep is free and tau's end lies within ``goal_tol`` of
the local goal in F_s. D_t (u_safe): the map's SDF at the q_i (``World.interpolate_sdf``,
with space outside the bounds an obstacle as in ``map_sdf``) minus the inflation (the
footprint's circumscribed radius), or, with ``safe_sdf = "state"``, the state's SDF
bilinearly sampled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Literal

import numpy as np

from autopath_data.config import check, check_range, check_settings, setting
from autopath_data.errors import WorldError
from autopath_data.geometry import arclength, resample_by_spacing, to_frame, wrap_angle

# SeedSequence spawn keys of the independent streams (one per use, all from ContextConfig.seed)
_ROUTES, _ORDER, _LOOK, _TRAIN, _EVAL, _EVAL_LOOK = 11, 12, 13, 14, 15, 16


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(int(k) for k in key)))


@dataclass(frozen=True)
class ContextConfig:
    """Where Stage II's contexts come from (see the module docstring). Lengths in m."""

    worlds: int = setting(32, ge=1, le=10**5)
    world_offset: int = setting(0, ge=0, le=10**9)
    eval_worlds: int = setting(4, ge=0, le=10**4)
    routes_per_world: int = setting(8, ge=1, le=10**4)
    eval_routes_per_world: int = setting(4, ge=1, le=10**4)
    starts_per_goal: int = setting(4, ge=1, le=10**4)
    min_route_length: float = setting(4.0, gt=0, le=10**4, unit="m")
    max_route_length: float = 12.0  # in (min_route_length, 10_000] m
    route_spacing: float = setting(0.05, ge=1e-3, le=10, unit="m")
    advance: float = setting(0.25, ge=1e-3, le=100, unit="m")
    lookahead_min: float | None = setting(None, gt=0, le=100, unit="m")
    lookahead_max: float | None = setting(None, gt=0, le=100, unit="m")
    heading: Literal["recipe", "tangent"] = setting("recipe", choices=("recipe", "tangent"))
    seed: int = setting(0, ge=0, lt=2**63)

    def __post_init__(self) -> None:
        check_settings(self)
        lo = self.min_route_length
        check_range(self.max_route_length, "max_route_length", lo, 10**4, lo_open=True, unit="m")
        if self.lookahead_min is not None and self.lookahead_max is not None:
            check(
                self.lookahead_max >= self.lookahead_min,
                "lookahead_max",
                f"must be >= lookahead_min ({self.lookahead_min}), got {self.lookahead_max}",
            )


@dataclass
class Route:
    """A global reference route: FMM path ``points`` [M, 2] (world, m), arc length ``s`` [M]."""

    world: int  # index into ContextSource.worlds
    points: np.ndarray
    s: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, t: np.ndarray) -> np.ndarray:
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.length)
        return np.stack([np.interp(t, self.s, self.points[:, 0]),
                         np.interp(t, self.s, self.points[:, 1])], -1)  # fmt: skip


@dataclass
class Contexts:
    """A batch of B canonical states and where they were taken (numpy, world frame unless
    said): ``sdf`` [B, ny, nx] float32 (m, F_s, decoded codec values), ``rho`` [B] (m),
    ``prev_action`` [B, 2n] (a_norm, the state's), ``last_action`` [B, 2n] (the walk's previous
    action, which u_temp compares with; the state's unless it is zeroed), ``has_prev`` [B]
    (the walk has a previous trial), ``pose`` [B, 3] (x, y, yaw of the
    LiDAR), ``frame_yaw`` [B] (F_s's yaw, rad), ``goal`` [B, 2], ``goal_s`` [B, 2] (the local
    goal in F_s, (rho, 0) when goal-aligned), ``world`` [B], ``route`` [B], ``step`` [B]."""

    sdf: np.ndarray
    rho: np.ndarray
    prev_action: np.ndarray
    last_action: np.ndarray
    has_prev: np.ndarray
    pose: np.ndarray
    frame_yaw: np.ndarray
    goal: np.ndarray
    goal_s: np.ndarray
    world: np.ndarray
    route: np.ndarray
    step: np.ndarray

    def __len__(self) -> int:
        return len(self.rho)

    def take(self, idx) -> Contexts:
        """The contexts at ``idx`` (an index array; repeats allowed)."""
        return Contexts(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    def state(self, device="cpu") -> dict:
        """The model's state dict (torch tensors): sdf [B, 1, ny, nx], rho [B], prev_action."""
        import torch

        gd = self.goal_s / np.maximum(np.linalg.norm(self.goal_s, axis=-1, keepdims=True), 1e-12)
        return {
            "sdf": torch.from_numpy(np.ascontiguousarray(self.sdf, np.float32))
            .unsqueeze(1)
            .to(device),
            "rho": torch.from_numpy(self.rho.astype(np.float32)).to(device),
            "prev_action": torch.from_numpy(self.prev_action.astype(np.float32)).to(device),
            # the goal's bearing (cos, sin) in F_s: (1, 0) when goal-aligned; read only by a
            # prior with PriorConfig.goal_direction (the robot-frame ablation)
            "goal_direction": torch.from_numpy(gd.astype(np.float32)).to(device),
        }


@dataclass
class Cursors:
    """B walks along routes: the route visit counter ``visit`` [B] (the route is
    ``ContextSource.route_of(visit)``), the step ``step`` [B], the previous action
    ``prev_action`` [B, 2n] and ``has_prev`` [B]; ``next_visit``: the counter the next reset
    takes. Plain arrays: saved in checkpoints."""

    visit: np.ndarray
    step: np.ndarray
    prev_action: np.ndarray
    has_prev: np.ndarray
    next_visit: int

    def to_dict(self) -> dict:
        import torch

        return {
            "visit": torch.from_numpy(self.visit.astype(np.int64)),
            "step": torch.from_numpy(self.step.astype(np.int64)),
            "prev_action": torch.from_numpy(self.prev_action.astype(np.float32)),
            "has_prev": torch.from_numpy(self.has_prev.astype(bool)),
            "next_visit": int(self.next_visit),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Cursors:
        return cls(
            np.asarray(d["visit"], np.int64),
            np.asarray(d["step"], np.int64),
            np.asarray(d["prev_action"], np.float32),
            np.asarray(d["has_prev"], bool),
            int(d["next_visit"]),
        )


@dataclass
class Execution:
    """One-step outcome of B trials: ``success``, ``collision`` (the footprint sweep hit an
    obstacle or left the bounds), ``reached`` (end within goal_tol), and the utility
    (``utility``: :class:`autopath_data.train.utility.UtilityTerms`)."""

    success: np.ndarray
    collision: np.ndarray
    reached: np.ndarray
    utility: object

    def means(self) -> dict[str, float]:
        out = {
            "success": float(np.mean(self.success)),
            "collision": float(np.mean(self.collision)),
            "reached": float(np.mean(self.reached)),
        }
        return out | self.utility.means()


@dataclass
class _World:
    world: object
    validator: object
    index: int  # the recipe's world index


@dataclass
class ContextSource:
    """The worlds, routes, LiDAR and validators of one split (``"train"`` or ``"eval"``)."""

    recipe: object
    config: ContextConfig
    split: str
    worlds: list = field(default_factory=list)
    routes: list = field(default_factory=list)
    lidar: object = None
    steps: np.ndarray | None = None  # contexts per route

    @classmethod
    def build(cls, recipe, config: ContextConfig, split: str = "train") -> ContextSource:
        """Make the split's worlds and routes (deterministic for the config's seed)."""
        from autopath_data.canonical.lidar import Lidar

        check(split in ("train", "eval"), "split", f"must be 'train' or 'eval', got {split!r}")
        src = cls(recipe, config, split)
        src.lidar = Lidar(recipe.canonical.lidar)
        if split == "train":
            first, count, per = config.world_offset, config.worlds, config.routes_per_world
        else:
            first = config.world_offset + config.worlds
            count, per = config.eval_worlds, config.eval_routes_per_world
        for w in range(first, first + count):
            src._add_world(w, per)
        if not src.routes:
            raise WorldError(
                f"stage2 {split} contexts: no route of {config.min_route_length}.."
                f"{config.max_route_length} m in {count} worlds of the recipe"
            )
        src.steps = np.array(
            [int(math.floor((r.length - recipe.canonical.rho_min) / config.advance)) + 1
             for r in src.routes], np.int64)  # fmt: skip
        return src

    # -- worlds and routes ---------------------------------------------------------------
    def world_seed(self, w: int) -> int:
        from autopath_data.pipeline.plan import world_seed

        ws = self.recipe.world
        return ws.seed_offset + w if ws.seeds == "index" else world_seed(self.recipe.run.seed, w)

    def _add_world(self, w: int, n_routes: int) -> None:
        from autopath_data.queries import sample_goals_and_starts
        from autopath_data.solvers.fmm import FmmSolver
        from autopath_data.worlds.collision import PathValidator
        from autopath_data.worlds.families import make_world

        r, cfg = self.recipe, self.config
        ws = r.world
        world = make_world(ws.family, ws.params, self.world_seed(w), ws.resolution)
        fp = r.footprint
        q = replace(
            r.queries,
            min_distance=cfg.min_route_length,
            max_distance=max(cfg.max_route_length, cfg.min_route_length + 1e-6),
        )
        rng = _rng(cfg.seed, _ROUTES, w)
        spg = min(cfg.starts_per_goal, n_routes)
        goals_n = math.ceil(n_routes / spg)
        try:
            labels = fp.free_components(world, margin=q.component_margin)
            starts, goals = sample_goals_and_starts(world, fp, goals_n, spg, rng, q, labels)
        except WorldError:
            return  # a world without such queries gives no route (counted by the caller)
        batch = FmmSolver(r.solver.config("fmm")).plan(world, starts, goals, fp)
        k = len(self.worlds)
        added = 0
        for i in np.nonzero(batch.ok)[0]:
            if added >= n_routes:
                break
            pts = resample_by_spacing(np.asarray(batch.paths[i]), cfg.route_spacing)
            s = arclength(pts)
            if s[-1] < max(r.canonical.rho_min, 1e-3):
                continue
            self.routes.append(Route(k, pts, s))
            added += 1
        validator = PathValidator(world, fp, clearance=False)
        self.worlds.append(_World(world, validator, w))

    @property
    def lookahead_range(self) -> tuple[float, float]:
        c = self.recipe.canonical
        lo = self.config.lookahead_min if self.config.lookahead_min is not None else c.rho_min
        hi = self.config.lookahead_max if self.config.lookahead_max is not None else c.rho_max
        return float(lo), float(max(hi, lo))

    # -- route visits --------------------------------------------------------------------
    def route_of(self, visit) -> np.ndarray:
        """Route index of route visits [B]: the routes in a seeded order, reshuffled each
        pass (pure function of the visit counter, so resuming needs only the counter)."""
        visit = np.asarray(visit, np.int64).reshape(-1)
        n = len(self.routes)
        out = np.empty(len(visit), np.int64)
        for e in np.unique(visit // n):
            sel = visit // n == e
            perm = _rng(self.config.seed, _ORDER, int(e)).permutation(n)
            out[sel] = perm[visit[sel] % n]
        return out

    def lookahead_of(self, visit) -> np.ndarray:
        """The nominal lookahead (m) of route visits [B] (one draw per visit)."""
        lo, hi = self.lookahead_range
        stream = _LOOK if self.split == "train" else _EVAL_LOOK
        return np.array([_rng(self.config.seed, stream, int(v)).uniform(lo, hi) for v in
                         np.asarray(visit).reshape(-1)])  # fmt: skip

    def cursors(self, count: int, action_dim: int) -> Cursors:
        """``count`` fresh walks, visits 0 .. count-1."""
        return Cursors(
            np.arange(count, dtype=np.int64),
            np.zeros(count, np.int64),
            np.zeros((count, action_dim), np.float32),
            np.zeros(count, bool),
            count,
        )

    def advance(self, cur: Cursors, actions: np.ndarray) -> Cursors:
        """After a trial: step on, the trial's action becomes the previous one; a finished
        walk restarts at the fixed start of the next route visit."""
        step = cur.step + 1
        prev = np.asarray(actions, np.float32).copy()
        has = np.ones(len(step), bool)
        visit = cur.visit.copy()
        nxt = cur.next_visit
        done = step >= self.steps[self.route_of(visit)]
        for i in np.nonzero(done)[0]:
            visit[i], step[i] = nxt, 0
            prev[i] = 0.0
            has[i] = False
            nxt += 1
        return Cursors(visit, step, prev, has, nxt)

    # -- canonical states -----------------------------------------------------------------
    def contexts(
        self,
        visits,
        steps,
        prev_action,
        has_prev,
        rng: np.random.Generator,
        last_action=None,
    ) -> Contexts:
        """The canonical states at route visits [B] and steps [B] (module docstring); draws
        from ``rng``: the headings of all B poses, then the LiDAR's noise per world."""
        from autopath_data.canonical.pairs import sample_headings
        from autopath_data.canonical.sdf import canonical_sdf, map_sdf

        cfg, can = self.config, self.recipe.canonical
        visits = np.asarray(visits, np.int64).reshape(-1)
        steps = np.asarray(steps, np.int64).reshape(-1)
        b = len(visits)
        routes = self.route_of(visits)
        look = self.lookahead_of(visits)
        pos, tang, goal = np.empty((b, 2)), np.empty((b, 2)), np.empty((b, 2))
        world = np.empty(b, np.int64)
        hd = can.heading_delta
        for i, (ri, k) in enumerate(zip(routes, steps, strict=True)):
            r = self.routes[ri]
            s = k * cfg.advance
            p = r.at(np.array([s, s - hd, s + hd, s + look[i]]))
            pos[i], tang[i], goal[i] = p[0], p[2] - p[1], p[3]
            world[i] = r.world
        tangent = np.arctan2(tang[:, 1], tang[:, 0])
        yaw = sample_headings(tangent, rng, can) if cfg.heading == "recipe" else tangent
        rel = goal - pos
        rho = np.hypot(rel[:, 0], rel[:, 1])
        bearing = np.arctan2(rel[:, 1], rel[:, 0])
        psi = wrap_angle(bearing - yaw)
        frame_yaw = wrap_angle(bearing if can.goal_aligned else yaw)
        poses = np.stack([pos[:, 0], pos[:, 1], yaw], -1)
        ny, nx = can.grid
        sdf = np.empty((b, ny, nx), np.float32)
        for k in np.unique(world):
            sel = np.nonzero(world == k)[0]
            w = self.worlds[k].world
            if can.mode == "lidar":
                ranges = self.lidar.scan(w, poses[sel], rng, window=can.window,
                                         window_yaw=frame_yaw[sel])  # fmt: skip
                d = canonical_sdf(self.lidar.points(ranges), psi[sel], can)
            else:
                d = map_sdf(w, poses[sel], psi[sel], can)
            sdf[sel] = can.codec.decode(can.codec.encode(d))  # the stored and loaded values
        return Contexts(
            sdf=sdf,
            rho=rho,
            prev_action=np.asarray(prev_action, np.float32).reshape(b, -1),
            last_action=np.asarray(
                prev_action if last_action is None else last_action, np.float32
            ).reshape(b, -1),  # fmt: skip
            has_prev=np.asarray(has_prev, bool).reshape(b),
            pose=poses,
            frame_yaw=frame_yaw,
            goal=goal,
            goal_s=to_frame(rel[:, None, :], frame_yaw)[:, 0],
            world=world,
            route=routes,
            step=steps,
        )

    # -- execution ------------------------------------------------------------------------
    def execute(self, ctx: Contexts, actions: np.ndarray, ucfg) -> Execution:
        """Execute B actions (a_norm [B, 2n]) once in their contexts and score them with U."""
        from autopath_data.canonical.pairs import actions_free
        from autopath_data.canonical.sdf import bounds_sdf
        from autopath_data.train.utility import polyline_length, resample_by_spacing, score

        can = self.recipe.canonical
        space = can.action
        a = np.asarray(actions, dtype=np.float64).reshape(len(ctx), space.dim)
        shape = space.path(a, ucfg.shape_points)
        dense = space.path(a, ucfg.length_points)
        length = polyline_length(dense)
        goal_error = np.linalg.norm(shape[:, -1] - ctx.goal_s, axis=-1)
        inflation = (
            ucfg.inflation
            if ucfg.inflation is not None
            else self.recipe.footprint.circumscribed_radius
        )
        free = np.zeros(len(ctx), bool)
        spacing = self.recipe.solver.validation.resample
        res = np.array([self.worlds[k].world.resolution for k in ctx.world])
        # q_i: one spacing per world resolution (all equal within a recipe)
        q, mask = resample_by_spacing(dense, ucfg.safe_spacing * float(res.min()))
        dist = np.empty(q.shape[:2])
        for k in np.unique(ctx.world):
            sel = np.nonzero(ctx.world == k)[0]
            wk = self.worlds[k]
            free[sel] = actions_free(wk.validator, space, a[sel], ctx.pose[sel, :2],
                                     ctx.frame_yaw[sel], spacing)  # fmt: skip
            if ucfg.safe_sdf == "map":
                qw = ctx.pose[sel, None, :2] + _rotate(q[sel], ctx.frame_yaw[sel])
                qw = qw.reshape(-1, 2)
                d = np.minimum(wk.world.interpolate_sdf(qw), bounds_sdf(wk.world.bounds, qw))
                dist[sel] = d.reshape(len(sel), -1)
        if ucfg.safe_sdf == "state":
            dist = _sample_grid(ctx.sdf, q, can)
        reached = goal_error <= ucfg.goal_tol
        success = free & reached
        terms = score(
            ucfg,
            success=success,
            shape_points=shape,
            length=length,
            rho=ctx.rho,
            distance=dist - inflation,
            distance_mask=mask,
            action=a,
            prev_action=ctx.last_action,
            has_prev=ctx.has_prev,
            goal_error=goal_error,
        )
        terms.stats["turn_deg_per_m"] = _turning_per_metre(dense)  # the paper's Turn (deg/m)
        return Execution(success, ~free, reached, terms)


def _turning_per_metre(paths: np.ndarray) -> np.ndarray:
    """Accumulated absolute heading change over length [B] (deg/m) of polylines [B, M, 2]
    (``geometry.turning_per_metre``, batched)."""
    d = np.diff(paths, axis=1)
    h = np.arctan2(d[..., 1], d[..., 0])
    dh = np.abs(wrap_angle(np.diff(h, axis=1)))
    length = np.linalg.norm(d, axis=-1).sum(-1)
    return np.degrees(dh.sum(-1)) / np.maximum(length, 1e-9)


def _rotate(v: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """R(yaw) v for v [B, K, 2] and yaw [B] (F_s vectors to world vectors)."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def _sample_grid(sdf: np.ndarray, q: np.ndarray, can) -> np.ndarray:
    """Bilinear values [B, K] of canonical SDFs [B, ny, nx] (cell-centre convention) at F_s
    points q [B, K, 2]; clamped to the border outside the window."""
    x0, y0 = can.window[0], can.window[1]
    ny, nx = can.grid
    h = can.cell
    fx = np.clip((q[..., 0] - x0) / h - 0.5, 0, nx - 1)
    fy = np.clip((q[..., 1] - y0) / h - 0.5, 0, ny - 1)
    i0 = np.minimum(np.floor(fx).astype(np.int64), nx - 2)
    j0 = np.minimum(np.floor(fy).astype(np.int64), ny - 2)
    tx, ty = fx - i0, fy - j0
    rows = np.arange(len(sdf))[:, None]
    g = sdf.astype(np.float64)
    v00, v10 = g[rows, j0, i0], g[rows, j0, i0 + 1]
    v01, v11 = g[rows, j0 + 1, i0], g[rows, j0 + 1, i0 + 1]
    return v00 * (1 - tx) * (1 - ty) + v10 * tx * (1 - ty) + v01 * (1 - tx) * ty + v11 * tx * ty


__all__ = ["ContextConfig", "ContextSource", "Contexts", "Cursors", "Execution", "Route"]
