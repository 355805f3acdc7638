"""Export a world and an episode as an IR-SIM scenario (YAML), to replay it in IR-SIM.

Target: IR-SIM 2.12 (PyPI ``ir-sim``; ``irsim.make("scenario.yaml")``), its YAML schema as in
its ``usage/`` examples:

- ``world``: ``width`` / ``height`` (m) and ``offset`` [x, y] of the world's bounds,
  ``step_time`` = ``sample_time`` = the control period, ``collision_mode: stop``.
- ``robot``: first the robot (``kinematics: diff``, ``shape: circle`` of the footprint's
  radius, ``state`` [x, y, yaw] the episode's start, ``goal`` the waypoints as
  [[x, y, 0], ...], ``vel_min`` / ``vel_max`` [v, omega] and ``acce`` [a, alpha] from the
  robot's limits, ``goal_threshold`` the goal tolerance, ``behavior: dash`` as a placeholder
  controller, and a ``lidar2d`` sensor: 270 deg (``angle_range`` 4.712 rad), 1080 beams,
  0.1-30 m); then one entry per pedestrian (``kinematics: omni``, ``shape: circle``
  of the pedestrian radius, its start ``state``, its ``goal`` queue = every goal it was
  given in the episode, ``vel_max`` = its desired speed, ``behavior: sfm`` with that
  ``vmax``: IR-SIM's own social force, so a replay reproduces the scene, not the exact
  pysocialforce tracks, which the episode's npz holds).
- ``obstacle``: every static primitive: circles (``shape: circle``, ``state`` [x, y, 0]),
  boxes (``shape: rectangle`` with ``length`` / ``width``, ``state`` [x, y, yaw]) and
  polygons (``shape: polygon`` with ``vertices``, ``state`` [0, 0, 0]).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from autopath_data.evaluate.config import EvalSuiteConfig
from autopath_data.worlds.world import World


def _f(x: Any) -> float:
    return round(float(x), 6)


def irsim_scenario(
    world: World,
    cfg: EvalSuiteConfig,
    start: np.ndarray,
    waypoints: np.ndarray,
    pedestrians: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The IR-SIM scenario as plain data. ``pedestrians``: ``xy`` [P, 2], ``velocities``
    [P, 2], ``speeds`` [P], ``goals`` (per pedestrian a list of [x, y]) and ``radius``."""
    x0, y0, x1, y1 = world.bounds
    rb, lid = cfg.robot, cfg.sensor.lidar
    robot = {
        "kinematics": {"name": "diff"},
        "shape": {"name": "circle", "radius": _f(rb.radius)},
        "state": [_f(v) for v in start[:3]],
        "goal": [[_f(x), _f(y), 0.0] for x, y in np.asarray(waypoints).reshape(-1, 2)],
        "vel_min": [_f(rb.v_min), _f(-rb.omega_max)],
        "vel_max": [_f(rb.v_max), _f(rb.omega_max)],
        "acce": [_f(rb.acc_max), _f(rb.alpha_max)],
        "goal_threshold": _f(cfg.episode.goal_tol),
        "behavior": {"name": "dash"},
        "sensors": [
            {
                "name": "lidar2d",
                "range_min": _f(lid.range_min),
                "range_max": _f(lid.range_max),
                "angle_range": _f(math.radians(lid.fov_deg)),
                "number": int(lid.beams),
                "noise": bool(lid.noise_std > 0),
                "std": _f(lid.noise_std),
            }
        ],
    }
    robots = [robot]
    p = pedestrians or {}
    xy = np.asarray(p.get("xy", np.zeros((0, 2)))).reshape(-1, 2)
    vel = np.asarray(p.get("velocities", np.zeros_like(xy))).reshape(-1, 2)
    speeds = np.asarray(p.get("speeds", np.ones(len(xy)))).reshape(-1)
    goals = p.get("goals") or [[list(q)] for q in xy]
    for i in range(len(xy)):
        yaw = math.atan2(vel[i, 1], vel[i, 0]) if np.hypot(*vel[i]) > 0 else 0.0
        robots.append(
            {
                "kinematics": {"name": "omni"},
                "shape": {"name": "circle", "radius": _f(p.get("radius", 0.3))},
                "state": [_f(xy[i, 0]), _f(xy[i, 1]), _f(yaw)],
                "goal": [[_f(g[0]), _f(g[1]), 0.0] for g in goals[i]],
                "vel_min": [_f(-speeds[i]), _f(-speeds[i])],
                "vel_max": [_f(speeds[i]), _f(speeds[i])],
                "behavior": {"name": "sfm", "vmax": _f(speeds[i])},
                "goal_threshold": 0.5,
                "color": "purple",
            }
        )
    obstacles: list[dict[str, Any]] = []
    for x, y, r in world.circles:
        obstacles.append(
            {"shape": {"name": "circle", "radius": _f(r)}, "state": [_f(x), _f(y), 0.0]}
        )
    for x, y, length, width, yaw in world.boxes:
        obstacles.append(
            {
                "shape": {"name": "rectangle", "length": _f(length), "width": _f(width)},
                "state": [_f(x), _f(y), _f(yaw)],
            }
        )
    for poly in world.polygons:
        obstacles.append(
            {
                "shape": {"name": "polygon", "vertices": [[_f(a), _f(b)] for a, b in poly]},
                "state": [0.0, 0.0, 0.0],
            }
        )
    return {
        "world": {
            "width": _f(x1 - x0),
            "height": _f(y1 - y0),
            "offset": [_f(x0), _f(y0)],
            "step_time": _f(rb.dt),
            "sample_time": _f(rb.dt),
            "collision_mode": "stop",
            "control_mode": "auto",
        },
        "robot": robots,
        "obstacle": obstacles,
    }


def write_irsim(path: str | Path, scenario: dict[str, Any]) -> Path:
    """Write a scenario (:func:`irsim_scenario`) as YAML."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        "# IR-SIM 2.12 scenario exported by autopath-eval (autopath_data.evaluate.irsim).\n"
        "# Replay: python -c \"import irsim; env = irsim.make('" + path.name + "'); "
        '[env.step() for _ in range(300)]"\n'
    )
    path.write_text(header + yaml.safe_dump(scenario, sort_keys=False, default_flow_style=None))
    return path


def export_episode(cfg: EvalSuiteConfig, index: int, path: str | Path) -> Path:
    """Export episode ``index`` of the suite as drawn (world, start, waypoints, the crowd at
    its start with each pedestrian's first goal)."""
    from autopath_data.evaluate.crowd import Crowd
    from autopath_data.evaluate.suites import build_world, episode_spec

    world = build_world(cfg, index)
    spec = episode_spec(cfg, index, world)
    peds = None
    if cfg.crowd.pedestrians:
        rng = np.random.default_rng(spec.crowd_seed)
        crowd = Crowd(
            world, cfg.crowd, cfg.robot.dt, np.random.default_rng(rng.integers(0, 2**63 - 1)),
            keep_out=np.concatenate([spec.start[None, :2], spec.waypoints]),
            robot_xy=spec.start[:2], robot_radius=cfg.robot.radius,
        )  # fmt: skip
        peds = {
            "xy": crowd.positions, "velocities": crowd.velocities, "speeds": crowd.speeds,
            "goals": crowd.goal_log, "radius": crowd.radius,
        }  # fmt: skip
    return write_irsim(path, irsim_scenario(world, cfg, spec.start, spec.waypoints, peds))


def export_from_run(run: str | Path, index: int, path: str | Path) -> Path:
    """Export episode ``index`` of a finished run (``autopath-eval run --out RUN``): as
    :func:`export_episode`, with each pedestrian's goal queue = every goal it was given."""
    import json

    from autopath_data.errors import AutoPathError
    from autopath_data.evaluate.records import episode_name, load_arrays, load_run
    from autopath_data.evaluate.suites import build_world

    run = Path(run)
    try:
        cfg, _ = load_run(run)
        doc = json.loads((run / "episodes" / f"{episode_name(index)}.json").read_text())
    except FileNotFoundError as e:
        raise AutoPathError(f"{run}: no episode {index} in this run ({e.filename})") from None
    a = load_arrays(run, index)
    info = doc["info"]
    peds = None
    if a["ped_xy"].shape[1]:
        peds = {
            "xy": a["ped_xy"][0], "velocities": np.asarray(info["ped_start_velocities"]),
            "speeds": np.asarray(info["ped_speeds"]), "goals": info["ped_goals"],
            "radius": info["ped_radius"],
        }  # fmt: skip
    world = build_world(cfg, index)
    return write_irsim(path, irsim_scenario(world, cfg, a["start"], a["waypoints"], peds))
