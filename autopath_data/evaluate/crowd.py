"""Social-force pedestrians from ``pysocialforce`` (1.1.x), flowing through a static world.

The library's Extended Social Force model (Helbing & Molnar 1995, Moussaid et al. 2010:
``DesiredForce`` + ``SocialForce`` + ``ObstacleForce``, groups off) moves the pedestrians
with the robot's control period as its time step. The static world enters as the library's
line obstacles (box and polygon edges, circles as 16-gons), sampled at its 10 points / m.
:class:`FastObstacleForce` is the library's ``ObstacleForce`` with its per-pedestrian Python
loop vectorised (same formula, tested equal to it).

Speeds: pysocialforce steers each pedestrian to ``max_speed_multiplier`` x its initial speed
and caps it there; the desired speed v0 ~ N(1.2, 0.26) m/s is therefore set as that cap.
Goals keep the crowd flowing: each pedestrian walks to a free point in line of sight at least
``goal_min_distance`` m away and gets a new one near it or when stuck (or, with ``flows``,
back and forth along one of a few streams, as PEDSIM's scenarios send pedestrians between
fixed waypoints). With
``react_to_robot`` pedestrians react to the robot twice over: it is one more agent of the
model (its state overwritten from the robot every step, it feels no force), so they
anticipate it as they anticipate each other, and its disc's outline (16 points) joins the
obstacle points, so they keep off it as they keep off walls. (The library's social force
treats agents as points; on its own it lets pedestrians walk into a stopped robot.)
``robot_social_scale`` > 1 swaps in a copy of the library's social force with
PEDSIM's robot term (the distance to the robot divided by it; libpedsim uses 5).

Importing pysocialforce 1.1.2 has side effects that :func:`load_pysocialforce` undoes: it
sets the *root* logger to DEBUG with its own stream handler (numba's compiler then logs
megabytes) and opens ``file.log`` in the working directory (the import runs in a temporary
directory, removed after). Its numba helpers are compiled without a cache (~10 s per process);
numba's on-disk cache is enabled for them so only the first process ever compiles.
"""

from __future__ import annotations

import io
import logging
import math
import os
import shutil
import tempfile
import threading
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from autopath_data.errors import AutoPathError
from autopath_data.evaluate.config import CrowdConfig
from autopath_data.worlds.primitives import box_corners
from autopath_data.worlds.world import World

_LOCK = threading.Lock()
_PSF: Any = None
CIRCLE_SIDES = 16
GOAL_TRIES = 40
SPAWN_TRIES = 200


def load_pysocialforce() -> Any:
    """The ``pysocialforce`` module, imported once with its logging and file side effects
    undone and numba caching on (AutoPathError naming the extra when it is not installed)."""
    global _PSF
    with _LOCK:
        if _PSF is not None:
            return _PSF
        root = logging.getLogger()
        level, handlers = root.level, list(root.handlers)
        cwd = os.getcwd()
        tmp = tempfile.mkdtemp(prefix="autopath-psf-")
        try:
            os.chdir(tmp)
            disabled = logging.root.manager.disable
            logging.disable(logging.CRITICAL)  # its import logs through a DEBUG root logger
            try:
                import pysocialforce
            finally:
                logging.disable(disabled)
        except ImportError:
            raise AutoPathError(
                "crowds need pysocialforce: pip install 'autopath-data[eval]'"
            ) from None
        finally:
            os.chdir(cwd)
            for h in list(root.handlers):
                if h not in handlers:
                    root.removeHandler(h)
                    h.close()
            root.setLevel(level)
            shutil.rmtree(tmp, ignore_errors=True)
        logging.getLogger("numba").setLevel(logging.WARNING)
        try:
            import numba
            from pysocialforce.utils import stateutils

            for name in dir(stateutils):
                f = getattr(stateutils, name)
                if isinstance(f, numba.core.dispatcher.Dispatcher):
                    f.enable_caching()
        except Exception:  # no cache location: compile in each process, as the library does
            pass
        _PSF = pysocialforce
        return _PSF


def obstacle_lines(world: World) -> list[tuple[float, float, float, float]]:
    """The world's obstacles as pysocialforce lines (x0, x1, y0, y1): box and polygon edges,
    circles as regular 16-gons."""
    segs: list[np.ndarray] = []
    if len(world.boxes):
        c = box_corners(world.boxes)
        segs.append(np.concatenate([c, np.roll(c, -1, axis=1)], -1).reshape(-1, 4))
    for p in world.polygons:
        segs.append(np.concatenate([p, np.roll(p, -1, axis=0)], -1))
    if len(world.circles):
        a = np.linspace(0, 2 * math.pi, CIRCLE_SIDES + 1)
        for x, y, r in world.circles:
            ring = np.stack([x + r * np.cos(a), y + r * np.sin(a)], 1)
            segs.append(np.concatenate([ring[:-1], ring[1:]], 1))
    if not segs:
        return []
    s = np.concatenate(segs, 0)
    return [(float(a), float(c), float(b), float(d)) for a, b, c, d in s]


def outline_points(world: World, resolution: float = 10.0) -> np.ndarray:
    """Points [K, 2] along the world's obstacle outlines (the lines of :func:`obstacle_lines`),
    sampled as pysocialforce samples its obstacle lines (``int(length x resolution)`` evenly
    spaced points per line, both ends included): the crowd's own obstacle points, and the
    static map the planner's social-force prediction takes its obstacle force from."""
    out = [np.zeros((0, 2))]
    for x0, x1, y0, y1 in obstacle_lines(world):
        n = int(np.linalg.norm((x0 - x1, y0 - y1)) * resolution)
        out.append(np.column_stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)]))
    return np.concatenate(out)


def _make_simulator_class(psf: Any, robot_scale: float = 1.0) -> type:
    class FastObstacleForce(psf.forces.ObstacleForce):
        """pysocialforce's ObstacleForce without its per-pedestrian Python loop (same formula:
        the sum over obstacle points within the threshold of exp(-d / sigma) times the unit
        vector away from the point), the pairs found with a k-d tree."""

        _tree: Any = None
        _points: np.ndarray | None = None
        moving_points: np.ndarray | None = None  # [K, 2] obstacle points set every step
        moving_weight: float = 1.0  # their weight relative to the static points

        def init(self, scene, config):
            super().init(scene, config)
            # the library finds a force's settings by its class name: read ObstacleForce's
            self.config = config.sub_config("obstacle_force")
            self.factor = self.config("factor", 1.0) if self.config else 1.0

        def _get_force(self) -> np.ndarray:
            sigma = self.config("sigma", 0.2)
            radius = self.peds.agent_radius
            threshold = self.config("threshold", 0.2) + radius
            pos = self.peds.pos()
            force = np.zeros((len(pos), 2))
            if self._points is None:
                # an obstacle line shorter than the library's point spacing comes back empty,
                # shape (0,) (crowd55 episode 27: vstack failed on it)
                obs = [np.asarray(o, float).reshape(-1, 2) for o in self.scene.get_obstacles()]
                self._points = np.vstack(obs) if obs else np.zeros((0, 2))
                self._tree = cKDTree(self._points) if len(self._points) else None
            reach = threshold + radius  # d = |p - o| - radius < threshold
            if self._tree is not None:
                pairs = cKDTree(pos).sparse_distance_matrix(
                    self._tree, reach, output_type="ndarray"
                )
                self._add(force, pos, self._points, pairs["i"], pairs["j"], radius, sigma,
                          threshold, 1.0)  # fmt: skip
            if self.moving_points is not None and len(self.moving_points):
                mp = self.moving_points
                d = np.hypot(pos[:, None, 0] - mp[None, :, 0], pos[:, None, 1] - mp[None, :, 1])
                ii, jj = np.nonzero(d < reach)
                self._add(force, pos, mp, ii, jj, radius, sigma, threshold, self.moving_weight)
            return force * self.factor

        @staticmethod
        def _add(force, pos, pts, ii, jj, radius, sigma, threshold, weight) -> None:
            diff = pos[ii] - pts[jj]
            dist = np.hypot(diff[:, 0], diff[:, 1])
            with np.errstate(invalid="ignore", divide="ignore"):
                u = np.where(dist[:, None] > 0, diff / dist[:, None], 0.0)
            d = dist - radius
            w = np.where(d < threshold, np.exp(-d / sigma), 0.0) * weight
            np.add.at(force, ii, u * w[:, None])

    class RobotScaledSocialForce(psf.forces.SocialForce):
        """pysocialforce's SocialForce (the same Moussaid-Helbing formula) with PEDSIM's robot
        term: a pedestrian's distance to the robot, the last agent, is divided by
        ``robot_scale`` (libpedsim's ``robotPosDiffScalingFactor``, default 5 there), so the
        robot repels it as a pedestrian ``robot_scale`` times closer would."""

        robot_scale: float = 1.0

        def init(self, scene, config):
            super().init(scene, config)
            self.config = config.sub_config("social_force")  # the library's settings
            self.factor = self.config("factor", 1.0) if self.config else 1.0

        def _get_force(self) -> np.ndarray:
            su = psf.utils.stateutils
            lambda_importance = self.config("lambda_importance", 2.0)
            gamma = self.config("gamma", 0.35)
            n = self.config("n", 2)
            n_prime = self.config("n_prime", 3)
            count = self.peds.size()
            pos_diff = su.each_diff(self.peds.pos())  # [N (N - 1), 2], row = the agent itself
            diff_direction, diff_length = su.normalize(pos_diff)
            robot = np.zeros((count, count - 1), bool)
            robot[:-1, -1] = True  # every other agent's pair with the robot (the last agent)
            diff_length = np.where(robot.ravel(), diff_length / self.robot_scale, diff_length)
            vel_diff = -1.0 * su.each_diff(self.peds.vel())
            interaction_vec = lambda_importance * vel_diff + diff_direction
            interaction_direction, interaction_length = su.normalize(interaction_vec)
            theta = su.vector_angles(interaction_direction) - su.vector_angles(diff_direction)
            B = gamma * interaction_length
            force_velocity_amount = np.exp(-1.0 * diff_length / B - np.square(n_prime * B * theta))
            force_angle_amount = -np.sign(theta) * np.exp(
                -1.0 * diff_length / B - np.square(n * B * theta)
            )
            force = force_velocity_amount.reshape(-1, 1) * interaction_direction
            force = force + force_angle_amount.reshape(-1, 1) * su.left_normal(
                interaction_direction
            )
            return np.sum(force.reshape((count, -1, 2)), axis=1) * self.factor

    class Simulator(psf.Simulator):
        def make_forces(self, force_configs):
            self.obstacle_force = FastObstacleForce()
            if robot_scale != 1.0:
                social = RobotScaledSocialForce()
                social.robot_scale = float(robot_scale)
            else:
                social = psf.forces.SocialForce()
            force_list = [psf.forces.DesiredForce(), social, self.obstacle_force]
            for force in force_list:
                force.init(self, force_configs)
            return force_list

    Simulator.FastObstacleForce = FastObstacleForce
    Simulator.RobotScaledSocialForce = RobotScaledSocialForce
    return Simulator


def _sfm_config(cfg: CrowdConfig, dt: float) -> io.StringIO:
    """pysocialforce's config as a TOML stream: groups off, time step ``dt``, our radius, then
    the user's ``sfm`` tables. pysocialforce 1.1.2 reads the pedestrian settings
    (``step_width``, ``agent_radius``, ``tau``, ``max_speed_multiplier``) from the top level of
    its config, not from its ``[scene]`` table: they are written at the top level."""
    import toml  # pysocialforce's own dependency

    tables: dict[str, Any] = {"scene": {"enable_group": False}}
    for k, v in cfg.sfm.items():
        tables.setdefault(k, {}).update(v)
    top = {k: tables["scene"].pop(k) for k in list(tables["scene"]) if k in _PED_KEYS}
    top.update(step_width=float(dt), agent_radius=float(cfg.radius))
    return io.StringIO(toml.dumps({**top, **tables}))


_PED_KEYS = ("tau", "max_speed_multiplier", "agent_radius")


class Crowd:
    """Pedestrians in ``world`` (see the module docstring); deterministic for ``rng``.

    ``positions`` [P, 2], ``velocities`` [P, 2] (m, m/s, world frame), ``speeds`` [P] (their
    desired speeds), ``radius`` (m); ``goals`` [P, 2]; ``goal_log``: every goal each one was
    given, in order (the IR-SIM export replays them).
    """

    def __init__(
        self,
        world: World,
        config: CrowdConfig,
        dt: float,
        rng: np.random.Generator,
        keep_out: np.ndarray | None = None,
        robot_xy: np.ndarray | None = None,
        robot_radius: float = 0.2,
    ):
        self.world = world
        self.config = config
        self.dt = float(dt)
        self.rng = rng
        self.radius = config.radius
        self.n = config.pedestrians
        keep = np.zeros((0, 2)) if keep_out is None else np.asarray(keep_out).reshape(-1, 2)
        self.positions = self._spawn(keep)
        self.speeds = np.clip(
            rng.normal(config.speed_mean, config.speed_std, self.n),
            config.speed_min,
            config.speed_max,
        )
        # [F, 2, 2] the streams' two ends (flows > 0), drawn after the speeds so that
        # flows = 0 draws exactly what it drew before the option existed
        self.flows = self._draw_flows(config.flows) if config.flows and self.n else None
        self.goals = (
            np.stack([self._next_goal(i, p) for i, p in enumerate(self.positions)])
            if self.n
            else (np.zeros((0, 2)))
        )
        self.goal_log: list[list[list[float]]] = [[g.tolist()] for g in self.goals]
        self._slow = np.zeros(self.n)
        a = np.linspace(0, 2 * math.pi, CIRCLE_SIDES, endpoint=False)
        self._ring = robot_radius * np.stack([np.cos(a), np.sin(a)], 1)
        self.sim = None
        if self.n == 0:
            self.velocities = np.zeros((0, 2))
            return
        psf = load_pysocialforce()
        d = self.goals - self.positions
        u = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
        self.velocities = u * self.speeds[:, None]
        state = np.concatenate([self.positions, self.velocities, self.goals], 1)
        self.robot_agent = bool(config.react_to_robot)
        v0 = self.speeds
        if self.robot_agent:
            r = np.zeros(2) if robot_xy is None else np.asarray(robot_xy, dtype=np.float64)
            state = np.concatenate([state, [[r[0], r[1], 0.0, 0.0, r[0] + 1.0, r[1]]]], 0)
            v0 = np.concatenate([v0, [1.0]])
        sim_cls = _make_simulator_class(psf, config.robot_social_scale if self.robot_agent else 1.0)
        self.sim = sim_cls(state, obstacles=obstacle_lines(world) or None,
                           config_file=_sfm_config(config, self.dt))  # fmt: skip
        peds = self.sim.peds
        if abs(peds.step_width - self.dt) > 1e-12 or abs(peds.agent_radius - self.radius) > 1e-12:
            raise AutoPathError("pysocialforce ignored the time step or radius (version change?)")
        mult = peds.max_speed_multiplier
        peds.initial_speeds = v0 / mult  # max_speeds = mult * initial_speeds = v0 from now on
        peds.max_speeds = v0.copy()

    # ------------------------------------------------------------------ sampling
    def _free(self, pts: np.ndarray, margin: float) -> np.ndarray:
        w = self.world
        ok = w.in_bounds(pts, margin=self.radius + margin)
        if ok.any():
            ok[ok] = w.signed_distance(pts[ok]) >= self.radius + margin
        return ok

    def _free_candidates(self, n: int, margin: float) -> np.ndarray:
        """Of n points drawn uniformly in the bounds (all x, then all y), the free ones."""
        x0, y0, x1, y1 = self.world.bounds
        cand = np.stack([self.rng.uniform(x0, x1, n), self.rng.uniform(y0, y1, n)], 1)
        return cand[self._free(cand, margin)]

    def _spawn(self, keep: np.ndarray) -> np.ndarray:
        out: list[np.ndarray] = []
        for _ in range(SPAWN_TRIES):
            if len(out) == self.n:
                break
            cand = self._free_candidates(64, 0.05)
            for c in cand:
                if len(out) == self.n:
                    break
                if len(keep) and np.hypot(*(keep - c).T).min() < self.config.keep_out:
                    continue
                if out and np.hypot(*(np.asarray(out) - c).T).min() < 2 * self.radius + 0.1:
                    continue
                out.append(c)
        if len(out) < self.n:
            raise AutoPathError(
                f"crowd: room for only {len(out)} of {self.n} pedestrians in this world"
            )
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    def _line_of_sight(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """True [N] where the segment from a [2] to each b [N, 2] keeps the disc clear."""
        n = max(int(np.ceil(np.hypot(*(b - a).T).max() / 0.1)), 2)
        u = np.linspace(0.0, 1.0, n)[None, :, None]
        pts = a[None, None] + u * (b[:, None] - a[None, None])
        d = self.world.signed_distance(pts.reshape(-1, 2)).reshape(len(b), n)
        return (d >= self.radius).all(1)

    def _goal_for(self, p: np.ndarray) -> np.ndarray:
        cand = self._free_candidates(GOAL_TRIES, 0.1)
        if len(cand) == 0:
            return p.copy()
        far = np.hypot(*(cand - p).T) >= self.config.goal_min_distance
        seen = self._line_of_sight(p, cand)
        good = cand[far & seen]
        if len(good):
            return good[0]
        vis = cand[seen]
        if len(vis):  # the farthest visible one
            return vis[int(np.argmax(np.hypot(*(vis - p).T)))]
        return cand[int(np.argmax(np.hypot(*(cand - p).T)))]

    def _draw_flows(self, k: int) -> np.ndarray:
        """[k, 2, 2]: the ends of k streams (see ``CrowdConfig.flows``)."""
        out = []
        while len(out) < k:
            a = self._free_candidates(GOAL_TRIES, 0.1)
            if len(a) == 0:
                raise AutoPathError("crowd.flows: no free point for a stream in this world")
            out.append(np.stack([a[0], self._goal_for(a[0])]))
        return np.asarray(out)

    def _next_goal(self, i: int, p: np.ndarray) -> np.ndarray:
        """Pedestrian i's next goal from position p: a random one, or its stream's end
        farther from p."""
        if self.flows is None:
            return self._goal_for(p)
        ends = self.flows[i % len(self.flows)]
        return ends[int(np.argmax(np.hypot(*(ends - p).T)))].copy()

    # ------------------------------------------------------------------ stepping
    def discs(self) -> np.ndarray:
        """Pedestrian discs [P, 3] (x, y, radius)."""
        return np.concatenate([self.positions, np.full((self.n, 1), self.radius)], 1)

    def step(self, robot_xy: np.ndarray, robot_vel: np.ndarray) -> None:
        """Advance one period; the robot (position and velocity at the period's start) is an
        agent of the model when ``react_to_robot``."""
        if self.sim is None:
            return
        peds = self.sim.peds
        st = peds.state
        if self.robot_agent:
            rx, ry = (float(v) for v in np.asarray(robot_xy).reshape(2))
            vx, vy = (float(v) for v in np.asarray(robot_vel).reshape(2))
            st[-1, 0:6] = [rx, ry, vx, vy, rx + 10 * vx + 1e-3, ry + 10 * vy]
            if self.config.robot_obstacle_weight > 0:
                force = self.sim.obstacle_force
                force.moving_points = np.array([rx, ry]) + self._ring
                force.moving_weight = self.config.robot_obstacle_weight
        self.sim.step_once()
        peds.ped_states = peds.ped_states[-1:]  # the library keeps every state; we do not
        peds.group_states = peds.group_states[-1:]
        st = peds.state
        self.positions = st[: self.n, 0:2].copy()
        self.velocities = st[: self.n, 2:4].copy()
        # keep flowing: new goals near the goal or after being stuck
        slow = np.hypot(self.velocities[:, 0], self.velocities[:, 1]) < self.config.stuck_speed
        self._slow = np.where(slow, self._slow + self.dt, 0.0)
        near = np.hypot(*(self.goals - self.positions).T) < self.config.regoal_distance
        for i in np.nonzero(near | (self._slow >= self.config.stuck_time))[0]:
            g = self._next_goal(int(i), self.positions[i])
            self.goals[i] = g
            self.goal_log[i].append(g.tolist())
            self._slow[i] = 0.0
            st[i, 4:6] = g
