"""One closed-loop episode: sense, plan, act at 10 Hz, with exact swept collision checks.

Each control period (``robot.dt``): the LiDAR scans from the robot's pose (pedestrians
included); the nominal local goal advances along the route to the current waypoint; the
route is planned again from the robot's position when it strays from the route or stalls
(:class:`~autopath_data.evaluate.route.Replanner`); the policy returns (v, omega); the
robot's limits clip it; robot and pedestrians then move
together over the period (the robot along its exact arc, each pedestrian in a straight line)
and the period is checked for contact (:mod:`.collision`). The episode ends with

- ``success``: within ``goal_tol`` of the last waypoint (earlier waypoints switch the route),
- ``collision_static`` / ``collision_pedestrian``: the first contact (the robot stops there),
- ``timeout``: the time limit passed (also when the waypoint is unreachable).

Everything random comes from the episode's seed, so an episode is a function of (config,
index, checkpoint): the same on any worker.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autopath_data.evaluate.collision import CollisionChecker
from autopath_data.evaluate.config import EvalSuiteConfig
from autopath_data.evaluate.crowd import Crowd
from autopath_data.evaluate.methods import Observation, Policy
from autopath_data.evaluate.robot import RobotState, Unicycle
from autopath_data.evaluate.route import Replanner, RoutePlanner
from autopath_data.evaluate.sensor import CrowdLidar
from autopath_data.evaluate.suites import EpisodeSpec, build_world, episode_spec
from autopath_data.worlds.world import World

STATUSES = ("success", "collision_static", "collision_pedestrian", "timeout")
MAX_STEPS = 100_000


@dataclass
class EpisodeResult:
    """An episode's outcome: ``status`` (one of STATUSES), the spec, the recorded arrays
    (``t`` [N+1] s, ``pose`` [N+1, 3], ``cmd`` [N, 2], ``local_goal`` [N, 2],
    ``planner_ms`` [N], ``ped_xy`` [N+1, P, 2], ``routes`` (one per waypoint leg), ``plans``
    [N, T, 2] NaN-padded, ``static_clearance`` [N+1], ``ped_gap`` [N], ``feasible`` [N]
    and ``shield`` [N]: the policy's plan was feasible / its command was stopped by the
    tracker's shield) and ``info``
    (route lengths, time limit, wall time, the pedestrians' goals)."""

    status: str
    spec: EpisodeSpec
    arrays: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)


def time_limit(cfg: EvalSuiteConfig, route_length: float) -> float:
    """The episode's time limit (s): ``episode.time_limit``, or time_factor x route length /
    v_max + time_slack when that is 0."""
    ep = cfg.episode
    if ep.time_limit > 0:
        return float(ep.time_limit)
    return float(ep.time_factor * route_length / cfg.robot.v_max + ep.time_slack)


def run_episode(
    cfg: EvalSuiteConfig,
    index: int,
    policy: Policy,
    world: World | None = None,
    spec: EpisodeSpec | None = None,
) -> EpisodeResult:
    """Run episode ``index`` of the suite ``cfg`` with ``policy`` (in ``world`` from ``spec``
    when given: a hand-made episode; else the suite's)."""
    wall0 = time.perf_counter()
    world = world if world is not None else build_world(cfg, index)
    spec = spec if spec is not None else episode_spec(cfg, index, world)
    rb = cfg.robot
    robot = Unicycle(rb)
    checker = CollisionChecker(world, rb.radius)
    lidar = CrowdLidar(cfg.sensor.lidar)
    planner = RoutePlanner(world, rb.radius, cfg.route)
    rng = np.random.default_rng(spec.crowd_seed)
    crowd = Crowd(
        world,
        cfg.crowd,
        rb.dt,
        np.random.default_rng(rng.integers(0, 2**63 - 1)),
        keep_out=np.concatenate([spec.start[None, :2], spec.waypoints]),
        robot_xy=spec.start[:2],
        robot_radius=rb.radius,
    )
    sensor_rng = np.random.default_rng(rng.integers(0, 2**63 - 1))
    state = RobotState(*[float(v) for v in spec.start])
    wps = np.asarray(spec.waypoints, dtype=np.float64).reshape(-1, 2)
    leg = 0
    route = planner.route(state.xy, wps[0])
    routes = [route]
    # the time limit counts every leg, each from the previous waypoint
    legs = [route.length] + [planner.route(wps[i - 1], wps[i]).length for i in range(1, len(wps))]
    limit = time_limit(cfg, float(sum(legs)))
    policy.reset(world, spec.crowd_seed)
    replanner = Replanner(cfg.route)
    replans: list[tuple[float, str]] = []
    steps = min(int(math.ceil(limit / rb.dt - 1e-9)), MAX_STEPS)
    ts, poses, cmds, lgoals, pms, peds, plans, clear, gaps = [], [], [], [], [], [], [], [], []
    feasible: list[bool] = []
    shielded: list[bool] = []
    ped_v0 = crowd.velocities.copy()
    ts.append(0.0)
    poses.append([state.x, state.y, state.yaw])
    peds.append(crowd.positions.copy())
    clear.append(checker.clearance(state.xy))
    status = "timeout"
    goal_tol = cfg.episode.goal_tol
    sees = planner.sees if cfg.route.line_of_sight else None
    see = cfg.sensor.see_pedestrians
    for k in range(steps):
        t = k * rb.dt
        discs = crowd.discs() if (see and crowd.n) else None
        ranges = lidar.scan(world, [state.x, state.y, state.yaw], discs, sensor_rng)
        goal = wps[leg]
        local = route.local_goal(state.xy, cfg.route.rho, sees)
        why = replanner.due(t, route)
        if why is not None:
            new_route = planner.route(state.xy, goal)
            if new_route.reachable or not route.reachable:
                route = new_route
                routes.append(route)
                local = route.local_goal(state.xy, cfg.route.rho, sees)
            else:  # no way from here on the grid (e.g. closer to an obstacle than its cells)
                why = f"{why}_kept"
            replans.append((t, why))
            replanner.restart(t, route.progress)
        obs = Observation(
            t, state, ranges, local, goal, route, crowd.positions.copy(),
            crowd.velocities.copy(), crowd.radius,
        )  # fmt: skip
        cmd = policy.act(obs)
        v, w = robot.limit(state, cmd.v, cmd.omega)
        new, pts, times, sag = robot.step(state, v, w)
        ped0 = crowd.positions.copy()
        crowd.step(state.xy, state.velocity)
        hit = checker.check(pts, times, sag, ped0, crowd.positions, crowd.radius)
        cmds.append([v, w])
        lgoals.append(local)
        pms.append(float(cmd.info.get("planner_ms", np.nan)))
        feasible.append(bool(cmd.info.get("feasible", True)))
        shielded.append(bool(cmd.info.get("shield", False)))
        plans.append(None if cmd.plan is None else np.asarray(cmd.plan, dtype=np.float32))
        gaps.append(hit.ped_gap)
        if hit.kind is not None:
            status = f"collision_{hit.kind}"
            # the robot stops at the start of the colliding period
            ts.append(t + rb.dt)
            poses.append([state.x, state.y, state.yaw])
            peds.append(crowd.positions.copy())
            clear.append(checker.clearance(state.xy))
            break
        state = new
        ts.append(t + rb.dt)
        poses.append([state.x, state.y, state.yaw])
        peds.append(crowd.positions.copy())
        clear.append(checker.clearance(state.xy))
        if math.hypot(*(state.xy - goal)) <= goal_tol:
            if leg == len(wps) - 1:
                status = "success"
                break
            leg += 1
            route = planner.route(state.xy, wps[leg])
            routes.append(route)
            replanner.restart(t + rb.dt, 0.0)
    n = len(cmds)
    t_max = max((len(p) for p in plans if p is not None), default=0)
    plan_arr = np.full((n, t_max, 2), np.nan, dtype=np.float32)
    for i, p in enumerate(plans):
        if p is not None and len(p):
            plan_arr[i, : len(p)] = p[:, :2]
    arrays = {
        "t": np.asarray(ts),
        "pose": np.asarray(poses, dtype=np.float64),
        "cmd": np.asarray(cmds, dtype=np.float64).reshape(-1, 2),
        "local_goal": np.asarray(lgoals, dtype=np.float64).reshape(-1, 2),
        "planner_ms": np.asarray(pms, dtype=np.float64),
        "feasible": np.asarray(feasible, dtype=bool),
        "shield": np.asarray(shielded, dtype=bool),
        "ped_xy": np.asarray(peds, dtype=np.float32).reshape(len(peds), crowd.n, 2),
        "plans": plan_arr,
        "static_clearance": np.asarray(clear, dtype=np.float64),
        "ped_gap": np.asarray(gaps, dtype=np.float64),
        "routes": [r.points for r in routes],
        "waypoints": wps,
        "start": np.asarray(spec.start, dtype=np.float64),
    }
    info = {
        "route_length": float(sum(legs)),
        "reachable": bool(routes[0].reachable),
        "time_limit": limit,
        "legs_done": leg + (1 if status == "success" else 0),
        "replans": [[round(t, 6), why] for t, why in replans],
        "wall_s": time.perf_counter() - wall0,
        "ped_radius": crowd.radius,
        "ped_speeds": crowd.speeds.tolist(),
        "ped_goals": crowd.goal_log,
        "ped_start_velocities": ped_v0.tolist(),
    }
    return EpisodeResult(status, spec, arrays, info)
