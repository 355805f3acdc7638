"""Navigation methods compared in closed loop, behind one :class:`Policy` protocol.

- :class:`DwaPolicy`: the Dynamic Window Approach (Fox et al. 1997), the BARN challenge's
  classical baseline, on the LiDAR scan (pedestrians are obstacle points) towards the
  nominal local goal on the global route.
- :class:`OraclePolicy`: pure pursuit along the global FMM route with full map knowledge,
  braking for pedestrians it knows about: an upper bound, not a competitor.
- :class:`PlannerPolicy`: the online planner (``autopath_data.planner``, methods autopath,
  mean, ng-only, bern-samp; stage2 = autopath with a Stage II checkpoint) given the scan, the
  robot state and the nominal local goal every cycle; the robot tracks the chosen
  trajectory with :class:`~autopath_data.evaluate.robot.PurePursuit` (speed read off the
  trajectory one period ahead). The planner is imported lazily: without it only the
  classical methods run.

Every policy sees an :class:`Observation` at each 10 Hz cycle and returns a
:class:`Command` (v m/s, omega rad/s, before the robot's limits are applied).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy.spatial import cKDTree

from autopath_data.errors import AutoPathError, ConfigError
from autopath_data.evaluate.config import EvalSuiteConfig, RobotConfig
from autopath_data.evaluate.crowd import outline_points
from autopath_data.evaluate.robot import (
    PurePursuit,
    PursuitRollout,
    RobotState,
    Unicycle,
    braking_arc,
    integrate,
    point_along,
)
from autopath_data.evaluate.route import Route
from autopath_data.evaluate.sensor import CrowdLidar
from autopath_data.geometry import wrap_angle
from autopath_data.worlds.world import World

CURVATURE_CHORD = 0.2  # m: the oracle measures the route's curvature over chords this long
SURFACE_SAMPLING = 1e-4  # m: the shield's slack on "no closer than now"


@dataclass
class Observation:
    """What a policy gets at one cycle (world frame, m, s, rad).

    ``ranges`` [B] float32: the LiDAR scan (robot frame, ``inf`` = no return);
    ``local_goal`` [2]: the nominal local goal on ``route``; ``goal`` [2]: the current
    waypoint. ``pedestrians`` [P, 2] / ``ped_velocities`` [P, 2] and ``ped_radius``: ground
    truth, for methods with full knowledge (the oracle) only.
    """

    t: float
    state: RobotState
    ranges: np.ndarray
    local_goal: np.ndarray
    goal: np.ndarray
    route: Route
    pedestrians: np.ndarray
    ped_velocities: np.ndarray
    ped_radius: float


@dataclass
class Command:
    """A velocity command and what the policy planned (for pictures): ``plan`` [T, 2] world
    positions or None; ``info``: numbers per cycle (``planner_ms``, ``feasible``, stage ms)."""

    v: float
    omega: float
    plan: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)


class Policy(Protocol):
    """A closed-loop navigation method."""

    name: str

    def reset(self, world: World, seed: int) -> None:
        """Start an episode in ``world`` (the static map; only full-knowledge methods may use
        it); ``seed`` seeds anything random."""

    def act(self, obs: Observation) -> Command:
        """The command for this cycle."""


# --------------------------------------------------------------------------- DWA
class DwaPolicy:
    """Dynamic Window Approach (see :class:`~autopath_data.evaluate.config.DwaConfig`)."""

    name = "dwa"

    def __init__(self, cfg: EvalSuiteConfig):
        self.cfg = cfg.dwa
        self.robot = cfg.robot
        self.lidar = CrowdLidar(cfg.sensor.lidar)
        steps = max(int(round(self.cfg.horizon / self.robot.dt)), 1)
        self.ts = np.arange(1, steps + 1) * (self.cfg.horizon / steps)

    def reset(self, world: World, seed: int) -> None:
        pass

    def act(self, obs: Observation) -> Command:
        c, rb, st = self.cfg, self.robot, obs.state
        t0 = time.perf_counter()
        dv, dw = rb.acc_max * rb.dt, rb.alpha_max * rb.dt
        vs = np.linspace(max(rb.v_min, st.v - dv), min(rb.v_max, st.v + dv), c.v_samples)
        ws = np.linspace(
            max(-rb.omega_max, st.omega - dw), min(rb.omega_max, st.omega + dw), c.omega_samples
        )
        ws = np.unique(np.concatenate([ws, [0.0]] if ws[0] < 0 < ws[-1] else [ws]))
        V, Wg = np.meshgrid(vs, ws, indexing="ij")
        V, Wg = V.ravel(), Wg.ravel()
        # rollouts [S, T] as exact arcs
        X, Y, TH = integrate(st.x, st.y, st.yaw, V[:, None], Wg[:, None], self.ts[None, :])
        pts = self.lidar.points_world(obs.ranges, [st.x, st.y, st.yaw])
        if len(pts):
            near = np.hypot(pts[:, 0] - st.x, pts[:, 1] - st.y) <= c.max_range
            pts = pts[near]
        if len(pts):
            tree = cKDTree(pts)
            d, _ = tree.query(np.stack([X.ravel(), Y.ravel()], 1), k=1)
            clear = d.reshape(X.shape) - rb.radius
            min_clear = clear.min(1)
        else:
            min_clear = np.full(len(V), np.inf)
        if len(pts):
            now = float(np.hypot(pts[:, 0] - st.x, pts[:, 1] - st.y).min()) - rb.radius
        else:
            now = np.inf
        ok = min_clear > min(c.safety, 0.9 * now)
        moving = V > 1e-6
        ok |= ~moving  # turning on the spot never changes what the disc covers
        g = obs.route.point_at(obs.route.progress + c.lookahead)
        end = np.stack([X[:, -1], Y[:, -1]], 1)
        goal_cost = np.hypot(end[:, 0] - g[0], end[:, 1] - g[1])
        head_err = np.abs(wrap_angle(np.arctan2(g[1] - end[:, 1], g[0] - end[:, 0]) - TH[:, -1]))
        rp = obs.route.remaining()
        if len(rp) >= 2:
            rtree = cKDTree(rp)
            path_cost, _ = rtree.query(end, k=1)
        else:
            path_cost = np.zeros(len(V))
        clr = np.minimum(np.where(np.isfinite(min_clear), min_clear, c.clearance_ref), 1e9)
        clear_cost = np.maximum(c.clearance_ref - clr, 0.0) / c.clearance_ref
        speed_cost = (rb.v_max - V) / rb.v_max
        cost = (
            c.w_goal * goal_cost
            + c.w_path * path_cost
            + c.w_heading * head_err
            + c.w_clearance * clear_cost
            + c.w_speed * speed_cost
        )
        cost = np.where(ok, cost, np.inf)
        k = int(np.argmin(cost))
        if not np.isfinite(cost[k]):  # nothing admissible: stop
            v, w, k = 0.0, 0.0, -1
        else:
            v, w = float(V[k]), float(Wg[k])
        plan = np.stack([X[k], Y[k]], 1) if k >= 0 else None
        ms = (time.perf_counter() - t0) * 1e3
        return Command(v, w, plan, {"planner_ms": ms, "feasible": k >= 0})


# ------------------------------------------------------------------------ oracle
class OraclePolicy:
    """Pure pursuit on the global route with full knowledge (see ``OracleConfig``)."""

    name = "oracle"

    def __init__(self, cfg: EvalSuiteConfig):
        self.cfg = cfg.oracle
        self.robot = cfg.robot
        self.tracker = PurePursuit(cfg.tracker, cfg.robot)
        self.world: World | None = None

    def reset(self, world: World, seed: int) -> None:
        self.world = world

    def act(self, obs: Observation) -> Command:
        t0 = time.perf_counter()
        st, rb = obs.state, self.robot
        if not obs.route.reachable:
            return Command(0.0, 0.0, None, {"planner_ms": 0.0, "feasible": False})
        path = obs.route.remaining()
        speed = rb.v_max
        # slow down for the route's curvature over the next metre: v <= 0.8 omega_max / kappa
        ahead = np.stack([point_along(path, s) for s in np.arange(0.0, 1.01, CURVATURE_CHORD)])
        d = np.diff(ahead, axis=0)
        ln = np.hypot(d[:, 0], d[:, 1])
        d = d[ln > 1e-6]
        if len(d) >= 2:
            h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
            kappa = float(np.abs(np.diff(h)).max()) / CURVATURE_CHORD
            if kappa > 1e-6:
                speed = min(speed, 0.8 * rb.omega_max / kappa)
        # near obstacles (it knows the map): a shorter carrot and a lower speed
        clr = float(self.world.signed_distance(st.xy[None])[0]) - rb.radius
        near = min(max(clr / self.cfg.slow_clearance, 0.0), 1.0)
        speed *= 0.3 + 0.7 * near
        look = self.cfg.lookahead * (0.4 + 0.6 * near)
        # remaining distance: do not overshoot the waypoint
        speed = min(speed, max(math.hypot(*(obs.goal - st.xy)) * 1.5, 0.05))
        # brake for pedestrians ahead
        if len(obs.pedestrians):
            rel = obs.pedestrians - st.xy
            dist = np.hypot(rel[:, 0], rel[:, 1]) - rb.radius - obs.ped_radius
            bearing = np.abs(wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - st.yaw))
            front = bearing <= self.cfg.brake_cone
            if front.any() and self.cfg.brake_distance > 0:
                gap = float(dist[front].min())
                speed *= min(max((gap - 0.1) / self.cfg.brake_distance, 0.0), 1.0)
        v, w = self.tracker.follow(st, path, speed, lookahead=look)
        return Command(
            v, w, path[:60], {"planner_ms": (time.perf_counter() - t0) * 1e3, "feasible": True}
        )


# ----------------------------------------------------------------------- planner
class CommandShield:
    """The tracker's last check before a planner method's command is sent (see
    ``TrackerConfig.shield``): the braking arc of the limited command against the scan."""

    def __init__(self, margin: float, robot: RobotConfig, lidar: CrowdLidar):
        self.margin = margin
        self.robot = robot
        self.unicycle = Unicycle(robot)
        self.lidar = lidar

    def safe(self, state: RobotState, v: float, omega: float, ranges: np.ndarray) -> bool:
        """Whether the robot may drive (v, omega) now, seeing ``ranges``."""
        v, omega = self.unicycle.limit(state, v, omega)
        arc = braking_arc(state, v, omega, self.robot)
        if not len(arc):
            return True
        r = self.robot.radius
        pts = self.lidar.points_world(ranges, [state.x, state.y, state.yaw])
        d0 = np.hypot(pts[:, 0] - state.x, pts[:, 1] - state.y)
        near = d0 <= float(np.hypot(*(arc[-1] - state.xy))) + r + self.margin + 1e-6
        pts, d0 = pts[near], d0[near]
        if not len(pts):
            return True
        now = float(d0.min()) - r
        along = float(np.hypot(arc[:, None, 0] - pts[None, :, 0],
                               arc[:, None, 1] - pts[None, :, 1]).min()) - r  # fmt: skip
        # 0.1 mm of slack: the beams sample the surface, the nearest hit is not its nearest point
        return along > self.margin or along >= now - SURFACE_SAMPLING


def planner_available() -> bool:
    """True when ``autopath_data.planner`` (the online planner) can be imported."""
    try:
        import autopath_data.planner  # noqa: F401
    except ImportError:
        return False
    return True


def planner_config(cfg: EvalSuiteConfig):
    """The planner's ``PlannerConfig`` of a planner method's run (its profile's defaults,
    then the ``[planner]`` table's keys), checked against the robot; ConfigError names a bad
    key or value."""
    from autopath_data.planner import PlannerConfig

    overrides = dict(cfg.planner)
    overrides["method"] = cfg.planner_method
    pcfg = PlannerConfig.from_dict(overrides, field="planner")
    back = float(pcfg.motion.back_off)
    if back > 0 and cfg.robot.v_min > -back + 1e-9:
        raise ConfigError(
            "planner.motion.back_off",
            f"{back} m/s backwards needs robot.v_min <= {-back}, got {cfg.robot.v_min}",
        )
    return pcfg


def check_method(cfg: EvalSuiteConfig) -> None:
    """Raise what building the run's policy would raise about its settings (before anything
    is written); the checkpoint is not read."""
    if cfg.planner_method is not None and planner_available():
        planner_config(cfg)


class PlannerPolicy:
    """The online planner behind the Policy protocol (see the module docstring)."""

    def __init__(self, cfg: EvalSuiteConfig, ckpt: str | None = None, device: str = "cpu"):
        try:
            from autopath_data.planner import Planner
            from autopath_data.planner import RobotState as PState
        except ImportError as e:
            raise AutoPathError(
                f"method {cfg.method!r} needs the online planner (autopath_data.planner): {e}"
            ) from None
        self.name = cfg.method
        self._state_cls = PState
        pcfg = planner_config(cfg)
        executor = PursuitRollout(cfg.tracker, cfg.robot) if cfg.tracker.rollout else None
        if ckpt is None:
            if cfg.planner_method != "bern-samp":
                raise AutoPathError(f"method {cfg.method!r} needs --ckpt (a trained prior)")
            self.planner = Planner(None, pcfg, executor=executor)
        else:
            self.planner = Planner.from_checkpoint(ckpt, config=pcfg, device=device,
                                                   executor=executor)  # fmt: skip
        self.tracker = PurePursuit(cfg.tracker, cfg.robot)
        self.shield = (
            CommandShield(cfg.tracker.shield, cfg.robot, CrowdLidar(cfg.sensor.lidar))
            if cfg.tracker.shield > 0
            else None
        )
        self.a_prev = None

    def reset(self, world: World, seed: int) -> None:
        self.a_prev = None
        try:
            import torch

            torch.manual_seed(seed % 2**63)
        except ImportError:  # pragma: no cover - torch is a dependency
            pass
        reset = getattr(self.planner, "reset", None)
        if callable(reset):  # the planner's draws: from the episode's seed, cycle by cycle
            reset(seed=int(seed) % (2**63 - 1))
        if self.planner.config.motion.prediction == "social_force":
            self.planner.set_static_map(outline_points(world))  # the map the route is planned on

    def act(self, obs: Observation) -> Command:
        st = obs.state
        state = self._state_cls(st.x, st.y, st.yaw, v=st.v, omega=st.omega, a_prev=self.a_prev)
        t0 = time.perf_counter()
        res = self.planner.plan(np.asarray(obs.ranges), state, np.asarray(obs.local_goal),
                                t=float(obs.t))  # fmt: skip
        ms = (time.perf_counter() - t0) * 1e3
        self.a_prev = getattr(res, "a_latent", None)
        pos = np.asarray(getattr(res, "positions", np.zeros((0, 2))), dtype=np.float64)
        info: dict[str, Any] = {"planner_ms": ms, "feasible": bool(getattr(res, "feasible", True))}
        for k, v in (getattr(res, "timings", None) or {}).items():
            if isinstance(v, (int, float)) and math.isfinite(v):
                info[f"ms_{k}"] = float(v)
        if len(pos) == 0:
            return Command(0.0, 0.0, None, info)
        traj = (st, np.asarray(res.times), pos, np.asarray(res.velocities))
        if getattr(res, "fallback", None) == "back_off":  # straight back, read off the plan
            return Command(self.tracker.back_off_speed(st, *traj[1:]), 0.0, pos, info)
        if st.v < 0:  # out of a back-off: stand still before tracking forwards
            return Command(0.0, 0.0, pos, info)
        v, w = self.tracker.follow_trajectory(*traj)
        info["shield"] = self.shield is not None and not self.shield.safe(st, v, w, obs.ranges)
        if info["shield"]:
            v, w = self.tracker.follow_trajectory(*traj, turn_only=True)
        return Command(v, w, pos, info)


def make_policy(cfg: EvalSuiteConfig, ckpt: str | None = None) -> Policy:
    """The policy of ``cfg.method`` (planner methods need ``autopath_data.planner``)."""
    if cfg.method == "dwa":
        return DwaPolicy(cfg)
    if cfg.method == "oracle":
        return OraclePolicy(cfg)
    return PlannerPolicy(cfg, ckpt)


def available_methods() -> list[str]:
    """The method flags that can run here (planner methods only when the planner imports)."""
    classical = ["dwa", "oracle"]
    if not planner_available():
        return classical
    return ["autopath", "mean", "ng-only", "bern-samp", "stage2", *classical]
