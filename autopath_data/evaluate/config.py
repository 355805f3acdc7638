"""Typed settings of the closed-loop evaluation (``autopath-eval``), loadable from TOML.

One :class:`EvalSuiteConfig` says everything an evaluation run depends on: the suite (which
worlds, episodes and crowd), the robot, the sensor, the route, the method and its settings.
A run is a function of this config, the checkpoint and the episode index only (never of the
number of workers). Units: metres, seconds, radians (LiDAR angles in degrees), world frame.

Build one with :func:`load_suite_config`: the suite's preset (:mod:`.suites`), then a TOML
file's tables, then ``--set key=value`` overrides, then the command line's flags; unknown
keys, wrong types and out-of-range values raise :class:`~autopath_data.errors.ConfigError`
naming the dotted key.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from autopath_data.canonical.config import LidarConfig
from autopath_data.config import (
    apply_overrides,
    build,
    check,
    check_range,
    check_settings,
    setting,
    to_dict,
)
from autopath_data.errors import ConfigError

SUITES = ("static-dense", "crowd35", "crowd55", "barn")
# Method flag -> the planner's ``PlannerConfig.method`` (None: a classical method of this
# package). ``stage2`` is AutoPath's planner with a Stage II checkpoint.
PLANNER_METHODS: dict[str, str | None] = {
    "autopath": "autopath",
    "mean": "mean",
    "ng-only": "ng-only",
    "bern-samp": "bern-samp",
    "stage2": "autopath",
    "dwa": None,
    "oracle": None,
}
METHODS = tuple(PLANNER_METHODS)
MAX_EPISODES = 100_000
MAX_SEED = 2**63


@dataclass(frozen=True)
class RobotConfig:
    """A differential-drive (unicycle) robot with TurtleBot2-like limits.

    ``radius``: the disc footprint (m, the dataset's 0.2 m). Velocities: ``v`` in
    [``v_min``, ``v_max``] m/s, ``|omega| <= omega_max`` rad/s; per control period ``dt`` (s,
    10 Hz) the commanded velocity may change by at most ``acc_max * dt`` (m/s) and
    ``alpha_max * dt`` (rad/s), and is then held constant, so the robot moves along an exact
    circular arc (or a straight segment) each period. ``arc_tol`` (m): the arc is cut into
    chords whose sagitta is at most this much, and the collision check sweeps a disc grown by
    it along the chords (conservative by at most ``arc_tol``).
    """

    radius: float = setting(0.2, gt=0, le=5, unit="m")
    v_max: float = setting(0.5, gt=0, le=10, unit="m/s")
    v_min: float = 0.0  # in [-10, v_max] m/s
    omega_max: float = setting(2.0, gt=0, le=20, unit="rad/s")
    acc_max: float = setting(1.0, gt=0, le=100, unit="m/s^2")
    alpha_max: float = setting(3.0, gt=0, le=100, unit="rad/s^2")
    dt: float = setting(0.1, ge=0.01, le=1.0, unit="s")
    arc_tol: float = setting(1e-4, ge=1e-7, le=0.01, unit="m")

    def __post_init__(self) -> None:
        check_settings(self)
        check_range(self.v_min, "v_min", -10, self.v_max, unit="m/s")


@dataclass(frozen=True)
class SensorConfig:
    """The simulated LiDAR: the dataset's ray caster and Hokuyo by default (270 deg, 0.25 deg,
    0.1-30 m); ``see_pedestrians`` adds the pedestrians' discs to the scene it traces."""

    lidar: LidarConfig = field(default_factory=LidarConfig)
    see_pedestrians: bool = True


@dataclass(frozen=True)
class CrowdConfig:
    """Social-force pedestrians (``pysocialforce``). 0 ``pedestrians`` = a static suite.

    Discs of ``radius`` m; desired (and maximum) speed drawn per pedestrian from
    N(``speed_mean``, ``speed_std``) m/s clipped to [``speed_min``, ``speed_max``]. Each walks
    to a free goal at least ``goal_min_distance`` m away in line of sight; within
    ``regoal_distance`` m of it, or slower than ``stuck_speed`` m/s for ``stuck_time`` s, it
    gets a new one, so the crowd keeps flowing. ``react_to_robot``: the robot is an agent of
    the social-force model (its state set from the robot every step), so pedestrians
    anticipate it as they anticipate each other; and its disc's outline joins the model's
    obstacle points with weight ``robot_obstacle_weight`` (1 = as strongly as a wall; 0 = off:
    the model's point-agent social force alone lets them walk into a stopped robot, as it
    lets them walk through each other). The default 0.05 makes them give way only at close
    range; the crowd suites' difficulty depends steeply on it (docs/evaluation.md).
    ``robot_social_scale``: PEDSIM's robot term (libpedsim's ``robotPosDiffScalingFactor``, 5
    there): in the social force a pedestrian's distance to the robot is divided by it, so the
    robot repels as a pedestrian that many times closer would (1 = pysocialforce's own). At the
    start no pedestrian is within ``keep_out`` m of the
    robot's start or waypoints. ``flows`` (0 = off): PEDSIM-scenario-like streams instead of
    random goals: that many pairs of free points (``goal_min_distance`` apart or more, in line
    of sight of each other where such a pair is found) are drawn per episode, and pedestrian
    i walks back and forth between the two ends of pair i mod ``flows`` (to the end farther
    from it, again when it nears a goal or is stuck). ``sfm``: overrides of pysocialforce's
    own config tables (e.g. ``{social_force = {factor = 5.1}}``); the time step is always the
    robot's ``dt``.
    """

    pedestrians: int = setting(0, ge=0, le=1000)
    radius: float = setting(0.3, gt=0, le=2, unit="m")
    speed_mean: float = setting(1.2, gt=0, le=10, unit="m/s")
    speed_std: float = setting(0.26, ge=0, le=10, unit="m/s")
    speed_min: float = setting(0.3, gt=0, le=10, unit="m/s")
    speed_max: float = 2.0  # in [speed_min, 10] m/s
    react_to_robot: bool = True
    robot_obstacle_weight: float = setting(0.05, ge=0, le=100)
    robot_social_scale: float = setting(1.0, ge=1, le=100)
    goal_min_distance: float = setting(4.0, ge=0, le=100, unit="m")
    regoal_distance: float = setting(1.0, ge=0.6, le=10, unit="m")
    stuck_speed: float = setting(0.1, ge=0, le=10, unit="m/s")
    stuck_time: float = setting(2.0, gt=0, le=1000, unit="s")
    keep_out: float = setting(1.5, ge=0, le=100, unit="m")
    flows: int = setting(0, ge=0, le=1000)
    sfm: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_settings(self)
        check_range(self.speed_max, "speed_max", self.speed_min, 10, unit="m/s")
        check(isinstance(self.sfm, dict), "sfm", "must be a table")
        for k, v in self.sfm.items():
            check(isinstance(v, dict), f"sfm.{k}", "must be a table of pysocialforce settings")
        scene = self.sfm.get("scene", {})
        check("step_width" not in scene, "sfm.scene.step_width", "is the robot's dt; set robot.dt")


@dataclass(frozen=True)
class RouteConfig:
    """The global reference route and the nominal local goal (the paper's Stage II protocol).

    The route is the package's FMM path on the static map from the robot's position to the
    next waypoint, with ``margin`` m of clearance beyond the footprint (retried with 0 when no
    path keeps it); the nominal local goal is the route point ``rho`` m of arc length ahead of
    the robot's projection on the route (the waypoint itself when it is nearer).

    Global re-planning (as a ROS navigation stack's global planner does): the route is planned
    again from the robot's position when the robot is more than ``replan_offset`` m from it
    (a local method that left the route for a shortcut, or a dead end), or when its progress
    along the route has grown by less than ``stall_distance`` m in ``replan_stall`` s; at most
    once every ``replan_period`` s. 0 switches a trigger off. Every method gets the same.

    ``line_of_sight``: the local goal is the farthest route point within ``rho`` whose straight
    segment from the robot the footprint can sweep on the static map (checked every
    ``SIGHT_STEP`` m of route and of segment); the rho point itself when none is (the
    paper's protocol is ``false``: the rho point always). Where the route bends round an
    obstacle the rho point lies behind it, and a local planner steered straight at it
    wanders in the pocket in front (docs/evaluation.md).
    """

    rho: float = setting(3.0, ge=0.1, le=50, unit="m")
    line_of_sight: bool = True
    margin: float = setting(0.05, ge=0, le=1, unit="m")
    replan_offset: float = setting(0.5, ge=0, le=100, unit="m")
    replan_stall: float = setting(5.0, ge=0, le=1000, unit="s")
    stall_distance: float = setting(0.25, ge=0, le=100, unit="m")
    replan_period: float = setting(1.0, ge=0, le=1000, unit="s")

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class EpisodeConfig:
    """How episodes are drawn and judged.

    Each episode starts at a free pose and visits ``waypoints`` goals in order; consecutive
    points are ``min_distance``..``max_distance`` m apart (straight line) and at least
    ``clearance`` m clear of obstacles beyond the footprint. A waypoint counts as reached
    within ``goal_tol`` m. ``time_limit`` (s): 0 = ``time_factor`` x (route length / v_max) +
    ``time_slack``; the episode is a timeout past it. ``episodes_per_world``: consecutive
    episodes share a world (the BARN suite cycles through its worlds instead).
    """

    waypoints: int = setting(1, ge=1, le=100)
    min_distance: float = setting(6.0, ge=0, le=1000, unit="m")
    max_distance: float = 10.0  # in [min_distance, 1000] m
    clearance: float = setting(0.1, ge=0, le=10, unit="m")
    goal_tol: float = setting(0.5, ge=0.01, le=10, unit="m")
    time_limit: float = setting(0.0, ge=0, le=10_000, unit="s")
    time_factor: float = setting(3.0, ge=1, le=100)
    time_slack: float = setting(20.0, ge=0, le=10_000, unit="s")
    episodes_per_world: int = setting(1, ge=1, le=MAX_EPISODES)

    def __post_init__(self) -> None:
        check_settings(self)
        check_range(self.max_distance, "max_distance", self.min_distance, 1000, unit="m")


@dataclass(frozen=True)
class WorldConfig:
    """Which worlds a suite runs in. ``family``: a registered world family (its ``params``,
    e.g. the paper recipe's ``random_dense``), ``hall`` (this package's 20 x 10 m crowd
    building, :class:`~autopath_data.evaluate.suites.HallConfig`), or ``barn`` (the 300 real
    BARN worlds; ``barn_worlds`` = ``test``: the challenge's 50 test worlds, ``all``: 300).
    World seeds come from an evaluation stream of the suite seed, disjoint from every
    ``autopath-gen`` run's world seeds (``--train-data`` checks it against a dataset)."""

    family: str = "random_dense"
    params: dict[str, Any] = field(default_factory=dict)
    resolution: float = setting(0.04, ge=0.005, le=0.5, unit="m")
    barn_worlds: Literal["test", "all"] = setting("test", choices=("test", "all"))

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class TrackerConfig:
    """Pure-pursuit tracking of a path or trajectory (planner methods and the oracle).

    The carrot is the point ``clip(v * lookahead_time, lookahead_min, lookahead_max)`` m of
    arc length ahead on the tracked path; ``omega = 2 v sin(alpha) / L`` with alpha its
    bearing; beyond ``turn_in_place`` rad of bearing the robot stops and turns
    (``omega = k_turn * alpha``). The speed is the planned trajectory's speed
    ``speed_preview`` s ahead (planner) or the oracle's. A planned trajectory starts at the
    robot's speed with no tangential acceleration (the planner's initial conditions), so its
    speed one period (0.1 s) ahead is the robot's own, and pursuit's ``cos(alpha)`` then only
    lowers it: read there, the robot never sped up (static-dense mean speed 0.33 m/s against
    0.40 m/s with the 0.5 s preview, docs/evaluation.md); the robot's ``acc_max`` still bounds
    the change per period.

    ``shield`` (m, planner methods; 0 = off): the command is checked against the scan before
    it is sent. The robot's arc under it (after the robot's limits: one period at that speed,
    then braking at ``acc_max`` to a stop, at the same curvature) must keep the footprint more
    than ``shield`` m from every LiDAR point, or at least no closer than it is now; otherwise
    the robot stops (within its acceleration) and turns towards the carrot instead. The
    planned trajectory is holonomic near standstill (it may leave sideways); the unicycle
    cannot, and pursuit's forward creep then pressed it into obstacles it was trying to
    turn away from (docs/evaluation.md).

    ``rollout`` (planner methods): the planner measures its gaps to the predicted pedestrians
    on where this tracker and the robot's limits would take the robot along each candidate
    (:class:`~autopath_data.evaluate.robot.PursuitRollout`, the planner's ``executor``)
    instead of on the candidate itself. Off: it made no measurable difference in crowd55
    (docs/evaluation.md)."""

    speed_preview: float = setting(0.5, gt=0, le=10, unit="s")
    lookahead_time: float = setting(0.8, gt=0, le=10, unit="s")
    lookahead_min: float = setting(0.25, ge=0.01, le=10, unit="m")
    lookahead_max: float = 0.8  # in [lookahead_min, 10] m
    turn_in_place: float = setting(1.0, ge=0.05, le=3.2, unit="rad")
    k_turn: float = setting(2.5, gt=0, le=100)
    shield: float = setting(0.005, ge=0, le=1, unit="m")
    rollout: bool = False

    def __post_init__(self) -> None:
        check_settings(self)
        check_range(self.lookahead_max, "lookahead_max", self.lookahead_min, 10, unit="m")


@dataclass(frozen=True)
class OracleConfig:
    """The oracle: pure pursuit on the global FMM route with full map knowledge (an upper
    bound on what the static map allows, not a competitor). Its carrot is ``lookahead`` m
    ahead (the tracker's other settings apply); it slows down in turns (``v <= 0.8 omega_max /
    curvature``, the curvature of the route's next metre over 0.2 m chords) and near
    obstacles (closer than ``slow_clearance`` m: speed down to 30 %, carrot down to 40 %,
    linearly in the clearance, which it reads off the map), and, knowing every
    pedestrian, brakes linearly to a stop when one is within ``brake_distance`` m (beyond
    both discs) inside ``brake_cone`` rad of its heading. It stays put when the route is
    unreachable."""

    lookahead: float = setting(0.3, ge=0.05, le=10, unit="m")
    slow_clearance: float = setting(0.15, ge=0.001, le=10, unit="m")
    brake_distance: float = setting(0.8, ge=0, le=10, unit="m")
    brake_cone: float = setting(1.0, ge=0, le=3.2, unit="rad")

    def __post_init__(self) -> None:
        check_settings(self)


def _weight(default: float):
    """A weight of the DWA score: ``setting(default, ge=0, le=1000)``."""
    return setting(default, ge=0, le=1000)


@dataclass(frozen=True)
class DwaConfig:
    """The Dynamic Window Approach (Fox, Burgard, Thrun 1997; the BARN challenge's baseline).

    Each cycle samples ``v_samples`` x ``omega_samples`` velocities in the window reachable
    within one control period, rolls each out for ``horizon`` s as an exact arc, discards
    those passing within ``safety`` m of a LiDAR point (beyond the footprint; or, when the
    robot is already closer than that, nearer than it is now) and scores the rest (lower is
    better): ``w_goal`` x distance of the rollout's end to its goal, the route point
    ``lookahead`` m ahead of the robot's projection (m)
    + ``w_path`` x its distance to the global route (m) + ``w_heading`` x its end heading
    error to the local goal (rad) + ``w_clearance`` x max(0, ``clearance_ref`` - clearance)
    / clearance_ref + ``w_speed`` x (v_max - v) / v_max. LiDAR points beyond ``max_range`` m
    are ignored.
    """

    horizon: float = setting(1.5, ge=0.1, le=20, unit="s")
    lookahead: float = setting(1.0, ge=0.1, le=50, unit="m")
    v_samples: int = setting(7, ge=2, le=101)
    omega_samples: int = setting(21, ge=2, le=201)
    safety: float = setting(0.03, ge=0, le=1, unit="m")
    max_range: float = setting(5.0, ge=0.5, le=100, unit="m")
    clearance_ref: float = setting(0.5, gt=0, le=10, unit="m")
    w_goal: float = _weight(1.0)
    w_path: float = _weight(0.6)
    w_heading: float = _weight(0.2)
    w_clearance: float = _weight(0.6)
    w_speed: float = _weight(0.4)

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class OutputConfig:
    """What a run writes besides the numbers: a picture per episode (``pictures``), an
    animated GIF of ``gifs`` chosen episodes (failures first, then successes, lowest index
    first) drawing every ``gif_stride``-th control step."""

    pictures: bool = True
    gifs: int = setting(2, ge=0, le=1000)
    gif_stride: int = setting(2, ge=1, le=100)

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class EvalSuiteConfig:
    """One evaluation run: ``episodes`` episodes of ``suite`` from ``seed`` with ``method``.

    ``planner``: keys of the planner's ``PlannerConfig`` (its ``method`` is set from
    ``method``). ``barn_speed`` (m/s): the speed in the BARN score's t_opt = reference path
    length / barn_speed (the challenge's 2 m/s).
    """

    suite: str = setting("static-dense", choices=SUITES)
    method: str = setting("dwa", choices=METHODS)
    seed: int = setting(0, ge=0, lt=MAX_SEED)
    episodes: int = setting(100, ge=1, le=MAX_EPISODES)
    world: WorldConfig = field(default_factory=WorldConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    crowd: CrowdConfig = field(default_factory=CrowdConfig)
    route: RouteConfig = field(default_factory=RouteConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    dwa: DwaConfig = field(default_factory=DwaConfig)
    oracle: OracleConfig = field(default_factory=OracleConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    planner: dict[str, Any] = field(default_factory=dict)
    barn_speed: float = setting(2.0, gt=0, le=100, unit="m/s")

    def __post_init__(self) -> None:
        check_settings(self)
        check(isinstance(self.planner, dict), "planner", "must be a table")
        check("method" not in self.planner, "planner.method", "is set by the method flag")

    @property
    def planner_method(self) -> str | None:
        """The planner's method for this run's method flag (None: a classical method)."""
        return PLANNER_METHODS[self.method]

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    def digest(self) -> str:
        """SHA-256 (16 hex) of everything that decides the episodes' numbers (the output
        settings excluded): a resumed run must match it."""
        d = self.to_dict()
        d.pop("output", None)
        d.pop("episodes", None)  # more episodes extend a run; each one depends on its index
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


HALL = "hall"
SUITE_PRESETS: dict[str, dict[str, Any]] = {
    "static-dense": {
        "world": {"family": "random_dense", "params": {}},
        "crowd": {"pedestrians": 0},
    },
    "crowd35": {
        "world": {"family": HALL, "params": {}},
        "crowd": {"pedestrians": 35},
    },
    "crowd55": {
        "world": {"family": HALL, "params": {}},
        "crowd": {"pedestrians": 55},
    },
    "barn": {
        "world": {"family": "barn", "params": {}},
        "crowd": {"pedestrians": 0},
        "episode": {"goal_tol": 1.0, "time_limit": 100.0},
    },
}


def suite_preset(name: str) -> dict[str, Any]:
    """The config tables a suite starts from (a copy; :mod:`.suites` says what they mean)."""
    if name not in SUITE_PRESETS:
        raise ConfigError("suite", f"must be one of {sorted(SUITE_PRESETS)}, got {name!r}")
    return copy.deepcopy(SUITE_PRESETS[name])


def _merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` deep-updated with ``extra`` (tables merged key by key, other values replaced)."""
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(dict(v) if isinstance(v, Mapping) else v)
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of an evaluation TOML file; ConfigError naming the file when unreadable."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(p), f"not valid TOML: {e}") from None
    except UnicodeDecodeError:
        raise ConfigError(str(p), "not a text TOML file") from None


def load_suite_config(
    suite: str | None = None,
    toml: str | Path | Mapping[str, Any] | None = None,
    overrides: Iterable[str] = (),
    **flags: Any,
) -> EvalSuiteConfig:
    """The validated config: ``suite``'s preset, then ``toml`` (a file or a mapping), then
    ``overrides`` (``a.b=value``), then the non-None ``flags`` (top-level keys such as
    ``method``, ``seed``, ``episodes``). The suite comes from ``suite``, else the TOML's
    ``suite`` key, else ``static-dense``."""
    data = dict(read_toml(toml)) if isinstance(toml, (str, Path)) else dict(toml or {})
    data = apply_overrides(data, overrides)
    name = suite or data.get("suite") or "static-dense"
    if name not in SUITES:
        raise ConfigError("suite", f"must be one of {list(SUITES)}, got {name!r}")
    merged = _merge(suite_preset(name), data)
    merged["suite"] = name
    for k, v in flags.items():
        if v is not None:
            merged[k] = v
    return build(EvalSuiteConfig, merged)


def config_from_dict(data: Mapping[str, Any]) -> EvalSuiteConfig:
    """An :class:`EvalSuiteConfig` from its ``to_dict()`` form (a run's ``config.json``)."""
    return build(EvalSuiteConfig, dict(data))


def replace(cfg: EvalSuiteConfig, **changes: Any) -> EvalSuiteConfig:
    """``dataclasses.replace`` for the config (validated again)."""
    return dataclasses.replace(cfg, **changes)
