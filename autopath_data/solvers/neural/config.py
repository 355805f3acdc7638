"""The neural solver's settings: ``NeuralConfig`` with one section per job.

TOML: ``[solver.neural]`` holds the runtime keys (``device``, ``threads``, ``cache``,
``cache_dir``) and the optional ``[solver.neural.speed]``; ``[solver.neural.network]``,
``[solver.neural.training]``, ``[solver.neural.planning]`` and ``[solver.neural.repair]`` the
sections below (``--set solver.neural.training.steps=150``). Lengths marked *unit* are
fractions of the world's longer side ``L``; ``*_m`` are metres.

The weight cache's key hashes exactly the fields declared with ``weights=True`` metadata
(``speed``, ``network``, ``training``): what shapes the trained weights; planning, repair and
runtime settings never retrain a world. Settings no recipe needs to change (the loss's
weights, the descent's step, the check spacing, ...) are named constants next to the code
that uses them (:mod:`.model`, :mod:`.train`, :mod:`.descent`, :mod:`.repair`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import typing
from dataclasses import dataclass, field
from typing import Literal

from autopath_data.config import check, check_settings, fraction, setting, to_dict
from autopath_data.solvers.base import SpeedModel

# Bump when what the key hashes, or how the weights are made from it, changes.
FORMAT_VERSION = 4


@dataclass(frozen=True)
class NetworkConfig:
    """The time-field network: a point encoding (``encoding``), an encoder of ``layers`` x
    ``width`` (``activation``), smooth max/min of the two ends' features
    (``model.SMOOTH_BETA``), then a two-layer head.

    ``encoding = "fourier"``: ``frequencies`` random Fourier features with ``B ~
    fourier_scale * N(0, 1)`` (cycles per ``L``). ``encoding = "grid"``: ``grid_levels``
    dense feature grids of ``grid_features`` features each, from ``grid_min`` to
    ``grid_max`` cells per ``L`` (geometric), bilinear at the point (instant-NGP style, but
    dense: no hashing), learnt at ``grid_lr_factor`` x the training lr; the Fourier keys are
    then unused (and the grid keys under ``"fourier"``)."""

    encoding: Literal["fourier", "grid"] = setting("fourier", choices=("fourier", "grid"))
    frequencies: int = setting(128, ge=1, le=4096)
    fourier_scale: float = setting(8.0, gt=0, le=1000)
    grid_levels: int = setting(4, ge=1, le=16)
    grid_features: int = setting(4, ge=1, le=64)
    grid_min: int = setting(16, ge=1, le=4096)
    grid_max: int = setting(256, ge=1, le=4096)
    grid_lr_factor: float = setting(10.0, gt=0, le=1000)
    width: int = setting(128, ge=1, le=4096)
    layers: int = setting(3, ge=1, le=64)
    activation: Literal["elu", "silu"] = setting("elu", choices=("elu", "silu"))

    def __post_init__(self) -> None:
        check_settings(self)
        check(self.grid_max >= self.grid_min, "grid_max", f"must be >= grid_min ({self.grid_min})")

    def shaping(self) -> dict:
        """The keys that shape this encoding's weights (the cache key hashes only these)."""
        d = to_dict(self)
        grid = ("grid_levels", "grid_features", "grid_min", "grid_max", "grid_lr_factor")
        # Fourier: the keys of before the grid existed, so its cached weights stay valid.
        unused = ("frequencies", "fourier_scale") if self.encoding == "grid" else grid
        for k in unused + (() if self.encoding == "grid" else ("encoding",)):
            d.pop(k)
        return d


@dataclass(frozen=True)
class TrainingConfig:
    """Physics-informed training: ``steps`` AdamW steps of ``batch`` pairs, ``lr`` with a
    cosine decay; progressive speed ``alpha`` from ``alpha_start`` to 1 over the first
    ``alpha_ramp`` fraction of the steps; ``band_fraction`` of the starts in the speed band
    ``d - r in (0, d_max]``, the rest uniform over the box; a reload guard every
    ``epoch_steps`` steps (an epoch loss above ``reload_factor`` x the previous one reloads the
    last good state); ``max_seconds`` > 0 (s) is a training deadline (training then stops
    early and is not reproducible). ``obstacle_speed`` > 0: the target speed (a fraction of
    ``v_max``) wherever the footprint collides, in place of the speed model's floor
    ``d_min / d_max`` (0 = the speed model's): a wall then costs its width /
    ``obstacle_speed``, so the field learns no shortcut through a thin wall that the speed
    model's floor would price below the detour (planning still uses the speed model).
    ``seed``: with the world's hash and the footprint, the seed of the weights'
    initialisation, the training draws and the repair's via points. The fixed
    constants (weight decay, lr floor, viscosity, hinge, near goals, ...) are in
    :mod:`.train`."""

    steps: int = setting(300, ge=1, le=10**7)
    batch: int = setting(1024, ge=1, le=2**20)
    lr: float = setting(3e-3, gt=0, le=10)
    alpha_start: float = fraction(0.5)
    alpha_ramp: float = setting(0.7, gt=0, le=1)
    band_fraction: float = fraction(0.6)
    epoch_steps: int = setting(50, ge=1, le=10**7)
    reload_factor: float = setting(1.2, gt=1, le=100)
    max_seconds: float = setting(0.0, ge=0, le=10**6, unit="s")
    seed: int = setting(0, ge=0, lt=2**63)
    obstacle_speed: float = setting(0.0, ge=0, le=1)

    def __post_init__(self) -> None:
        check_settings(self)

    def shaping(self) -> dict:
        """The keys that shape the weights: all, less ``obstacle_speed`` when 0 (so the
        cache keys of before it existed stay valid)."""
        d = to_dict(self)
        if self.obstacle_speed == 0:
            d.pop("obstacle_speed")
        return d


@dataclass(frozen=True)
class PlanningConfig:
    """Bidirectional descent: steps of at most ``max_step_m`` (m; the step's unit-box length
    and the meeting distance are in :mod:`.descent`); the ends stop when they meet, after
    ``max_steps`` iterations, or when their gap has not closed by half a step for
    ``stall_steps`` iterations (0 = never); descended points are pushed out of obstacles to a
    clearance of ``clamp_margin_m`` (0 = off); at most ``batch_queries`` queries descend in
    one batch (a memory bound: the descent holds every step of a batch); within ``slide_m``
    (m) of an obstacle a step's component into it is removed (0 = off), so ends slide along
    faces instead of pinning against them; ``follow_steps`` > 0: an end stuck pressing into
    an obstacle follows its boundary for up to that many steps (0 = off; ``descent.FOLLOW_*``),
    and with ``alternatives`` every query that followed is descended again with its first
    follows' sides flipped (the solver keeps the cheapest free path);
    ``compile``: each step's field gradients through ``torch.compile`` (``model.time_and_grad``:
    ~3x faster steps on CPU after a one-off compile per process; equal to float32 rounding,
    not bit for bit)."""

    max_step_m: float = setting(0.08, ge=1e-4, le=100, unit="m")
    max_steps: int = setting(500, ge=1, le=10**6)
    stall_steps: int = setting(30, ge=0, le=10**6)
    clamp_margin_m: float = setting(0.02, ge=0, le=10, unit="m")
    batch_queries: int = setting(8192, ge=1, le=2**20)
    slide_m: float = setting(0.0, ge=0, le=10, unit="m")
    follow_steps: int = setting(0, ge=0, le=10**6)
    alternatives: bool = True
    compile: bool = False

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class RepairConfig:
    """Jump-point repair of colliding paths and relaxation of every path.

    Repair: rounds of ``vias[k]`` via points within ``repair.VIA_RADIUS * growth**k`` (unit)
    of the first collision (empty = no repair); ``depth`` levels of repair on the missing
    halves of the ``beam`` best half-free splits. ``stitch``: a query still colliding is
    routed through the points of the batch's accepted paths (``repair.stitch``);
    ``stitch_all`` (with ``stitch``): every accepted query's stitched route too (through the
    relaxed paths, relaxed in turn), kept where cheaper than its own relaxed path;
    ``stitch_passes`` rounds of it, each through the paths the one before improved.
    ``shortcut``: every accepted path's detours
    cut by free straight segments where that lowers its cost (``repair.shortcut``), before the
    relaxation: ``relax_iters`` Adam steps on the travel time of each path resampled to
    ``relax_points`` points (0 = off)."""

    vias: tuple[int, ...] = setting((5, 10, 20, 40), ge=1, le=10**4)
    growth: float = setting(2.0, ge=1, le=100)
    depth: int = setting(2, ge=0, le=16)
    beam: int = setting(3, ge=1, le=64)
    shortcut: bool = False
    stitch: bool = False
    stitch_all: bool = False
    stitch_passes: int = setting(1, ge=1, le=8)
    relax_iters: int = setting(150, ge=0, le=10**5)
    relax_points: int = setting(96, ge=3, le=10**4)

    def __post_init__(self) -> None:
        check_settings(self)
        check(len(self.vias) <= 64, "vias", "must have at most 64 rounds")


def _weights(default_factory) -> dataclasses.Field:
    """A section that shapes the trained weights (hashed into the cache key)."""
    return field(default_factory=default_factory, metadata={"weights": True})


@dataclass(frozen=True)
class NeuralConfig:
    """Neural time-field solver settings: the sections above, the speed model it learns
    (``speed``), and runtime: ``device`` (``auto`` = CUDA when available), ``threads`` (torch
    intra-op threads while planning, 0 = leave torch's setting), ``cache`` / ``cache_dir``
    (the weight cache, see ``train.cache_path``)."""

    speed: SpeedModel = _weights(SpeedModel)
    network: NetworkConfig = _weights(NetworkConfig)
    training: TrainingConfig = _weights(TrainingConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    repair: RepairConfig = field(default_factory=RepairConfig)
    device: Literal["auto", "cpu", "cuda"] = setting("auto", choices=("auto", "cpu", "cuda"))
    threads: int = setting(0, ge=0, le=1024)
    cache: bool = True
    cache_dir: str = ""

    def __post_init__(self) -> None:
        check_settings(self)
        for name, cls in _sections().items():
            value = getattr(self, name)
            check(isinstance(value, cls), name, f"must be a {cls.__name__}, got {value!r}")

    def training_key(self) -> str:
        """Hash (16 hex) of the sections that shape the trained weights (``weights=True``)."""
        d = {
            f.name: to_dict(getattr(self, f.name))
            for f in dataclasses.fields(self)
            if f.metadata.get("weights")
        }
        d["network"] = self.network.shaping()
        d["training"] = self.training.shaping()
        d["format"] = FORMAT_VERSION
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


@functools.cache
def _sections() -> dict[str, type]:
    """NeuralConfig's dataclass-typed fields: ``{name: class}``."""
    hints = typing.get_type_hints(NeuralConfig)
    return {
        f.name: hints[f.name]
        for f in dataclasses.fields(NeuralConfig)
        if dataclasses.is_dataclass(hints[f.name])
    }
