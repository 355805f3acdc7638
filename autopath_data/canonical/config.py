"""Typed settings of the canonical transform: window, SDF codec, LiDAR, local goal, rules.

Frames: the canonical frame F_s has its origin at the robot and its x axis towards the local
goal (``goal_aligned=True``, the paper) or along the robot heading (``goal_aligned=False``,
the "w.o. GACSR" ablation). Units: metres, radians (the LiDAR's angles are in degrees).

Grid convention: the window ``(xmin, ymin, xmax, ymax)`` is tiled by ``grid = (ny, nx)``
square cells; a value belongs to the cell *centre* ``x_i = xmin + (i + 0.5) * cell``,
``y_j = ymin + (j + 0.5) * cell`` and arrays are ``[ny, nx]`` (row = y, like ``World``).
With the defaults the centres are 0.02 .. 4.18 m in x and -2.08 .. 2.08 m in y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from autopath_data.canonical.action import PolarActionSpace
from autopath_data.config import check, check_range, check_ranges, check_settings, setting, to_dict

# Bounds (docs/reliability.md, "Bounded inputs").
MAX_POSES_PER_PATH = 10**4
MAX_GRID_SIDE = 1024  # canonical SDF cells per side
MAX_WINDOW = 100.0  # m, |window coordinates|


@dataclass(frozen=True)
class SdfCodec:
    """uint8 SDF quantiser: ``code = round((clip(d, lo, hi) - lo) / quantum)``.

    ``decode(code) = lo + quantum * code`` (float32 m). Round trip error <= quantum / 2 inside
    [lo, hi]; values outside are clipped first. Defaults: 250 levels over [-0.5, 2.0] m.
    """

    lo: float = setting(-0.5, ge=-100, le=100, unit="m")
    hi: float = setting(2.0, ge=-100, le=100, unit="m")
    quantum: float = setting(0.01, gt=0, le=100, unit="m")

    def __post_init__(self) -> None:
        check_settings(self)
        check(self.hi > self.lo, "hi", f"must be > lo ({self.lo}), got {self.hi}")
        levels = (self.hi - self.lo) / self.quantum
        check(levels <= 255 + 1e-9, "quantum", f"(hi - lo) / quantum = {levels:.1f} > 255 levels")
        check(
            abs(levels - round(levels)) < 1e-6,
            "quantum",
            f"(hi - lo) / quantum must be an integer, got {levels}",
        )

    @property
    def levels(self) -> int:
        """The largest code (hi's code)."""
        return int(round((self.hi - self.lo) / self.quantum))

    def encode(self, d: np.ndarray) -> np.ndarray:
        """Signed distances (m, any shape; NaN not allowed) to uint8 codes."""
        q = np.clip(np.asarray(d, dtype=np.float32), self.lo, self.hi)  # a float32 copy
        q -= np.float32(self.lo)
        q *= np.float32(1.0 / self.quantum)
        np.rint(q, out=q)
        return q.astype(np.uint8)

    def decode(self, code: np.ndarray) -> np.ndarray:
        """uint8 codes to float32 signed distances (m)."""
        c = np.asarray(code).astype(np.float32)
        return np.float32(self.lo) + np.float32(self.quantum) * c


@dataclass(frozen=True)
class LidarConfig:
    """A planar LiDAR. Beam k looks at ``-fov/2 + (k + 0.5) * resolution`` (deg), robot frame.

    Default: the TurtleBot2 Hokuyo, 270 deg at 0.25 deg = 1080 beams, 0.1 .. 30 m. ``noise_std``
    (m) adds Gaussian range noise and ``dropout`` is the chance that a beam returns nothing.
    """

    fov_deg: float = setting(270.0, gt=0, le=360, unit="deg")
    resolution_deg: float = setting(0.25, ge=0.01, le=360, unit="deg")
    range_min: float = setting(0.1, ge=0, le=100, unit="m")
    range_max: float = setting(30.0, gt=0, le=1000, unit="m")
    noise_std: float = setting(0.0, ge=0, le=10, unit="m")
    dropout: float = setting(0.0, ge=0, lt=1)

    def __post_init__(self) -> None:
        check_settings(self)
        k = self.fov_deg / self.resolution_deg
        check(
            abs(k - round(k)) < 1e-6 and round(k) >= 1,
            "resolution_deg",
            f"fov_deg / resolution_deg must be a whole number of beams, got {k}",
        )
        check(
            self.range_max > self.range_min,
            "range_max",
            f"must be > range_min ({self.range_min}), got {self.range_max}",
        )

    @property
    def beams(self) -> int:
        """Number of beams: fov / resolution (1080 by default)."""
        return int(round(self.fov_deg / self.resolution_deg))

    def angles(self) -> np.ndarray:
        """Beam angles [B] (rad), robot frame: ``-fov/2 + (k + 0.5) * resolution``, k = 0 .. B-1.

        Beams are centred in their angular bins, so a 360 deg scan has no duplicate beam.
        """
        k = np.arange(self.beams) + 0.5
        return np.radians(-0.5 * self.fov_deg + self.resolution_deg * k)


def _default_action() -> PolarActionSpace:
    return PolarActionSpace()


@dataclass(frozen=True)
class CanonicalConfig:
    """Everything the pose -> (sdf, rho, prev_action, action) transform needs.

    ``rho_max`` defaults to the manifold's reach ``n / (n + 1) * r_max`` (3.43 m for n = 6,
    r_max = 4): the expert segment to the local goal is encoded whole, its last control point
    at the goal, and r_n <= n / (n + 1) r_max bounds how far that can be. A larger ``rho_max``
    is allowed; segments longer than the reach are then out of manifold (``too_long``).
    ``out_of_manifold``: ``"reject"`` drops the pose (counted by reason); ``"clip"`` keeps it
    with a flag bit (too long: the segment is cut at the reach; outside the cone: the angles
    are clipped; poor fit: kept as fitted). The fit is poor when the mean / max distance
    between decoded and expert points exceeds ``fit_tol_mean`` / ``fit_tol_max`` (m).
    ``fit_iterations`` / ``fit_rounds``: the encoder's LM steps and its re-pairing rounds for
    poorly fitted segments (``PolarActionSpace.encode``).
    The path tangent at a pose is the direction of
    ``path(s + heading_delta) - path(s - heading_delta)`` (ends clamped to the path).
    ``heading``: how the robot's yaw at a pose is drawn (the stored ``pose`` yaw, the yaw the
    LiDAR is cast from; F_s stays goal-aligned, so only the scan depends on it):
    ``"tangent"`` (default) the tangent, plus von Mises noise of scale ``heading_spread``
    (rad, concentration 1 / spread^2; 0 = exactly the tangent, no draw); ``"uniform"``
    U[-pi, pi); ``"mixture"`` the (noisy) tangent with probability ``heading_tangent_weight``,
    else uniform.
    ``check_actions``: decode every kept action, place it in the world (pose, frame yaw) and
    sweep the footprint along it with the path validator's fcl check; a colliding one is
    rejected (``action_collision``). Off by default (the datasets of before).
    ``reject_featureless``: drop a pose whose SDF window shows (almost) nothing: at most
    ``featureless_fraction`` of its cells below the codec's top code (0: every cell at ``hi``,
    the ``featureless`` measure of ``autopath-data stats``); counted as ``featureless``.
    ``goal_direction``: store ``samples/goal_direction``, (cos, sin) of the local goal's bearing
    in F_s ((1, 0) when goal-aligned), a state input of the model (the "w/o goal alignment"
    ablation's goal). ``action_frame``: the polar action's angles theta_i are measured from F_s's
    x axis (``"frame"``, default) or from the local goal's bearing in F_s (``"goal"``: the cone
    [theta_min, theta_max] is centred on the goal wherever it lies, so no goal behind the robot
    is rejected; decode, then rotate by ``goal_direction``). With ``goal_aligned`` both are the
    same frame. ``"goal"`` without ``goal_aligned`` needs ``goal_direction`` (docs/canonical.md).
    ``dedupe_radius`` (m, 0 = off): in the pipeline, a path whose pose lies within this distance
    of a pose already kept in the same work unit, with a frame yaw within ``dedupe_angle``
    (rad), is dropped and redrawn (``duplicate_pose``): paths to one goal converge, and their
    poses there give the same window.
    """

    window: tuple[float, float, float, float] = (0.0, -2.1, 4.2, 2.1)
    grid: tuple[int, int] = (105, 105)
    codec: SdfCodec = field(default_factory=SdfCodec)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    mode: Literal["lidar", "map"] = "lidar"
    goal_aligned: bool = True
    action: PolarActionSpace = field(default_factory=_default_action)
    spline_count: int = 32
    fit_iterations: int = 6
    fit_rounds: int = 5
    fit_tol_mean: float = 0.02
    fit_tol_max: float = 0.05
    rho_min: float = 0.8
    rho_max: float | None = None
    poses_per_path: int = 2
    out_of_manifold: Literal["reject", "clip"] = "reject"
    heading_delta: float = 0.05
    min_path_length: float = 0.1
    heading: Literal["tangent", "uniform", "mixture"] = "tangent"
    heading_spread: float = 0.0
    heading_tangent_weight: float = 0.5
    check_actions: bool = False
    reject_featureless: bool = False
    featureless_fraction: float = 0.0
    goal_direction: bool = False
    action_frame: Literal["frame", "goal"] = "frame"
    dedupe_radius: float = 0.0
    dedupe_angle: float = 0.1

    def __post_init__(self) -> None:
        for i, v in enumerate(self.window):
            check_range(v, f"window[{i}]", -MAX_WINDOW, MAX_WINDOW, unit="m")
        for i, v in enumerate(self.grid):
            check_range(v, f"grid[{i}]", 1, MAX_GRID_SIDE)
        x0, y0, x1, y1 = self.window
        check(
            x1 > x0 and y1 > y0, "window", f"needs xmax > xmin and ymax > ymin, got {self.window}"
        )
        ny, nx = self.grid
        check(ny > 0 and nx > 0, "grid", f"must be positive, got {self.grid}")
        cx, cy = (x1 - x0) / nx, (y1 - y0) / ny
        check(abs(cx - cy) < 1e-9, "grid", f"cells must be square, got {cx} x {cy} m")
        check(self.spline_count >= 2, "spline_count", f"must be >= 2, got {self.spline_count}")
        check(
            self.fit_iterations >= 0, "fit_iterations", f"must be >= 0, got {self.fit_iterations}"
        )
        check(self.fit_rounds >= 0, "fit_rounds", f"must be >= 0, got {self.fit_rounds}")
        check(self.fit_tol_mean > 0, "fit_tol_mean", f"must be > 0 m, got {self.fit_tol_mean}")
        check(self.fit_tol_max > 0, "fit_tol_max", f"must be > 0 m, got {self.fit_tol_max}")
        check(self.rho_min > 0, "rho_min", f"must be > 0 m, got {self.rho_min}")
        if self.rho_max is None:
            object.__setattr__(self, "rho_max", self.action.reach)
        check(
            self.rho_max >= self.rho_min,
            "rho_max",
            f"must be >= rho_min ({self.rho_min}), got {self.rho_max}",
        )
        check(
            self.poses_per_path >= 1, "poses_per_path", f"must be >= 1, got {self.poses_per_path}"
        )
        check(self.heading_delta > 0, "heading_delta", f"must be > 0 m, got {self.heading_delta}")
        check(
            self.min_path_length > 0,
            "min_path_length",
            f"must be > 0 m, got {self.min_path_length}",
        )
        check_ranges(
            self,
            {
                "spline_count": (2, 10**4),
                "fit_iterations": (0, 1000),
                "fit_rounds": (0, 100),
                "poses_per_path": (1, MAX_POSES_PER_PATH),
            },
        )
        check_ranges(
            self,
            {
                "fit_tol_mean": (0, 10, "(]"),
                "fit_tol_max": (0, 10, "(]"),
                "rho_min": (0, 100, "(]"),
                "rho_max": (0, 100, "(]"),
                "heading_delta": (0, 10, "(]"),
                "min_path_length": (0, 10**4, "(]"),
            },
            unit="m",
        )
        check(
            self.heading in ("tangent", "uniform", "mixture"),
            "heading",
            f"must be 'tangent', 'uniform' or 'mixture', got {self.heading!r}",
        )
        check_range(self.heading_spread, "heading_spread", 0, math.pi, unit="rad")
        check_range(self.heading_tangent_weight, "heading_tangent_weight", 0, 1)
        check(
            isinstance(self.check_actions, (bool, np.bool_)),
            "check_actions",
            f"must be true or false, got {self.check_actions!r}",
        )
        for name in ("reject_featureless", "goal_direction"):
            v = getattr(self, name)
            check(isinstance(v, (bool, np.bool_)), name, f"must be true or false, got {v!r}")
        check_range(self.featureless_fraction, "featureless_fraction", 0, 1)
        check_range(self.dedupe_radius, "dedupe_radius", 0, 10, unit="m")
        check_range(self.dedupe_angle, "dedupe_angle", 0, math.pi, unit="rad")
        check(
            self.action_frame in ("frame", "goal"),
            "action_frame",
            f"must be 'frame' or 'goal', got {self.action_frame!r}",
        )
        check(
            self.goal_aligned or self.action_frame == "frame" or self.goal_direction,
            "action_frame",
            "'goal' without goal_aligned needs goal_direction = true (the model must see the "
            "direction the action is measured from)",
        )
        # the action space's own class checks only positivity: bound its size here
        check_range(self.action.n, "action.n", 1, 64)
        check_range(self.action.r_max, "action.r_max", 0, 100, lo_open=True, unit="m")
        for name in ("margin", "refit_max", "refit_mean"):
            check_range(getattr(self.action, name), f"action.{name}", 0, 10, lo_open=True)

    @property
    def cell(self) -> float:
        """Cell side (m)."""
        return (self.window[2] - self.window[0]) / self.grid[1]

    @property
    def reach(self) -> float:
        """Farthest window point from the robot (m): beams need not be traced beyond it."""
        x0, y0, x1, y1 = self.window
        return float(max(math.hypot(x, y) for x in (x0, x1) for y in (y0, y1)))

    def metadata(self) -> dict:
        """What a dataset stores about its canonical pairs: the SDF codec, the grid (shape and
        window extent, m), the action space and the whole config, as plain data."""
        x0, y0, x1, y1 = self.window
        act = self.action
        return {
            "sdf_codec": to_dict(self.codec),
            "grid": {"shape": list(self.grid), "x": [x0, x1], "y": [y0, y1]},
            "action_space": {
                "n": act.n,
                "r_max": act.r_max,
                "theta_min": act.theta_min,
                "theta_max": act.theta_max,
            },
            "config": to_dict(self),
        }

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates (xs[nx], ys[ny]) in F_s (m)."""
        x0, y0, _, _ = self.window
        ny, nx = self.grid
        h = self.cell
        return x0 + h * (np.arange(nx) + 0.5), y0 + h * (np.arange(ny) + 0.5)
