"""``NeuralTimeField``: a PC-Planner-style physics-informed time field, one model per world.

A network ``T(qs, qg)`` is trained per (world, footprint, config) to satisfy the Eikonal
equation ``|grad T| = 1 / S`` of the shared :class:`SpeedModel` (see ``neural_model``), then
paths come from stepping both ends down the field, ``q <- q - step * S^2 grad_q T``, until they
meet; colliding paths get PC-Planner's jump-point repair. Weights are cached on disk keyed by
the world's content hash, the footprint and the training part of the config.

Units: metres and seconds in the world frame at the interface; internally the unit box
(``neural_model``). Runs on the CPU, or CUDA when ``device="auto"`` finds it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from autopath_data.config import check, check_settings, fields_from, fraction, setting, to_dict
from autopath_data.geometry import path_length, resample_by_count, resample_by_spacing
from autopath_data.solvers.base import PlanBatch, SpeedModel, Status
from autopath_data.solvers.neural_model import (
    GridSpeed,
    Sampler,
    TimeFieldNet,
    TrainResult,
    TrainSettings,
    train_field,
)
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

# Config fields that do not change the trained weights (left out of the cache key).
_RUNTIME_FIELDS = {
    "device",
    "threads",
    "cache_dir",
    "cache",
    "step",
    "meet",
    "max_step_m",
    "min_step_fraction",
    "max_steps",
    "repair_vias",
    "repair_radius",
    "repair_growth",
    "repair_depth",
    "repair_beam",
    "check_spacing",
    "batch_queries",
    "clamp_margin_m",
    "stall_steps",
    "relax_iters",
    "relax_points",
    "relax_lr",
}
FORMAT_VERSION = 2


def default_cache_dir() -> Path:
    """``$AUTOPATH_CACHE/neural`` if set, else ``~/.cache/autopath-data/neural``."""
    root = os.environ.get("AUTOPATH_CACHE")
    return Path(root) / "neural" if root else Path.home() / ".cache" / "autopath-data" / "neural"


@dataclass(frozen=True)
class NeuralConfig:
    """Neural time-field solver settings. Lengths marked *unit* are fractions of the world's
    longer side ``L``; ``*_m`` are metres.

    Network: ``frequencies`` Fourier features with ``B ~ fourier_scale * N(0, 1)`` (cycles per
    ``L``), an encoder of ``layers`` x ``width`` (``activation``), smooth max/min with
    sharpness ``smooth_beta``. Training: ``steps`` AdamW steps of ``batch`` pairs, ``lr`` with a
    cosine decay to ``lr * lr_final_factor``; ``viscosity`` gamma (P-NTFields), Laplacian step
    ``laplace_h`` (unit), both the Laplacian and the hinge on the first ``aux_fraction`` of
    each batch (they cost extra forward passes); hinge weight and rollout length (unit,
    PC-Planner); progressive speed
    ``alpha`` from ``alpha_start`` to 1 over the first ``alpha_ramp`` fraction of training;
    ``band_fraction`` of starts in the speed band ``d - r in (0, d_max]``,
    ``near_goal_fraction`` of goals within ``near_goal_radius`` (unit) of the start, the rest
    uniform in free space; reload guard every ``epoch_steps`` steps (``reload_factor``,
    ``reload_lr_factor``); ``max_train_seconds`` > 0 stops early (then not reproducible).
    Paths: ``step`` (unit, capped at ``max_step_m``, at least ``min_step_fraction`` of it per
    iteration), ends meet within ``meet`` steps, ``max_steps`` iterations; jump-point repair
    with ``repair_vias`` via points per round within ``repair_radius`` (unit) of the first
    collision, the radius multiplied by ``repair_growth`` each round, and ``repair_depth``
    levels of repair on the missing halves of the ``repair_beam`` best half-free splits;
    collision checks on the SDF every ``check_spacing`` m; descended points are pushed out of
    obstacles to a clearance of ``clamp_margin_m`` (0 = off); a query whose ends have not
    closed their gap by half a step for ``stall_steps`` iterations stops early (0 = never).
    Relaxation: ``relax_iters`` Adam steps (``relax_lr``, unit) on the travel time of each path
    resampled to ``relax_points`` points (0 iterations = off).
    """

    speed: SpeedModel = field(default_factory=SpeedModel)
    frequencies: int = setting(128, ge=1, le=4096)
    fourier_scale: float = setting(8.0, gt=0, le=1000)
    width: int = setting(128, ge=1, le=4096)
    layers: int = setting(3, ge=1, le=64)
    activation: Literal["elu", "silu"] = setting("elu", choices=("elu", "silu"))
    smooth_beta: float = setting(10.0, gt=0, le=10**4)
    # training (the fields that determine the weights, with the network's)
    steps: int = setting(300, ge=1, le=10**7)
    batch: int = setting(1024, ge=1, le=2**20)
    lr: float = setting(3e-3, gt=0, le=10)
    lr_final_factor: float = fraction(0.1)
    weight_decay: float = setting(0.1, ge=0, le=10)
    viscosity: float = setting(0.001, ge=0, le=10)
    laplace_h: float = setting(0.01, gt=0, le=1)
    aux_fraction: float = fraction(0.25)
    hinge_weight: float = setting(0.08, ge=0, le=1000)
    hinge_length: float = setting(0.05, gt=0, le=10)
    alpha_start: float = fraction(0.5)
    alpha_ramp: float = setting(0.7, gt=0, le=1)
    band_fraction: float = fraction(0.6)
    near_goal_fraction: float = fraction(0.3)
    near_goal_radius: float = setting(0.15, gt=0, le=10)
    epoch_steps: int = setting(50, ge=1, le=10**7)
    reload_factor: float = setting(1.2, gt=1, le=100)
    reload_lr_factor: float = fraction(0.7)
    max_train_seconds: float = setting(0.0, ge=0, le=10**6, unit="s")
    # paths
    step: float = setting(0.03, ge=1e-5, le=1)
    meet: float = setting(2.0, gt=0, le=1000)
    max_step_m: float = setting(0.08, ge=1e-4, le=100, unit="m")
    min_step_fraction: float = fraction(0.25)
    max_steps: int = setting(500, ge=1, le=10**6)
    repair_vias: tuple[int, ...] = setting((5, 10, 20, 40), ge=1, le=10**4)
    repair_radius: float = setting(0.1, gt=0, le=10)
    repair_growth: float = setting(2.0, ge=1, le=100)
    repair_depth: int = setting(2, ge=0, le=16)
    repair_beam: int = setting(3, ge=1, le=64)
    check_spacing: float = setting(0.02, ge=1e-4, le=10, unit="m")
    clamp_margin_m: float = setting(0.02, ge=0, le=10, unit="m")
    stall_steps: int = setting(30, ge=0, le=10**6)
    relax_iters: int = setting(150, ge=0, le=10**5)
    relax_points: int = setting(96, ge=3, le=10**4)
    relax_lr: float = setting(0.002, ge=0, le=1)
    batch_queries: int = setting(8192, ge=1, le=2**20)
    # runtime
    seed: int = setting(0, ge=0, lt=2**63)
    device: Literal["auto", "cpu", "cuda"] = setting("auto", choices=("auto", "cpu", "cuda"))
    threads: int = setting(0, ge=0, le=1024)  # 0 = leave torch's setting
    cache: bool = True
    cache_dir: str = ""

    def __post_init__(self) -> None:
        check_settings(self)
        check(isinstance(self.speed, SpeedModel), "speed", "must be a SpeedModel")
        check(len(self.repair_vias) <= 64, "repair_vias", "must have at most 64 rounds")

    def training_key(self) -> str:
        """Hash (16 hex) of the fields that determine the trained weights."""
        d = {k: v for k, v in to_dict(self).items() if k not in _RUNTIME_FIELDS}
        d["format"] = FORMAT_VERSION
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


@contextlib.contextmanager
def _torch_threads(n: int):
    """Run with ``n`` intra-op threads (0 = unchanged), restoring the previous setting."""
    if n <= 0:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


@dataclass
class _Field:
    """A trained model for one world + footprint, with its unit-box frame."""

    model: TimeFieldNet
    lo: np.ndarray
    scale: float
    clearance: GridSpeed
    speed: GridSpeed
    clearance_grad: GridSpeed  # [B, 3]: clearance (unit) and its gradient (per unit)
    train_seconds: float
    trained: bool
    final_loss: float
    box_lo: torch.Tensor  # unit-box limits of the footprint centre (inside the bounds by r)
    box_hi: torch.Tensor


class NeuralTimeField:
    """Neural time-field solver (PC-Planner style). ``plan`` trains or loads the world's model."""

    name = "neural"

    def __init__(self, config: NeuralConfig | None = None) -> None:
        self.config = config or NeuralConfig()
        c = self.config
        if c.device == "cuda" and not torch.cuda.is_available():
            from autopath_data.errors import ConfigError

            raise ConfigError("device", "'cuda' requested but torch.cuda.is_available() is False")
        use_cuda = c.device == "cuda" or (c.device == "auto" and torch.cuda.is_available())
        self.device = torch.device("cuda" if use_cuda else "cpu")
        self._fields: dict[str, _Field] = {}

    # ---------------------------------------------------------------- model
    def cache_path(self, world: World, footprint: Footprint) -> Path:
        root = (
            Path(self.config.cache_dir).expanduser()
            if self.config.cache_dir
            else default_cache_dir()
        )
        fp = hashlib.sha256(
            json.dumps(dataclasses.asdict(footprint), sort_keys=True).encode()
        ).hexdigest()[:8]
        return root / f"{world.content_hash}-{fp}-{self.config.training_key()}.pt"

    def _seed(self, world: World, footprint: Footprint) -> int:
        h = hashlib.sha256(f"{self.config.seed}:{world.content_hash}:{footprint}".encode())
        return int.from_bytes(h.digest()[:4], "little")

    def field(self, world: World, footprint: Footprint) -> _Field:
        """The world's trained field: from memory, the disk cache, or by training now."""
        key = f"{world.content_hash}:{footprint}"
        if key in self._fields:
            return self._fields[key]
        c = self.config
        lo = np.asarray(world.bounds[:2], dtype=np.float64)
        scale = float(max(world.bounds[2] - world.bounds[0], world.bounds[3] - world.bounds[1]))
        r = footprint.circumscribed_radius
        clear = world.sdf.astype(np.float64) - r
        sm = c.speed
        speed_grid = sm.speed_grid(world, footprint) / sm.v_max  # unit-box speed, 1 when free
        clear_fn = GridSpeed(clear / scale, world.origin, world.resolution, scale, self.device)
        gy, gx = np.gradient(clear, world.resolution)  # d clearance / d q = per unit, too
        clear_grad = GridSpeed(
            np.stack([clear / scale, gx, gy]), world.origin, world.resolution, scale, self.device
        )
        speed_fn = GridSpeed(speed_grid, world.origin, world.resolution, scale, self.device)
        seed = self._seed(world, footprint)
        model = TimeFieldNet(
            c.frequencies, c.fourier_scale, c.width, c.layers, c.activation, c.smooth_beta, seed
        ).to(self.device)
        path = self.cache_path(world, footprint)
        trained = False
        if c.cache and path.exists():
            blob = torch.load(path, map_location=self.device, weights_only=True)
            model.load_state_dict(blob["state"])
            result = TrainResult(float(blob["train_seconds"]), float(blob["final_loss"]))
        else:
            result = self._train(world, model, r, scale, lo, clear_fn, speed_fn, seed)
            trained = True
            if c.cache:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".tmp{os.getpid()}")
                torch.save(
                    {
                        "state": model.state_dict(),
                        "train_seconds": result.seconds,
                        "final_loss": result.final_loss,
                        "losses": result.losses,
                    },
                    tmp,
                )
                os.replace(tmp, path)
        model.eval()
        for p in model.parameters():
            p.requires_grad_(False)
        margin = (r + 1e-6) / scale
        ext = (
            np.array([world.bounds[2] - world.bounds[0], world.bounds[3] - world.bounds[1]]) / scale
        )
        box_lo = torch.full((2,), margin, dtype=torch.float32, device=self.device)
        box_hi = torch.as_tensor(ext - margin, dtype=torch.float32, device=self.device)
        fld = _Field(
            model,
            lo,
            scale,
            clear_fn,
            speed_fn,
            clear_grad,
            result.seconds,
            trained,
            result.final_loss,
            box_lo,
            box_hi,
        )
        self._fields[key] = fld
        return fld

    def _train(self, world, model, radius, scale, lo, clear_fn, speed_fn, seed) -> TrainResult:
        c = self.config
        gen = torch.Generator().manual_seed(seed + 1)
        rng = np.random.default_rng(seed)
        w, h = world.bounds[2] - world.bounds[0], world.bounds[3] - world.bounds[1]
        n_pool = 200_000
        pts = rng.uniform([0, 0], [w, h], size=(n_pool, 2)) + lo
        d = world.signed_distance(pts) - radius
        pts_u = (pts - lo) / scale
        extent = (w / scale, h / scale)
        sampler = Sampler(d / scale, pts_u, 0.0, c.speed.d_max / scale, extent, self.device, gen)
        if len(sampler.free) == 0:
            from autopath_data.errors import WorldError

            raise WorldError("neural solver: the world has no free space for the footprint")
        s = fields_from(TrainSettings, c, max_seconds=c.max_train_seconds)
        model.train()
        return train_field(model, sampler, speed_fn, s, gen, clear_fn)

    # ---------------------------------------------------------------- paths
    def _descend(self, fld: _Field, us: np.ndarray, ug: np.ndarray):
        """Bidirectional descent from unit-box ends [N, 2] -> (unit paths, met [N], iters [N])."""
        c = self.config
        dev = self.device
        step = min(c.step, c.max_step_m / fld.scale)
        meet = c.meet * step
        margin = c.clamp_margin_m / fld.scale
        out_paths: list[np.ndarray] = []
        met_all, it_all = [], []
        for s0 in range(0, len(us), c.batch_queries):
            a = torch.as_tensor(us[s0 : s0 + c.batch_queries], dtype=torch.float32, device=dev)
            b = torch.as_tensor(ug[s0 : s0 + c.batch_queries], dtype=torch.float32, device=dev)
            n = len(a)
            ha, hb = [a.clone()], [b.clone()]
            active = torch.ones(n, dtype=torch.bool, device=dev)
            met_at = torch.full((n,), -1, dtype=torch.long, device=dev)
            best = _norm(a - b)
            since = torch.zeros(n, dtype=torch.long, device=dev)
            done0 = best < meet
            met_at[done0] = 0
            active &= ~done0
            for k in range(1, c.max_steps + 1):
                if not bool(active.any()):
                    break
                idx = active.nonzero()[:, 0]
                xa = a[idx].clone().requires_grad_(True)
                xb = b[idx].clone().requires_grad_(True)
                with torch.enable_grad():
                    t = fld.model.time(xa, xb)
                    ga, gb = torch.autograd.grad(t.sum(), [xa, xb])
                # Both ends in one batch: the per-step cost is mostly op overhead.
                nab = _move(
                    torch.cat([xa.detach(), xb.detach()]),
                    torch.cat([ga, gb]),
                    fld,
                    step,
                    c.min_step_fraction,
                    margin,
                )
                na, nb = nab[: len(idx)], nab[len(idx) :]
                a = a.index_put((idx,), na)
                b = b.index_put((idx,), nb)
                ha.append(a.clone())
                hb.append(b.clone())
                gap = _norm(na - nb)
                now = gap < meet
                met_at[idx[now]] = k
                active[idx[now]] = False
                if c.stall_steps:
                    # Ends whose gap has not shrunk by half a step for stall_steps steps are
                    # stuck in a dip of the field: stop them (repair takes over).
                    better = gap < best[idx] - 0.5 * step
                    best[idx] = torch.where(better, gap, best[idx])
                    since[idx] = torch.where(better, torch.zeros_like(since[idx]), since[idx] + 1)
                    active &= since < c.stall_steps
            ha_np = torch.stack(ha).cpu().numpy().astype(np.float64)
            hb_np = torch.stack(hb).cpu().numpy().astype(np.float64)
            m = met_at.cpu().numpy()
            last = len(ha) - 1
            for i in range(n):
                k = m[i] if m[i] >= 0 else last
                out_paths.append(np.concatenate([ha_np[: k + 1, i], hb_np[k::-1, i]], 0))
            met_all.append(m >= 0)
            it_all.append(np.where(m >= 0, m, last))
        return out_paths, np.concatenate(met_all), np.concatenate(it_all)

    def _collision(
        self, world: World, footprint: Footprint, path: np.ndarray
    ) -> tuple[float, int, np.ndarray]:
        """(min clearance m, index of the first colliding sample or -1, samples) along a path."""
        p = resample_by_spacing(path, self.config.check_spacing)
        clr = footprint.clearance(world, _poses(p))
        inside = world.in_bounds(p, margin=footprint.circumscribed_radius)
        bad = np.nonzero((clr < 0) | ~inside)[0]
        return float(clr.min()), int(bad[0]) if len(bad) else -1, p

    def plan(
        self, world: World, starts: np.ndarray, goals: np.ndarray, footprint: Footprint
    ) -> PlanBatch:
        """Plan N queries ``starts[N, 2]`` -> ``goals[N, 2]`` (m, world frame)."""
        t0 = time.perf_counter()
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        if starts.shape != goals.shape:
            from autopath_data.errors import ConfigError

            raise ConfigError("goals", f"shape {goals.shape} does not match starts {starts.shape}")
        n = len(starts)
        out = PlanBatch.empty(self.name, n)
        if n == 0:
            return out
        with _torch_threads(self.config.threads):
            fld = self.field(world, footprint)
            t1 = time.perf_counter()
            self._plan_into(world, footprint, fld, starts, goals, out)
        elapsed = time.perf_counter() - t1
        out.seconds[:] = elapsed / n
        out.extra.update(
            train_seconds=fld.train_seconds,
            trained=fld.trained,
            final_loss=fld.final_loss,
            plan_seconds=elapsed,
            total_seconds=time.perf_counter() - t0,
        )
        return out

    def _plan_into(self, world, footprint, fld, starts, goals, out: PlanBatch) -> None:
        c = self.config
        sm = c.speed
        us, ug = (starts - fld.lo) / fld.scale, (goals - fld.lo) / fld.scale
        rr = footprint.circumscribed_radius
        bad_ends = (footprint.clearance(world, starts) < 0) | ~world.in_bounds(starts, rr)
        bad_ends |= (footprint.clearance(world, goals) < 0) | ~world.in_bounds(goals, rr)
        paths_u, met, iters = self._descend(fld, us, ug)
        failed: dict[int, np.ndarray] = {}  # colliding descended paths (m)
        for i in range(len(starts)):
            out.iterations[i] = iters[i]
            if bad_ends[i]:
                out.status[i], out.reason[i] = (
                    Status.INVALID_QUERY,
                    "start or goal is not free for the footprint",
                )
                continue
            path = _to_world(paths_u[i], fld, starts[i], goals[i])
            clr, first, _ = self._collision(world, footprint, path)
            if first >= 0:
                failed[i] = path
                if met[i]:
                    out.status[i] = Status.COLLISION
                    out.reason[i] = (
                        "the descended path collides and jump-point repair found no free path"
                    )
                else:
                    out.status[i] = Status.NOT_CONVERGED
                    why = (
                        f"did not meet within {c.max_steps} steps"
                        if iters[i] >= c.max_steps
                        else f"stalled (their gap stopped closing for {c.stall_steps} steps)"
                    )
                    out.reason[i] = f"the two ends {why} and jump-point repair found no free path"
                continue
            self._accept(out, i, path, clr, world, footprint, sm)
            if not met[i]:
                # Stalled ends that see each other: the straight join is free, keep it.
                out.reason[i] = "the stalled ends are joined by a free straight segment"
        if failed and c.repair_vias:
            self._repair(world, footprint, fld, starts, goals, failed, out)
        if c.relax_iters:
            self._relax(world, footprint, fld, out, failed)

    def _relax(self, world, footprint, fld: _Field, out: PlanBatch, failed: dict) -> None:
        """Lower the travel time of accepted paths by gradient steps on their resampled interior
        points (ends fixed; the cost ``sum |dq| / S`` with ``S`` bilinear on the SDF grid, three
        samples per segment, a small even-spacing term, and a penetration penalty below
        ``clamp_margin_m`` that pushes colliding stretches out of obstacles). A relaxed path
        replaces an accepted one only when it is collision-free and its exact cost is lower;
        ``failed`` ({index: colliding path}) are repaired this way when they come out free."""
        c = self.config
        ok = out.status == Status.OK
        idx = [i for i in range(len(out.status)) if ok[i] and len(out.paths[i]) > 1]
        idx += [i for i in failed if not ok[i]]
        if not idx:
            return
        k = c.relax_points
        src = [out.paths[i] if ok[i] else failed[i] for i in idx]
        pts = np.stack([resample_by_count(p, k) for p in src])
        q0 = torch.as_tensor((pts - fld.lo) / fld.scale, dtype=torch.float32, device=self.device)
        x = q0[:, 1:-1].clone().requires_grad_(True)
        opt = torch.optim.Adam([x], lr=c.relax_lr)
        w = torch.tensor([1 / 6, 1 / 2, 5 / 6], device=self.device)
        n = len(idx)
        m_u = c.clamp_margin_m / fld.scale
        pen = 100.0 * fld.scale / c.speed.d_max  # extra slowness per unit of penetration
        with torch.enable_grad():
            for _ in range(c.relax_iters):
                q = torch.cat([q0[:, :1], x, q0[:, -1:]], 1)
                d = q[:, 1:] - q[:, :-1]
                ln = torch.sqrt((d**2).sum(-1) + 1e-12)
                smp = (q[:, :-1, None] + w[None, None, :, None] * d[:, :, None]).reshape(-1, 2)
                slow = 1 / fld.speed(smp) + pen * torch.relu(m_u - fld.clearance(smp))
                cost = (ln / 3 * slow.reshape(n, k - 1, 3).sum(-1)).sum(1)
                spread = ((ln - ln.mean(1, keepdim=True)) ** 2).sum(1) * (k / ln.sum(1).detach())
                opt.zero_grad(set_to_none=True)
                (cost + spread).sum().backward()
                opt.step()
                with torch.no_grad():
                    x.copy_(torch.maximum(torch.minimum(x, fld.box_hi), fld.box_lo))
        q = torch.cat([q0[:, :1], x.detach(), q0[:, -1:]], 1).cpu().numpy().astype(np.float64)
        for j, i in enumerate(idx):
            path = q[j] * fld.scale + fld.lo
            path[0], path[-1] = src[j][0], src[j][-1]
            clr, first, _ = self._collision(world, footprint, path)
            if first >= 0:
                continue
            cost = c.speed.path_cost(world, footprint, path)
            if out.status[i] != Status.OK:
                self._accept(out, i, path, clr, world, footprint, c.speed)
                out.reason[i] = "repaired by relaxing the colliding path"
            elif cost < out.cost[i]:
                out.paths[i] = path
                out.cost[i] = cost
                out.length[i] = path_length(path)
                out.min_clearance[i] = clr

    def _accept(self, out, i, path, clr, world, footprint, sm) -> None:
        out.paths[i] = path
        out.status[i], out.reason[i] = Status.OK, ""
        out.cost[i] = sm.path_cost(world, footprint, path)
        out.length[i] = path_length(path)
        out.min_clearance[i] = clr

    def _repair(self, world, footprint, fld, starts, goals, failed: dict, out: PlanBatch) -> None:
        """PC-Planner jump points for the colliding paths ``failed`` (see ``_jump_points``)."""
        rng = np.random.default_rng(self._seed(world, footprint) + 7)
        found = self._jump_points(
            world, footprint, fld, starts, goals, failed, self.config.repair_depth, rng
        )
        for i, (path, note) in found.items():
            clr, _, _ = self._collision(world, footprint, path)
            self._accept(out, i, path, clr, world, footprint, self.config.speed)
            out.reason[i] = f"repaired with {note}"

    def _free(self, world, footprint, path: np.ndarray) -> bool:
        return self._collision(world, footprint, path)[1] < 0

    def _jump_points(self, world, footprint, fld, a, b, failed: dict, depth: int, rng) -> dict:
        """Free paths for the queries ``a[i] -> b[i]`` (m) whose descended path ``failed[i]``
        collides: ``{i: (path, note)}``.

        Rounds of ``repair_vias[r]`` via points around the middle of the first colliding
        stretch (radius ``repair_radius * repair_growth**r`` L, at least 0.75x the stretch);
        ``a -> via`` and ``via -> b`` are descended in one batch and the cheapest free join
        wins. Where no via frees both halves and ``depth > 0``, the ``repair_beam`` splits with
        the best free half (its cost plus the field's time for the other half) are kept and
        their other halves are planned the same way, ``depth`` levels deep; the cheapest free
        whole wins."""
        c = self.config
        found: dict[int, tuple[np.ndarray, str]] = {}
        partial: dict[int, list[tuple[float, np.ndarray, np.ndarray, bool]]] = {}
        todo = list(failed)
        stretch = {}  # i -> (centre, half-length floor) of the first colliding stretch (m)
        for i in todo:
            _, first, p = self._collision(world, footprint, failed[i])
            # Centre on the middle of the first colliding stretch, radius at least its
            # half-length, so a via point can clear an obstacle hit head-on.
            clr = footprint.clearance(world, _poses(p))
            last = first
            while last + 1 < len(p) and clr[last + 1] < 0:
                last += 1
            stretch[i] = (
                0.5 * (p[first] + p[last]),
                0.75 * float(np.linalg.norm(p[last] - p[first])),
            )
        for round_, k in enumerate(c.repair_vias):
            if not todo:
                break
            radius_u = c.repair_radius * c.repair_growth**round_
            vias, owner = [], []
            for i in todo:
                centre, floor = stretch[i]
                rad = max(radius_u * fld.scale, floor)
                cand = centre + rng.uniform(-1, 1, size=(8 * k, 2)) * rad
                ok = world.in_bounds(cand, footprint.circumscribed_radius) & (
                    footprint.clearance(world, cand) > c.speed.d_min
                )
                cand = cand[ok][:k]
                vias.append(cand)
                owner += [i] * len(cand)
            if not owner:
                continue
            v = np.concatenate(vias, 0)
            own = np.asarray(owner)
            vu = (v - fld.lo) / fld.scale
            first_half, _, _ = self._descend(fld, (a[own] - fld.lo) / fld.scale, vu)
            second_half, _, _ = self._descend(fld, vu, (b[own] - fld.lo) / fld.scale)
            best: dict[int, tuple[float, np.ndarray]] = {}
            halves = []
            for j, i in enumerate(own):
                pa = _to_world(first_half[j], fld, a[i], v[j])
                pb = _to_world(second_half[j], fld, v[j], b[i])
                fa, fb = self._free(world, footprint, pa), self._free(world, footprint, pb)
                if fa and fb:
                    path = np.concatenate([pa, pb[1:]], 0)
                    cost = c.speed.path_cost(world, footprint, path)
                    if i not in best or cost < best[i][0]:
                        best[i] = (cost, path)
                elif (fa or fb) and depth > 0:
                    halves.append((i, v[j], pa if fa else pb, fa, b[i] if fa else a[i]))
            for i, (_, path) in best.items():
                found[i] = (path, f"a jump point ({k} candidates)")
            if halves:
                # Score a split by its free half's exact cost plus the field's estimate of
                # the missing half.
                far = np.stack([h[4] for h in halves])
                vv = np.stack([h[1] for h in halves])
                with torch.no_grad():
                    t = fld.model.time(*(_unit(x, fld, self.device) for x in (vv, far)))
                est = t.cpu().numpy().astype(np.float64) * fld.scale / c.speed.v_max
                for (i, via, half, side_a, _), e in zip(halves, est, strict=True):
                    if i not in best:
                        score = c.speed.path_cost(world, footprint, half) + float(e)
                        partial.setdefault(i, []).append((score, via, half, side_a))
            todo = [i for i in todo if i not in best]
        # One level down: plan the missing half of each query's ``repair_beam`` best splits
        # (their vias at least ``repair_radius`` / 4 apart, so the beam is not one split).
        sub: list[tuple[int, np.ndarray, bool]] = []  # (query, free half, side_a)
        sa_l, sb_l = [], []
        spread = 0.25 * c.repair_radius * fld.scale
        for i in todo:
            kept: list[np.ndarray] = []
            for _, via, half, side_a in sorted(partial.get(i, []), key=lambda x: x[0]):
                if len(kept) == c.repair_beam:
                    break
                if any(np.linalg.norm(via - u) < spread for u in kept):
                    continue
                kept.append(via)
                sub.append((i, half, side_a))
                sa_l.append(via if side_a else a[i])
                sb_l.append(b[i] if side_a else via)
        if not sub:
            return found
        sa, sb = np.stack(sa_l), np.stack(sb_l)
        paths_u, _, _ = self._descend(fld, (sa - fld.lo) / fld.scale, (sb - fld.lo) / fld.scale)
        direct, deeper_in = {}, {}
        for m in range(len(sub)):
            p = _to_world(paths_u[m], fld, sa[m], sb[m])
            (direct if self._free(world, footprint, p) else deeper_in)[m] = p
        deeper = self._jump_points(world, footprint, fld, sa, sb, deeper_in, depth - 1, rng)
        joined: dict[int, tuple[float, np.ndarray, str]] = {}
        for m, (i, half, side_a) in enumerate(sub):
            if m in direct:
                rest, note = direct[m], "a jump point"
            elif m in deeper:
                rest, note = deeper[m][0], deeper[m][1].replace("a jump point", "jump points")
            else:
                continue
            path = np.concatenate([half, rest[1:]] if side_a else [rest, half[1:]], 0)
            if not self._free(world, footprint, path):
                continue
            cost = c.speed.path_cost(world, footprint, path)
            if i not in joined or cost < joined[i][0]:
                joined[i] = (cost, path, note)
        for i, (_, path, note) in joined.items():
            found[i] = (path, f"{note}, then one more (split)")
        return found


def _unit(q: np.ndarray, fld: _Field, device: torch.device) -> torch.Tensor:
    """World points [N, 2] (m) as unit-box float32 points on ``device``."""
    return torch.as_tensor((q - fld.lo) / fld.scale, dtype=torch.float32, device=device)


def _norm(x: torch.Tensor) -> torch.Tensor:
    return torch.sqrt((x**2).sum(-1))


def _move(
    x: torch.Tensor,
    g: torch.Tensor,
    fld: _Field,
    step: float,
    floor: float,
    margin: float,
) -> torch.Tensor:
    """One descent step ``x - step * S^2 grad T``, its length clipped to [floor*step, step],
    kept inside the bounds shrunk by the footprint radius and pushed out of obstacles to a
    clearance of ``margin`` (unit) along the clearance gradient (bilinear on the node
    gradients of the grid), up to 3 Newton steps."""
    s = fld.speed(x)
    d = (s * s)[:, None] * g
    ln = _norm(d)
    target = ln.clamp(min=floor, max=1.0) * step
    nx = x - d * (target / ln.clamp_min(1e-12))[:, None]
    nx = torch.maximum(torch.minimum(nx, fld.box_hi), fld.box_lo)
    if margin <= 0:
        return nx
    for _ in range(3):
        cg = fld.clearance_grad(nx)
        c, grad = cg[:, 0], cg[:, 1:]
        low = c < margin
        if not bool(low.any()):
            break
        gn = _norm(grad).clamp_min(0.5)
        push = torch.where(low, (margin - c) / (gn * gn), torch.zeros_like(c))
        nx = nx + push[:, None] * grad
        nx = torch.maximum(torch.minimum(nx, fld.box_hi), fld.box_lo)
    return nx


def _poses(p: np.ndarray) -> np.ndarray:
    d = np.diff(p, axis=0, append=p[-1:] + (p[-1:] - p[-2:-1] if len(p) > 1 else 0))
    return np.concatenate([p, np.arctan2(d[:, 1], d[:, 0])[:, None]], 1)


def _to_world(pu: np.ndarray, fld: _Field, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Unit-box path to metres, with the exact start and goal as its ends."""
    p = pu * fld.scale + fld.lo
    p[0], p[-1] = start, goal
    return p
