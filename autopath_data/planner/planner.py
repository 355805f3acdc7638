"""The online planner of the paper (Sec. III-E): one planning cycle from one LiDAR scan.

``Planner.plan(ranges, state, goal)``, with ``ranges`` [B] (m, the dataset's LiDAR beams in
the robot frame; inf = no return), ``state`` a :class:`RobotState` (world frame) and ``goal``
[2] the nominal local goal (world frame, m):

1. rho = |goal - robot| clipped to the dataset's [rho_min, rho_max]; K provisional goals on
   the circle of radius rho, the nominal direction first (:mod:`.goals`);
2. the K goal-aligned canonical SDFs by the dataset's own code path, with rho and the previous
   action (zeros unless the prior was trained with it);
3. one batched forward pass of the prior, ``counts[k]`` samples per goal (110 in all), decoded
   by ``PolarActionSpace`` and rotated into the robot frame (:mod:`.sampling`);
4. seeds: each path resampled evenly in arc length onto the horizon (its first
   ``min(S, v_nominal T)`` m, or the paper's t_i = T s_i / S: ``seed_timing``) and
   fitted by least squares with an order-10 Bernstein polynomial (:mod:`.bernstein`);
5. the PRIEST-like refinement against the scan's points (:mod:`.priest`);
6. selection of the feasible trajectory of least cost, or the ``on_infeasible`` fallback
   (:mod:`.select`).

Everything runs in the robot frame; :class:`PlanResult` reports world coordinates. Draws:
cycle c of a planner uses ``np.random.default_rng([config.seed, c])`` (or ``plan(seed=s)``:
``default_rng([config.seed, s])``) for the Bern-Samp noise, the CEM and the torch seed of the
prior's samples, so a seed fixes the result. Nothing is global: two planners with the same
config produce the same sequence.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numba as nb
import numpy as np
import torch

from autopath_data.canonical.lidar import Lidar
from autopath_data.cli import error_line
from autopath_data.config import check
from autopath_data.errors import ConfigError, DatasetError
from autopath_data.geometry import to_frame
from autopath_data.planner.bernstein import BernsteinBasis, resample_by_arclength
from autopath_data.planner.config import PlannerConfig, rho_range
from autopath_data.planner.goals import (
    canonical_states,
    goal_points,
    provisional_directions,
    spread_candidates,
)
from autopath_data.planner.motion import (
    MotionTracker,
    Movers,
    dynamic_cost,
    dynamic_ok,
    predicted_gap,
    social_rollout,
)
from autopath_data.planner.priest import (
    ObstacleSet,
    Priest,
    Projected,
    Visibility,
    blind_sector_points,
    initial_conditions,
)
from autopath_data.planner.sampling import (
    bern_samp_paths,
    decode_paths,
    mean_prior,
    prior_state,
    rotate,
    sample_prior,
)
from autopath_data.planner.select import (
    back_off,
    braking,
    feasible_mask,
    obstacle_tolerance,
    plan_deviation,
    point_clearance,
    retime_along,
    retrace_length,
    start_depth,
    trajectory_costs,
    unseen_points,
)


@dataclass(frozen=True)
class RobotState:
    """The robot at planning time: world pose (m, rad), forward speed ``v`` (m/s), yaw rate
    ``omega`` (rad/s) and ``a_prev``, the previous cycle's chosen latent action (a_norm [2n],
    ``PlanResult.a_latent``) or None."""

    x: float
    y: float
    yaw: float
    v: float = 0.0
    omega: float = 0.0
    a_prev: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("x", "y", "yaw", "v", "omega"):
            val = getattr(self, name)
            check(
                isinstance(val, (int, float, np.floating, np.integer))
                and not isinstance(val, bool)
                and math.isfinite(float(val)),
                f"state.{name}",
                f"must be a finite number, got {val!r}",
            )


@dataclass
class PlanResult:
    """One planning cycle's output (world frame unless stated).

    ``times`` [T] s from now; ``positions`` / ``velocities`` [T, 2] (m, m/s) of the chosen
    trajectory; ``feasible``: whether it is a feasible refined trajectory (False: the
    ``fallback`` named in ``fallback``); ``a_latent``: the chosen candidate's latent action
    (a_norm [2n], pass as the next ``RobotState.a_prev``; None without a prior); ``goals``
    [K, 2] the provisional goals; ``candidates`` [C, P, 2] the decoded paths; ``seeds`` [C, T,
    2] the Bernstein seeds; ``refined`` [C, T, 2] the last projected batch; ``timings``
    stage -> ms; ``cost`` the chosen trajectory's selection cost (nan for a fallback);
    ``clearance`` (m) its smallest centre-to-scan-point distance minus the footprint radius
    (inf with no scan point in reach); ``candidate_goal`` [C] the goal index of each candidate
    (-1: not from a goal); ``feasible_mask`` [C] over ``refined``; ``chosen`` the index into
    ``refined`` (-1: fallback); ``goal_index`` the chosen one's provisional goal (-1 if none);
    ``rho`` the circle radius (m); ``scan`` [B', 2] the scan's hit points; ``sdf`` [ny, nx]
    the nominal goal's canonical SDF (m) as the prior saw it (None without a prior);
    ``movers`` [M, 5] the tracked moving bodies (x, y, vx, vy, radius; :mod:`.motion`).
    ``fallback`` ``"evade"``: only predicted movers blocked every trajectory, and the one that
    stays farthest from them was taken (braking when that stays farther); ``"back_off"``:
    backing straight off along the robot's own trail stays farther still
    (``motion.back_off``; the velocities then point backwards). ``retimed``: the chosen
    trajectory was driven again along its own path at the nominal speed (``retime``).
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    feasible: bool
    a_latent: np.ndarray | None
    goals: np.ndarray
    candidates: np.ndarray
    seeds: np.ndarray
    refined: np.ndarray
    timings: dict[str, float]
    cost: float = float("nan")
    clearance: float = float("inf")
    method: str = "autopath"
    fallback: str | None = None
    chosen: int = -1
    goal_index: int = -1
    n_feasible: int = 0
    rho: float = 0.0
    candidate_goal: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    feasible_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    scan: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    sdf: np.ndarray | None = None
    movers: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    retimed: bool = False

    def summary(self) -> dict:
        """Plain numbers for JSON output."""
        return {
            "method": self.method,
            "feasible": bool(self.feasible),
            "fallback": self.fallback,
            "retimed": bool(self.retimed),
            "n_feasible": int(self.n_feasible),
            "candidates": int(len(self.refined)),
            "chosen": int(self.chosen),
            "goal_index": int(self.goal_index),
            "cost": None if not math.isfinite(self.cost) else float(self.cost),
            "clearance_m": None if not math.isfinite(self.clearance) else float(self.clearance),
            "rho_m": float(self.rho),
            "end": [float(v) for v in self.positions[-1]],
            "timings_ms": {k: round(float(v), 3) for k, v in self.timings.items()},
        }


@nb.njit(cache=True)
def _rigid(p, c, s, tx, ty, out):
    # out = R(yaw) p + t for points [M, 2] (c, s: cos, sin of yaw), as rotate(p, yaw) + t
    for k in range(p.shape[0]):
        x, y = p[k, 0], p[k, 1]
        out[k, 0] = (c * x - s * y) + tx
        out[k, 1] = (s * x + c * y) + ty


def _to_world(p: np.ndarray, state: RobotState) -> np.ndarray:
    """Robot-frame points [..., 2] in the world frame."""
    q = np.ascontiguousarray(p, dtype=np.float64)
    out = np.empty_like(q)
    c, s = np.cos(np.float64(state.yaw)), np.sin(np.float64(state.yaw))
    _rigid(q.reshape(-1, 2), c, s, float(state.x), float(state.y), out.reshape(-1, 2))
    return out


class Planner:
    """The planner of one config; ``prior`` is a :class:`GaussianPathPrior` (None: Bern-Samp).

    ``use_prev_action``: feed ``RobotState.a_prev`` to the prior (only for a prior trained with
    the previous action; Stage I sets it to 0, and so does the planner by default).
    ``executor``: ``f(times, pos, vel, v, omega, horizon) -> positions [T', C, 2]``, where the
    robot will be when its controller tracks each candidate (``pos`` / ``vel`` [T, C, 2], robot
    frame at planning time; ``v``, ``omega``: its speeds now); the gaps to the movers are then
    measured there instead of on the candidates (None: on the candidates; the evaluation's
    :class:`~autopath_data.evaluate.robot.PursuitRollout` is one).
    """

    def __init__(self, prior, config: PlannerConfig | None = None, device="cpu",
                 use_prev_action: bool = False, executor=None):  # fmt: skip
        cfg = config if config is not None else PlannerConfig()
        if prior is None and cfg.method != "bern-samp":
            raise ConfigError(
                "method", f"{cfg.method!r} needs a prior checkpoint; only 'bern-samp' runs without"
            )
        self.config = cfg
        self.space = cfg.canonical.action
        if prior is not None:
            n = int(prior.config.n)
            if n != self.space.n:
                raise ConfigError(
                    "canonical.action.n",
                    f"the prior has n = {n} control points, the config's action space "
                    f"{self.space.n}",
                )
            # channels-last conv weights: oneDNN's faster layout on CPU for the K SDFs (same
            # math; the conv sums are reordered, ~1e-7 relative)
            prior = prior.to(device).eval().to(memory_format=torch.channels_last)
        self.prior = prior
        self.device = device
        self.use_prev_action = bool(use_prev_action)
        self.basis = BernsteinBasis(cfg.order, cfg.points, cfg.horizon)
        self.lidar = Lidar(cfg.canonical.lidar)
        self.priest = Priest(self.basis, cfg.platform, cfg.optimizer)
        self._cycle = 0
        self._root = int(cfg.seed)
        self._last: np.ndarray | None = None  # last chosen world positions (keep_last)
        self._prev: tuple[np.ndarray, float] | None = None  # last plan (world), its stamp
        self._trail: list[tuple[float, float, float]] = []  # (stamp, x, y): back_off's ground
        self.motion = MotionTracker(cfg.motion)
        self.executor = executor
        self.static_map = np.zeros((0, 2))  # world frame outline points (set_static_map)

    @classmethod
    def from_checkpoint(cls, path, config: PlannerConfig | None = None, device="cpu",
                        executor=None) -> Planner:  # fmt: skip
        """A planner over an ``autopath-train`` checkpoint (DatasetError names a bad file)."""
        from autopath_data.train.stage1 import load_checkpoint, model_from_checkpoint

        try:
            ck = load_checkpoint(path, map_location=device)
        except DatasetError as e:  # torch's unpickling message spans lines: keep the first
            raise DatasetError(error_line(e)) from None
        try:
            model = model_from_checkpoint(ck, device)
        except (KeyError, RuntimeError, TypeError) as e:
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise DatasetError(f"{path}: checkpoint does not hold a path prior ({msg})") from None
        use_prev = bool((ck.get("config") or {}).get("use_prev_action", False))
        return cls(model, config, device, use_prev_action=use_prev, executor=executor)

    def set_static_map(self, points: np.ndarray | None) -> None:
        """The static obstacles' outline points [K, 2] (world frame, m; about 0.1 m apart, as
        :func:`autopath_data.evaluate.crowd.outline_points` samples a World): the map the global
        route is planned on. Only ``motion.prediction = "social_force"`` uses it, for the
        movers' obstacle force (a scan hides the wall behind each pedestrian, and with the
        scan's points that prediction is worse than constant velocity, docs/planner.md). None
        or empty: no obstacle force. Kept over :meth:`reset`."""
        p = np.zeros((0, 2)) if points is None else np.asarray(points, dtype=np.float64)
        p = p.reshape(-1, 2)
        if not np.isfinite(p).all():
            raise ConfigError("static_map", "points must be finite")
        self.static_map = p

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode: forget the cycle counter and the last plan; ``seed`` (if given)
        replaces ``config.seed`` as the root of the draws."""
        self._cycle = 0
        self._last = None
        self._prev = None
        self._trail = []
        self.motion.reset()
        if seed is not None:
            self._root = int(seed)

    def _back_off(self, state, times, movers, scan, tol, reach):
        """(positions, velocities [T, 2], smallest predicted gap to the movers) of backing
        straight off along the trail (robot frame), or None when there is no room."""
        cfg = self.config
        motion, plat = cfg.motion, cfg.platform
        trail = _from_world(np.array([e[1:] for e in self._trail]), state)
        length = retrace_length(trail, motion.back_off * cfg.horizon, motion.back_off_tolerance)
        if length <= 0:
            return None
        pos, vel = back_off(times, float(state.v), plat.a_max, motion.back_off, length)
        if len(scan):  # what the scan sees beside it (the trail covers the blind sector)
            seen = ObstacleSet(scan, plat.inflation, 0.0, cfg.optimizer.obstacle_range)
            m, _ = point_clearance(pos[:, None], seen, reach)
            if not np.all(m[1:] >= 1.0 - tol / min(plat.inflation)):
                return None
        gap = predicted_gap(pos[:, None], times, movers, max(plat.semi_axes), motion.horizon)
        return pos, vel, float(gap[1:].min())

    # ------------------------------------------------------------------------ plan
    def plan(self, ranges: np.ndarray, state: RobotState, goal: np.ndarray,
             seed: int | None = None, t: float | None = None) -> PlanResult:  # fmt: skip
        """One planning cycle (see the module docstring); ``t`` (s): the scan's time stamp for
        the moving-obstacle tracks (default: cycles x ``motion.period``)."""
        t_start = time.perf_counter()
        cfg = self.config
        timings: dict[str, float] = {}
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        if r.shape[0] != self.lidar.beams:
            raise ConfigError("ranges", f"expected {self.lidar.beams} beams, got {r.shape[0]}")
        g = np.asarray(goal, dtype=np.float64).reshape(-1)
        if g.shape != (2,) or not np.isfinite(g).all():
            raise ConfigError("goal", f"must be 2 finite world coordinates, got {goal!r}")
        if seed is None:
            rng = np.random.default_rng([self._root, self._cycle])
        else:
            rng = np.random.default_rng([self._root, int(seed)])
        stamp = self._cycle * cfg.motion.period if t is None else float(t)
        self._cycle += 1
        if cfg.motion.back_off > 0:
            keep = stamp - cfg.motion.back_off_memory
            self._trail = [e for e in self._trail if e[0] >= keep]
            self._trail.append((stamp, float(state.x), float(state.y)))
        last_plan, shift = None, 0.0  # the last plan (robot frame), for the consistency term
        if self._prev is not None and cfg.cost.consistency > 0:
            shift = stamp - self._prev[1]
            if 0.0 < shift < cfg.horizon:
                last_plan = _from_world(self._prev[0], state)
        torch_seed = int(rng.integers(0, 2**62))
        # ---- frames and goals
        pts = self.lidar.points(r[None])[0].astype(np.float64)  # [B, 2] robot frame, NaN
        movers = Movers.empty()
        if cfg.motion.enabled:
            t_m = time.perf_counter()
            movers = self.motion.update(pts, (state.x, state.y, state.yaw), stamp)
            if cfg.motion.prediction == "social_force" and len(movers):
                walls = _from_world(self.static_map, state)  # the map's, not the scan's
                look = max(cfg.motion.horizon, cfg.motion.cost_horizon)
                movers = social_rollout(movers, walls, np.array([float(state.v), 0.0]), look,
                                        cfg.motion.social)  # fmt: skip
            timings["motion"] = 1e3 * (time.perf_counter() - t_m)
        c, s = math.cos(state.yaw), math.sin(state.yaw)
        rel = g - np.array([state.x, state.y])
        g_r = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])
        rho_lo, rho_hi = rho_range(cfg)
        rho = float(np.clip(math.hypot(*g_r), rho_lo, rho_hi))
        psi_nom = math.atan2(g_r[1], g_r[0])
        k = cfg.effective_goals
        psi = provisional_directions(psi_nom, k)
        n_cand = cfg.effective_candidates
        counts = spread_candidates(n_cand, k)
        t0 = time.perf_counter()
        timings["goals"] = 1e3 * (t0 - t_start) - timings.get("motion", 0.0)
        # ---- candidates
        a_norm = None
        sdf = None
        if cfg.method == "bern-samp":
            paths = bern_samp_paths(
                rho, psi_nom, cfg.path_points, n_cand, cfg.order, cfg.bern_samp, rng
            )
            cand_goal = np.zeros(n_cand, np.int64)
            timings["canonical"] = timings["prior"] = 0.0
            t1 = time.perf_counter()
        else:
            sdf = canonical_states(pts, psi, cfg.canonical)
            t_c = time.perf_counter()
            timings["canonical"] = 1e3 * (t_c - t0)
            prev = state.a_prev if (self.use_prev_action and state.a_prev is not None) else None
            # F_s's yaw in the robot frame is psi (goal-aligned) or 0; the goal's bearing in F_s
            # is psi minus that; "goal" action frames measure theta from that bearing.
            can = cfg.canonical
            frame = psi if can.goal_aligned else np.zeros_like(psi)
            bearing = psi - frame
            decode_yaw = frame + (
                bearing if getattr(can, "action_frame", "frame") == "goal" else 0.0
            )
            wants_dir = bool(getattr(self.prior.config, "goal_direction", False))
            st = prior_state(sdf, rho, prev, self.space.dim, self.device,
                             bearing if wants_dir else None)  # fmt: skip
            if cfg.method == "mean":
                a_norm = mean_prior(self.prior, st)
                cand_goal = np.zeros(1, np.int64)
            else:
                a_norm, cand_goal = sample_prior(self.prior, st, counts, torch_seed)
            t1 = time.perf_counter()
            timings["prior"] = 1e3 * (t1 - t_c)
            paths = decode_paths(self.space, a_norm, decode_yaw[cand_goal], cfg.path_points)
        t2 = time.perf_counter()
        timings["decode"] = 1e3 * (t2 - t1)
        # ---- seeds
        seed_reach = None  # "horizon": the paper's t_i = T s_i / S over the whole path
        if cfg.seed_timing == "nominal" and cfg.method != "mean":
            seed_reach = cfg.platform.v_nominal * cfg.horizon
        samples, lengths = resample_by_arclength(paths, cfg.points, seed_reach)
        seed_coeffs = self.basis.fit(samples)  # [C, n + 1, 2]
        seeds = self.basis.evaluate(seed_coeffs)  # [C, T, 2]
        t3 = time.perf_counter()
        timings["seeds"] = 1e3 * (t3 - t2)
        plat = cfg.platform
        opt = cfg.optimizer
        arc = opt.blind_range + max(plat.inflation) if opt.blind_range > 0 else 0.0
        blind = blind_sector_points(cfg.canonical.lidar.fov_deg, arc, max(opt.voxel, 0.02))
        static = np.isfinite(pts).all(1)
        if movers.beams.size and not cfg.motion.keep_hits:  # movers only as predicted discs
            static &= ~movers.beams
        obs_pts = np.concatenate([pts[static], blind])
        obstacles = ObstacleSet(obs_pts, plat.inflation, opt.voxel, opt.obstacle_range)
        lid = cfg.canonical.lidar
        vis = None
        if opt.visibility:
            vis = Visibility(r, lid.fov_deg, lid.resolution_deg, lid.range_max,
                             opt.visibility_window_deg, arc)  # fmt: skip
        tol = obstacle_tolerance(opt, start_depth(obs_pts, plat.inflation))
        full: list[ObstacleSet] = []  # every scan point, built only when a check needs them

        def unthinned() -> ObstacleSet:
            if not full:
                full.append(
                    obstacles
                    if opt.voxel <= 0
                    else ObstacleSet(obs_pts, plat.inflation, 0.0, opt.obstacle_range)
                )
            return full[0]

        t4 = time.perf_counter()
        timings["obstacles"] = 1e3 * (t4 - t3)
        times = self.basis.times
        b_eq = initial_conditions(float(state.v), float(state.omega))
        reach = max(plat.inflation) + cfg.cost.safe_distance
        motion = cfg.motion
        gap = None  # [T', C] predicted gaps to the movers (None: no mover this cycle)
        retimed = False
        static_ok = None

        def gap_of(p: np.ndarray, v: np.ndarray, horizon: float = motion.horizon) -> np.ndarray:
            if self.executor is not None:  # where the robot will be, not where the plan is
                p = self.executor(times, p, v, float(state.v), float(state.omega), horizon)
            return predicted_gap(p, times, movers, max(plat.semi_axes), horizon)

        cost_horizon = motion.cost_horizon or motion.horizon

        if cfg.method == "mean":
            pos, vel = _retime(samples[0], lengths[0], times, plat.v_nominal)
            ok = _statically_ok(pos, times, obstacles, unthinned, vis, tol, plat, opt)
            refined = pos[None]
            fmask = np.array([ok])
            origin = np.zeros(1, np.int64)
            chosen = 0 if ok else -1
            cost_val = float("nan")
            timings["optimise"] = 0.0
            t5 = time.perf_counter()
        else:

            def cost_fn(pr: Projected) -> np.ndarray:
                j = trajectory_costs(pr, g_r, rho, obstacles, plat, cfg.cost, vis)
                if len(movers) and motion.cost > 0:
                    g = gap_of(pr.pos, pr.vel, cost_horizon)
                    j = j + motion.cost * dynamic_cost(g, motion.safe_distance, motion.cost_reduce)
                if last_plan is not None:
                    dev = plan_deviation(pr.pos, times, last_plan, shift)
                    j = j + cfg.cost.consistency * dev / rho
                return j

            proj, origin = self.priest.refine(seed_coeffs, b_eq, obstacles, cost_fn, rng, vis)
            t5 = time.perf_counter()
            timings["optimise"] = 1e3 * (t5 - t4)
            fmask = feasible_mask(proj, cfg.optimizer, vis, tol)
            if fmask.any() and opt.voxel > 0:  # confirm against every scan point
                idx = np.flatnonzero(fmask)
                m, _ = point_clearance(proj.pos[1:, idx], unthinned(), max(plat.inflation), False)
                fmask[idx] = m.min(0) >= 1.0 - tol / min(plat.inflation)
            if fmask.any() and tol > opt.obstacle_tol:  # escaping: out of the margin in time
                idx = np.flatnonzero(fmask)
                fmask[idx] = _escapes(proj.pos[:, idx], times, unthinned(), plat, opt)
            static_ok = fmask.copy()
            if len(movers):  # clear of the movers' predicted discs
                gap = gap_of(proj.pos, proj.vel)
                fmask &= dynamic_ok(gap, motion.margin + motion.margin_growth * times[1 : len(gap)])
            costs = cost_fn(proj)
            refined = np.transpose(proj.pos, (1, 0, 2))  # [C, T, 2]
            if fmask.any():
                chosen = int(np.flatnonzero(fmask)[np.argmin(costs[fmask])])
                pos = refined[chosen]
                vel = proj.vel[:, chosen]
                cost_val = float(costs[chosen])
                if cfg.retime:
                    g0 = None if gap is None else gap[:, chosen]
                    timed = self._retime_chosen(pos, vel, state, unthinned(), vis, tol, g0, gap_of)
                    if timed is not None:
                        pos, vel = timed
                        retimed = True
            else:
                chosen, cost_val = -1, float("nan")
        # ---- fallback
        fallback = None
        feasible = chosen >= 0
        world_last = self._last
        if cfg.method == "mean":  # the paper's ablation executes the mean path regardless
            pass
        elif not feasible:
            fallback = cfg.on_infeasible
            if gap is not None and static_ok is not None and static_ok.any():
                # only movers block: the statically feasible trajectory that stays farthest
                # from them, unless braking stays farther (a stopped robot gets walked into)
                worst = np.where(static_ok, gap[1:].min(0), -np.inf)
                i = int(np.argmax(worst))
                if last_plan is not None:  # near-ties (within the margin): nearest the last
                    near = np.flatnonzero(worst >= worst[i] - motion.margin)
                    dev = plan_deviation(proj.pos[:, near], times, last_plan, shift)
                    i = int(near[np.argmin(dev)])
                b_pos, b_vel = braking(times, b_eq[1], plat.a_max)
                if worst[i] > float(gap_of(b_pos[:, None], b_vel[:, None])[1:].min()):
                    fallback = "evade"
                    pos, vel = refined[i], proj.vel[:, i]
                else:
                    fallback = "stop"
                    pos, vel = b_pos, b_vel
            elif fallback == "least_violating":
                i = int(np.argmin(proj.residual))
                pos, vel = refined[i], proj.vel[:, i]
            elif fallback == "keep_last" and world_last is not None:
                kept = _keep_last(world_last, state, obstacles, vis, plat, tol, times)
                if kept is None:
                    fallback = "stop"
                    pos, vel = braking(times, b_eq[1], plat.a_max)
                else:
                    pos, vel = kept
            else:
                fallback = "stop"
                pos, vel = braking(times, b_eq[1], plat.a_max)
        if motion.back_off > 0 and not feasible and cfg.method != "mean" and len(movers):
            backed = self._back_off(state, times, movers, pts[static], tol, reach)
            if backed is not None:
                now = float(gap_of(np.asarray(pos)[:, None], np.asarray(vel)[:, None])[1:].min())
                if backed[2] > now:
                    fallback = "back_off"
                    pos, vel = backed[0], backed[1]
        # ---- latent action of the choice
        a_latent = None
        if cfg.method == "mean":
            a_latent = a_norm[0].astype(np.float32)
        elif a_norm is not None and feasible:
            o = int(origin[chosen])
            if o < 0:  # a CEM draw: the prior sample whose seed is nearest
                o = int(np.argmin(((seeds - refined[chosen][None]) ** 2).sum((1, 2))))
            a_latent = a_norm[o].astype(np.float32)
        if cfg.method == "mean":
            chosen, goal_index = 0, 0
        else:
            goal_index = int(cand_goal[origin[chosen]]) if feasible and origin[chosen] >= 0 else -1
        _, dist = point_clearance(np.asarray(pos)[1:, None], obstacles, reach + 1.0)
        clearance = float(dist.min()) - plat.footprint_radius if dist.size else float("inf")
        pos_w = _to_world(np.asarray(pos), state)
        vel_w = rotate(np.asarray(vel), state.yaw)
        self._last = pos_w
        # a braking fallback is no plan to stay consistent with (it would favour standing)
        self._prev = (pos_w, stamp) if feasible or fallback == "evade" else None
        t6 = time.perf_counter()
        timings["select"] = 1e3 * (t6 - t5)
        timings["total"] = 1e3 * (t6 - t_start)
        finite = np.isfinite(pts).all(1)
        return PlanResult(
            times=times.copy(),
            positions=pos_w,
            velocities=vel_w,
            feasible=feasible,
            a_latent=a_latent,
            goals=_to_world(goal_points(psi, rho), state),
            candidates=_to_world(paths, state),
            seeds=_to_world(seeds, state),
            refined=_to_world(refined, state),
            timings=timings,
            cost=cost_val,
            clearance=clearance,
            method=cfg.method,
            fallback=fallback,
            chosen=chosen,
            goal_index=goal_index,
            n_feasible=int(fmask.sum()),
            rho=rho,
            candidate_goal=np.asarray(cand_goal, np.int64),
            feasible_mask=fmask,
            scan=_to_world(pts[finite], state),
            sdf=None if sdf is None else sdf[0],
            movers=Movers(
                _to_world(movers.centres, state), rotate(movers.velocities, state.yaw), movers.radii
            ).table(),
            retimed=retimed,
        )

    def _retime_chosen(self, pos, vel, state, full, vis, tol, gap0, gap_of):
        """The chosen trajectory ``pos`` / ``vel`` [T, 2] (robot frame) driven along its own
        path at ``v_nominal`` (or its own speed where faster) as ``retime_along`` times it, when
        that is farther along on average and passes every check the chosen one passed: every
        scan point (the same tolerance, escaping included), the seen space, and the movers
        (their margin, and no nearer than the chosen one came or ``motion.safe_distance``
        where it kept farther). None otherwise."""
        cfg = self.config
        plat, opt, motion = cfg.platform, cfg.optimizer, cfg.motion
        times = self.basis.times
        want = np.clip(np.hypot(vel[:, 0], vel[:, 1]), plat.v_nominal, plat.v_max)
        timed = retime_along(pos, times, float(state.v), want, plat.a_max)
        if timed is None:
            return None
        p, v = timed

        def covered(q):
            return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(q, axis=0).T))])

        if covered(p).mean() <= covered(pos).mean() + 1e-3:
            return None
        if not _statically_ok(p, times, full, lambda: full, vis, tol, plat, opt):
            return None
        if gap0 is not None:
            g = gap_of(p[:, None], v[:, None])
            margin = motion.margin + motion.margin_growth * times[1 : len(g)]
            if not dynamic_ok(g, margin)[0]:
                return None
            if g[1:, 0].min() < min(float(gap0[1:].min()), motion.safe_distance) - 1e-9:
                return None
        return p, v


def _from_world(p: np.ndarray, state: RobotState) -> np.ndarray:
    """World points [..., 2] in the robot frame of ``state`` (the inverse of _to_world)."""
    return to_frame(np.asarray(p) - [state.x, state.y], np.float64(state.yaw))


def _retime(path: np.ndarray, length: float, times: np.ndarray, speed: float):
    """(positions [T, 2], velocities [T, 2]) of moving along ``path`` [M, 2] (evenly spaced in
    arc length, total ``length`` m) at ``speed`` m/s from its start, stopping at its end."""
    m = len(path)
    s_pts = np.linspace(0.0, length, m)
    s = np.minimum(speed * times, length)
    pos = np.stack([np.interp(s, s_pts, path[:, 0]), np.interp(s, s_pts, path[:, 1])], -1)
    tang = np.gradient(path, s_pts if length > 0 else np.arange(m), axis=0)
    nrm = np.maximum(np.hypot(tang[:, 0], tang[:, 1]), 1e-12)
    unit = tang / nrm[:, None]
    u = np.stack([np.interp(s, s_pts, unit[:, 0]), np.interp(s, s_pts, unit[:, 1])], -1)
    moving = (speed * times < length)[:, None]
    return pos, np.where(moving, speed * u, 0.0)


def _statically_ok(pos, times, obstacles, unthinned, vis, tol, plat, opt) -> bool:
    """Whether one trajectory ``pos`` [T, 2] (robot frame) keeps every point after the first
    within ``tol`` of the inflated scan points of ``obstacles``, escapes in time when ``tol``
    is the start's own depth (against ``unthinned()``, every scan point), and stays where the
    scan sees."""
    m, _ = point_clearance(pos[1:, None], obstacles, max(plat.inflation), False)
    if np.any(m < 1.0 - tol / min(plat.inflation)):
        return False
    if tol > opt.obstacle_tol and not _escapes(pos[:, None], times, unthinned(), plat, opt)[0]:
        return False
    return not unseen_points(pos[:, None], vis).any()


def _escapes(pos: np.ndarray, times: np.ndarray, full, plat, opt) -> np.ndarray:
    """bool [C]: trajectories [T, C, 2] whose points from ``opt.escape_time`` on are within the
    normal ``obstacle_tol`` of every inflated scan point (an escape has to get out)."""
    k = min(int(np.searchsorted(times, times[0] + opt.escape_time - 1e-9)), len(times) - 1)
    m, _ = point_clearance(pos[k:], full, max(plat.inflation), False)
    return m.min(0) >= 1.0 - opt.obstacle_tol / min(plat.inflation)


def _keep_last(last_w: np.ndarray, state: RobotState, obstacles, vis, plat, tol, times):
    """The last plan from its point nearest the robot on, padded with its end, robot frame;
    None when it now violates an inflated scan point or runs where the scan does not see."""
    p = _from_world(last_w, state)
    i = int(np.argmin(np.hypot(p[:, 0], p[:, 1])))
    rest = np.concatenate([p[i:], np.repeat(p[-1:], i, 0)])
    m, _ = point_clearance(rest[1:, None], obstacles, max(plat.inflation))
    if np.any(m < 1.0 - tol / min(plat.inflation)):
        return None
    if unseen_points(rest[:, None], vis).any():
        return None
    dt = times[1] - times[0]
    vel = np.gradient(rest, dt, axis=0)
    if i > 0:
        vel[-i:] = 0.0  # the padding stands still
    return rest, vel
