"""Typed settings of the online planner: the platform constraint set K, the optimiser, the
selection cost, the Bern-Samp baseline, and the whole planner (``PlannerConfig``).

Units: metres, seconds, radians. Frames: the planner works in the robot frame F_r (origin at
the robot, x along its heading) and reports in the world frame.

``PlannerConfig.from_toml(path)`` / ``from_dict(table)`` build a config the way recipes are
built (unknown keys, wrong types and out-of-range values raise one :class:`ConfigError`
naming the dotted field). ``profile = "turtlebot" | "quadruped"`` picks the platform defaults
(:data:`PROFILES`); a ``[platform]`` table overrides single values of that profile::

    method = "autopath"
    profile = "quadruped"
    [platform]
    v_max = 0.8
    [optimizer]
    inner = 13
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from autopath_data.canonical.config import CanonicalConfig
from autopath_data.config import build, check, check_settings, fraction, setting, to_dict
from autopath_data.errors import ConfigError
from autopath_data.planner.motion import MotionConfig

METHODS = ("autopath", "bern-samp", "ng-only", "mean")
MAX_CONFIG_BYTES = 1 << 20  # a planner config is a small text file
MAX_CANDIDATES = 4096
MAX_POINTS = 1000


@dataclass(frozen=True)
class PlatformConfig:
    """The platform-dependent constraint set K (paper Sec. III-E).

    ``drive``: ``"diff"`` (differential drive: the trajectory starts along the heading with the
    robot's speed) or ``"omni"`` (same equality constraints; documented for a legged base).
    ``v_max`` / ``a_max``: bounds on |velocity| (m/s) and |acceleration| (m/s^2) at every
    trajectory point; ``v_nominal``: the cruise speed the selection cost prefers (m/s).
    ``semi_axes`` (a, b): the footprint's semi-axes (m, along the robot's x and y at planning
    time); every scan point is inflated to the ellipse with semi-axes ``semi_axes + margin``
    and the robot centre must stay outside it. ``footprint_radius`` (m): the clearance reported
    is the centre's distance to the nearest scan point minus this.
    """

    name: str = "turtlebot"
    drive: Literal["diff", "omni"] = setting("diff", choices=("diff", "omni"))
    v_max: float = setting(0.5, gt=0, le=20, unit="m/s")
    a_max: float = setting(1.0, gt=0, le=100, unit="m/s^2")
    v_nominal: float = setting(0.45, gt=0, le=20, unit="m/s")
    semi_axes: tuple[float, float] = setting((0.2, 0.2), gt=0, le=5, unit="m")
    # 0.05: with 0.03, pure pursuit's corner cutting left the robot within millimetres of
    # obstacles (2 static collisions and 3 timeouts in 100 static-dense episodes, against
    # 0 and 3 with 0.05; docs/evaluation.md)
    margin: float = setting(0.05, ge=0, le=5, unit="m")
    footprint_radius: float = setting(0.2, ge=0, le=5, unit="m")

    def __post_init__(self) -> None:
        check_settings(self)
        check(
            self.v_nominal <= self.v_max,
            "v_nominal",
            f"must be <= v_max ({self.v_max}), got {self.v_nominal}",
        )

    @property
    def inflation(self) -> tuple[float, float]:
        """Semi-axes (m) of the inflated obstacle ellipse: ``semi_axes + margin``."""
        return (self.semi_axes[0] + self.margin, self.semi_axes[1] + self.margin)


#: Platform profiles: two configs of one optimiser. TurtleBot2-like diff drive (paper: v_max
#: 0.5 m/s, 0.2 m disc as in the dataset); a Go2-like quadruped (0.70 x 0.31 m body, so
#: semi-axes 0.35 x 0.16 m, faster and more agile).
PROFILES: dict[str, PlatformConfig] = {
    "turtlebot": PlatformConfig(),
    "quadruped": PlatformConfig(
        name="quadruped",
        drive="omni",
        v_max=1.0,
        a_max=2.0,
        v_nominal=0.8,
        semi_axes=(0.35, 0.16),
        margin=0.05,
        footprint_radius=0.16,
    ),
}


@dataclass(frozen=True)
class OptimizerConfig:
    """The PRIEST-like refinement (facts from PRIEST's code: batch 110, 80 elites, temperature
    0.9, smoothing 0.7; the paper: 2 outer x 13 inner iterations).

    ``outer``: CEM iterations, each a projection of ``inner`` alternating steps followed by an
    elite update; ``elites``: the batch members (lowest residual) that form the elite set;
    ``temperature``: the CEM weights ``exp(-(cost - min) / temperature)``; ``smoothing``: the
    new mean / covariance are ``(1 - s) * old + s * elite estimate``; ``upsample``: the CEM
    draws ``upsample * (batch - elites)`` coefficient vectors and keeps the ``batch - elites``
    with the smallest obstacle penalty (PRIEST draws 30x; 10x here, see docs/planner.md).
    ``rho_proj`` / ``rho_obs`` / ``rho_ineq``: the projection's weights on the seed, on the
    obstacle targets and on the velocity / acceleration targets (one fixed KKT matrix).
    ``obstacle_tol`` (m), ``speed_tol`` (m/s), ``accel_tol`` (m/s^2): a refined trajectory is
    feasible when no point is deeper than ``obstacle_tol`` inside an inflated scan point and
    the limits hold within these tolerances. ``escape``: when the robot itself is already
    deeper than ``obstacle_tol`` inside an inflated scan point (tracking error near an
    obstacle, or a start in a pinch), the tolerance becomes that depth: a trajectory may stay
    as close as the robot is now but not come closer, and from ``escape_time`` s on it must be
    back within ``obstacle_tol``, so the planner drives out instead of declaring every
    trajectory infeasible and stopping for good (off: the fixed tolerance).
    ``voxel`` (m): scan points are thinned to one per
    ``voxel`` cell (0: all points) for the optimiser, and the feasible ones are confirmed
    against every point; ``obstacle_range`` (m): points farther away are ignored.
    ``blind_range`` (m): how far the robot centre may move into the LiDAR's blind sector
    (behind a 270 deg scanner): virtual scan points close it on an arc of radius
    ``blind_range`` + the larger inflated semi-axis, so no trajectory runs into unseen space
    behind the robot (0: off, the blind sector counts as free). ``visibility``: a feasible
    trajectory must also stay where the scan sees: no point farther than the beam ranges
    around its bearing (min-filtered over ``visibility_window_deg``), i.e. none behind an
    obstacle's seen surface; the projection pulls such points back in front of it.
    """

    outer: int = setting(2, ge=0, le=100)
    inner: int = setting(13, ge=1, le=1000)
    elites: int = setting(80, ge=1, le=MAX_CANDIDATES)
    temperature: float = setting(0.9, gt=0, le=1e6)
    smoothing: float = fraction(0.7)
    upsample: int = setting(10, ge=1, le=1000)
    rho_proj: float = setting(1.0, gt=0, le=1e6)
    rho_obs: float = setting(1.0, ge=0, le=1e6)
    rho_ineq: float = setting(1.0, ge=0, le=1e6)
    obstacle_tol: float = setting(0.02, ge=0, le=1, unit="m")
    speed_tol: float = setting(0.02, ge=0, le=10, unit="m/s")
    accel_tol: float = setting(0.1, ge=0, le=100, unit="m/s^2")
    voxel: float = setting(0.05, ge=0, le=1, unit="m")
    obstacle_range: float = setting(5.0, gt=0, le=100, unit="m")
    escape: bool = True
    escape_time: float = setting(1.0, gt=0, le=60, unit="s")
    blind_range: float = setting(0.1, ge=0, le=100, unit="m")
    visibility: bool = True
    visibility_window_deg: float = setting(10.0, ge=0, le=360, unit="deg")

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class CostConfig:
    """The selection cost (also the CEM's elite cost) of a refined trajectory, lower is better:

    ``goal * |p(T) - g| / rho  +  smooth * mean |a|^2 / a_max^2  +  clearance * mean(max(0,
    1 - c_t / safe_distance))  +  speed * mean((|v| - v_nominal) / v_nominal)^2  +  residual *
    r / sqrt(N)  +  unseen * (fraction of points the scan did not see)  +  consistency *
    mean_t |p_t - q_t| / rho``, with g the nominal local goal, rho its (clipped) range, c_t
    the clearance (m) of point t, r the projection residual (m; the distance still to go to
    the constraint set), N the points, q the last cycle's plan at the same absolute times
    (:func:`~autopath_data.planner.select.plan_deviation`; 0 = the cycles are independent).
    """

    goal: float = setting(1.0, ge=0, le=1e6)
    smooth: float = setting(0.05, ge=0, le=1e6)
    clearance: float = setting(0.5, ge=0, le=1e6)
    safe_distance: float = setting(0.3, gt=0, le=10, unit="m")
    speed: float = setting(0.1, ge=0, le=1e6)
    residual: float = setting(1.0, ge=0, le=1e6)
    unseen: float = setting(2.0, ge=0, le=1e6)
    consistency: float = setting(0.0, ge=0, le=1e6)

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class BernSampConfig:
    """The Bern-Samp baseline (paper Sec. IV-C): order-10 Bernstein coefficients of the straight
    segment (0, 0) -> nominal goal, end points fixed, the inner ones perturbed by Gaussian noise
    correlated across control-point indices (RBF kernel of ``length_scale`` indices), with
    standard deviations ``tangent`` and ``normal`` times the goal range (larger normal)."""

    tangent: float = setting(0.08, ge=0, le=10)
    normal: float = setting(0.35, ge=0, le=10)
    length_scale: float = setting(2.0, gt=0, le=100)

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class PlannerConfig:
    """The whole planner (paper Sec. III-E, simulation settings by default).

    ``method``: ``"autopath"`` (K goals, prior samples, refinement), ``"bern-samp"`` (no prior:
    Bernstein perturbations, same refinement), ``"ng-only"`` (K = 1: all samples for the nominal
    goal), ``"mean"`` (the prior's mean path for the nominal goal, no sampling, no optimiser;
    executed at ``v_nominal``). ``goals``: K provisional goals on the circle of radius rho;
    ``candidates``: the batch (110); ``horizon`` (s) and ``points``: the trajectory's time grid;
    ``seed_timing``: how a decoded path becomes a seed trajectory, ``"horizon"`` (the paper's t_i =
    T s_i / S: the whole path over the horizon) or ``"nominal"`` (default: its first ``min(S,
    v_nominal T)`` m over the horizon, so no seed is faster than ``v_nominal``; a 3.6 m path over 4
    s asks 0.9 m/s of a 0.5 m/s robot, and the projection then returns trajectories far shorter than
    the speed limit allows, docs/planner.md); ``retime``: the chosen trajectory is driven along its
    own path at ``v_nominal`` (its own speed where faster; :func:`~.select.retime_along`) when that
    gets farther and passes the same static, visibility and mover checks (the projection returns
    trajectories slower than their seeds); ``order``: the Bernstein order (10); ``path_points``:
    points per decoded path. ``on_infeasible``: what ``plan`` returns when no refined trajectory is
    feasible: ``"stop"`` (brake at a_max along the current velocity), ``"least_violating"`` (the
    candidate with the smallest residual) or ``"keep_last"`` (the previous plan, shifted in time, if
    it is still feasible against the new scan; else stop); ``feasible`` is False in every case. The
    ``"mean"`` method always returns the mean path (the paper's ablation executes it without
    optimisation); its ``feasible`` says whether it clears the inflated scan points and the seen
    space. ``profile`` names the platform (:data:`PROFILES`) whose constraint set ``platform`` is
    when not given (``from_dict`` merges a partial ``[platform]`` table onto the profile's values).
    ``motion``: moving obstacles tracked over the scans and predicted at constant velocity or by
    the social force model (:mod:`.motion`). ``canonical``: the dataset's canonical parameters
    (window, codec, LiDAR, action manifold, rho range). ``seed``: the root of every draw (cycle c
    draws from ``default_rng([seed, c])`` unless ``plan(seed=...)``).
    """

    method: Literal["autopath", "bern-samp", "ng-only", "mean"] = setting(
        "autopath", choices=METHODS
    )
    profile: str = "turtlebot"
    goals: int = setting(20, ge=1, le=360)
    candidates: int = setting(110, ge=1, le=MAX_CANDIDATES)
    horizon: float = setting(4.0, gt=0, le=60, unit="s")
    points: int = setting(50, ge=4, le=MAX_POINTS)
    order: int = setting(10, ge=2, le=20)
    path_points: int = setting(64, ge=4, le=MAX_POINTS)
    on_infeasible: Literal["stop", "least_violating", "keep_last"] = setting(
        "stop", choices=("stop", "least_violating", "keep_last")
    )
    seed_timing: Literal["nominal", "horizon"] = setting("nominal", choices=("nominal", "horizon"))
    retime: bool = False
    seed: int = setting(0, ge=0, le=2**63 - 1)
    # None until __post_init__ fills in the profile's (typed as the dataclass so that a bad
    # [platform] value's error names its own field, platform.v_max, ...)
    platform: PlatformConfig = None  # type: ignore[assignment]
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    bern_samp: BernSampConfig = field(default_factory=BernSampConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    canonical: CanonicalConfig = field(default_factory=CanonicalConfig)

    def __post_init__(self) -> None:
        check_settings(self)
        check(
            self.profile in PROFILES,
            "profile",
            f"unknown profile {self.profile!r} (known: {', '.join(PROFILES)})",
        )
        if self.platform is None:  # the profile's constraint set
            object.__setattr__(self, "platform", PROFILES[self.profile])
        check(
            self.points > self.order,
            "points",
            f"must exceed the Bernstein order ({self.order}) for a least-squares fit, "
            f"got {self.points}",
        )
        if self.method in ("autopath", "ng-only", "bern-samp") and self.optimizer.outer > 0:
            check(
                self.optimizer.elites < self.candidates,
                "optimizer.elites",
                f"must be < candidates ({self.candidates}), got {self.optimizer.elites}",
            )
        check(
            self.goals <= self.candidates,
            "goals",
            f"must be <= candidates ({self.candidates}), got {self.goals}",
        )

    @property
    def effective_goals(self) -> int:
        """K actually used: ``goals`` for autopath, 1 for ng-only, mean and bern-samp."""
        return self.goals if self.method == "autopath" else 1

    @property
    def effective_candidates(self) -> int:
        """The batch actually used: 1 for the mean path, else ``candidates``."""
        return 1 if self.method == "mean" else self.candidates

    def replace(self, **changes: Any) -> PlannerConfig:
        """A copy with top-level fields changed (validated again)."""
        return replace(self, **changes)

    def to_table(self) -> dict[str, Any]:
        """Plain TOML/JSON-able data (every default filled in)."""
        return to_dict(self)

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_dict(cls, table: Mapping[str, Any] | None, field: str = "") -> PlannerConfig:
        """Build from a (TOML) mapping; ``profile`` picks the platform defaults that a
        ``[platform]`` table then overrides key by key."""
        data = dict(table or {})
        prefix = f"{field}." if field else ""
        profile = data.get("profile", "turtlebot")
        if not isinstance(profile, str) or profile not in PROFILES:
            raise ConfigError(
                f"{prefix}profile",
                f"unknown profile {profile!r} (known: {', '.join(PROFILES)})",
            )
        plat = data.get("platform", {})
        if isinstance(plat, Mapping):
            data["platform"] = {**to_dict(PROFILES[profile]), **dict(plat)}
        return build(cls, data, field=field)

    @classmethod
    def from_toml(cls, path: str | Path) -> PlannerConfig:
        """Read a planner TOML file; ConfigError("planner", ...) names an unreadable file."""
        return cls.from_dict(read_table(path))


def read_table(path: str | Path) -> dict[str, Any]:
    """The raw table of a planner TOML file (ConfigError("planner", ...) when the file is
    missing, unreadable, too large, not UTF-8 or not TOML)."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as e:
        raise ConfigError("planner", f"cannot read {p}: {e.strerror or e}") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError("planner", f"{p} is larger than {MAX_CONFIG_BYTES:_} bytes")
    try:
        table = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError("planner", f"{p} is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else "parse error"
        raise ConfigError("planner", f"{p} is not valid TOML: {first}") from None
    return table


def rho_range(config: PlannerConfig) -> tuple[float, float]:
    """(rho_min, rho_max) m: the dataset's goal-range interval the prior was trained on."""
    c = config.canonical
    return float(c.rho_min), float(c.rho_max)
