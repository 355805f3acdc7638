"""NeuralTimeField: empty-space optimality, obstacle avoidance, weight cache, determinism,
the nested config (cache key, dotted errors) and the public descent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from autopath_data.config import build
from autopath_data.errors import ConfigError
from autopath_data.geometry import path_length, resample_by_spacing
from autopath_data.solvers.base import SpeedModel
from autopath_data.solvers.neural import NeuralConfig, NeuralTimeField, descend
from autopath_data.solvers.neural.descent import paths_free, segments_free
from autopath_data.solvers.neural.repair import shortcut, shortcuts
from autopath_data.solvers.reference import Reference
from autopath_data.worlds import Footprint, World

TINY = {
    "network": {"frequencies": 16, "width": 32, "layers": 2, "fourier_scale": 1.0},
    "training": {"batch": 256, "steps": 60, "epoch_steps": 20},
    "planning": {"max_step_m": 0.05},
    "threads": 1,
}
FP = Footprint(radius=0.05)


def _config(tmp_path=None, **over) -> NeuralConfig:
    """TINY with ``over`` merged in (a section's dict updates that section's keys)."""
    table = {k: dict(v) if isinstance(v, dict) else v for k, v in TINY.items()}
    for key, value in over.items():
        if isinstance(value, dict):
            table.setdefault(key, {}).update(value)
        else:
            table[key] = value
    if tmp_path is not None:
        table.setdefault("cache_dir", str(tmp_path))
    return build(NeuralConfig, table, "solver.neural")


def _solver(tmp_path, **over) -> NeuralTimeField:
    return NeuralTimeField(_config(tmp_path, **over))


def _run_descent(solver: NeuralTimeField, world, starts, goals):
    fld = solver.field(world, FP)
    return descend(fld, fld.to_unit(starts), fld.to_unit(goals), solver.config.planning), fld


def test_empty_world_gives_straight_segment_at_free_speed(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0))
    starts = np.array([[0.2, 0.2], [0.3, 1.7], [1.8, 1.0]])
    goals = np.array([[1.8, 1.8], [1.6, 0.4], [0.2, 1.1]])
    b = _solver(tmp_path, training={"steps": 20}).plan(world, starts, goals, FP)
    assert list(b.status) == ["ok"] * 3
    v_max = SpeedModel().v_max
    for i, p in enumerate(b.paths):
        seg = goals[i] - starts[i]
        rel = p - starts[i]
        # Distance of every path point from the straight segment (cross product).
        off = np.abs(rel[:, 0] * seg[1] - rel[:, 1] * seg[0]) / np.linalg.norm(seg)
        assert off.max() < 0.01
        assert np.allclose(p[0], starts[i]) and np.allclose(p[-1], goals[i])
        assert b.cost[i] == pytest.approx(np.linalg.norm(seg) / v_max, rel=0.01)
    assert b.extra["trained"] is True and b.extra["train_seconds"] > 0


def test_paths_avoid_a_single_obstacle(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    starts = np.array([[0.2, 1.0], [1.0, 0.2], [0.3, 0.3]])
    goals = np.array([[1.8, 1.0], [1.0, 1.8], [1.7, 1.7]])
    b = _solver(tmp_path, training={"steps": 150}).plan(world, starts, goals, FP)
    assert b.ok.all(), b.reason
    for p in b.paths:
        d = world.exact_signed_distance(p) - FP.radius
        assert d.min() > -1e-3
        assert np.linalg.norm(p - [1.0, 1.0], axis=1).min() > 0.3
    assert (b.min_clearance >= 0).all()
    # Going around a 0.6 m disc costs more than the straight line through it.
    assert b.length[0] > 1.6


def test_cache_hit_skips_training(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.2]])
    s, g = np.array([[0.2, 0.2]]), np.array([[1.8, 1.8]])
    first = _solver(tmp_path)
    b1 = first.plan(world, s, g, FP)
    assert b1.extra["trained"] is True
    assert len(list(tmp_path.glob("*.pt"))) == 1
    second = _solver(tmp_path)
    b2 = second.plan(world, s, g, FP)
    assert b2.extra["trained"] is False
    assert b2.extra["train_seconds"] == pytest.approx(b1.extra["train_seconds"])
    np.testing.assert_allclose(b1.paths[0], b2.paths[0], atol=1e-6)
    other = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.1, 0.2]])
    assert first.cache_path(other, FP) != first.cache_path(world, FP)
    assert first.cache_path(world, Footprint(radius=0.1)) != first.cache_path(world, FP)


@pytest.mark.parametrize(
    "over",
    [
        {"planning": {"max_steps": 100}},
        {"planning": {"stall_steps": 5, "batch_queries": 7}},
        {"planning": {"slide_m": 0.3}},
        {"planning": {"follow_steps": 50}},
        {"planning": {"compile": True}},
        {"repair": {"beam": 1, "vias": [3], "shortcut": True}},
        {"repair": {"relax_iters": 0}},
        {"repair": {"stitch": True, "stitch_all": True}},
        {"planning": {"alternatives": False}},
        {"threads": 2, "device": "cpu", "cache": False},
    ],
)
def test_planning_repair_and_runtime_settings_share_the_cache_key(over):
    assert _config(**over).training_key() == _config().training_key()


@pytest.mark.parametrize(
    "over",
    [
        {"training": {"steps": 61}},
        {"training": {"seed": 1}},
        {"training": {"max_seconds": 5.0}},
        {"network": {"width": 33}},
        {"speed": {"d_max": 0.4}},
    ],
)
def test_weight_settings_change_the_cache_key(over):
    assert _config(**over).training_key() != _config().training_key()


def test_training_is_deterministic_for_a_seed(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), boxes=[[1.0, 1.0, 0.4, 0.3, 0.3]])
    states = []
    for seed in (3, 3, 4):
        solver = NeuralTimeField(
            _config(cache=False, training={"seed": seed, "steps": 4, "batch": 128})
        )
        fld = solver.field(world, FP)
        states.append(torch.cat([p.flatten() for p in fld.model.state_dict().values()]))
    assert torch.equal(states[0], states[1])
    assert not torch.equal(states[0], states[2])


def test_max_seconds_is_a_training_deadline(tmp_path):
    # 10^5 steps would take minutes; the deadline stops training after about 0.2 s.
    world = World((0.0, 0.0, 1.0, 1.0))
    cfg = _config(cache=False, training={"steps": 10**5, "max_seconds": 0.2})
    fld = NeuralTimeField(cfg).field(world, FP)
    assert 0.2 <= fld.train_seconds < 10.0


def test_threads_option_is_scoped(tmp_path):
    before = torch.get_num_threads()
    world = World((0.0, 0.0, 1.0, 1.0))
    _solver(tmp_path, training={"steps": 2}, threads=1).plan(world, [[0.2, 0.2]], [[0.8, 0.8]], FP)
    assert torch.get_num_threads() == before


def test_bad_queries_and_unconverged_are_reported(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    solver = _solver(
        tmp_path,
        training={"steps": 5},
        planning={"max_steps": 2},
        repair={"vias": [], "relax_iters": 0},
    )
    b = solver.plan(
        world, [[1.0, 1.0], [0.2, 1.0], [0.2, 0.2]], [[1.8, 1.8], [1.8, 1.0], [1.8, 0.2]], FP
    )
    assert b.status[0] == "invalid_query"
    assert b.status[1] == "not_converged" and "2 steps" in b.reason[1]
    assert len(b.paths[1]) == 0 and np.isinf(b.cost[1])
    # Stalled ends that see each other are joined by the free straight segment.
    assert b.status[2] == "ok" and "straight" in b.reason[2]
    assert world.exact_signed_distance(b.paths[2]).min() > FP.radius


def test_relaxation_lowers_cost_and_stays_free(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    starts = np.array([[0.2, 1.05], [1.0, 0.2], [0.3, 0.3]])
    goals = np.array([[1.8, 0.95], [1.05, 1.8], [1.7, 1.7]])
    trained = {"steps": 150}
    raw = _solver(tmp_path, training=trained, repair={"relax_iters": 0}).plan(
        world, starts, goals, FP
    )
    relaxed = _solver(tmp_path, training=trained).plan(world, starts, goals, FP)
    assert raw.ok.all() and relaxed.ok.all()
    assert (relaxed.cost <= raw.cost + 1e-9).all()
    assert relaxed.cost.sum() < raw.cost.sum()
    for p in relaxed.paths:
        assert world.exact_signed_distance(p).min() > FP.radius
        assert np.linalg.norm(p - [1.0, 1.0], axis=1).min() > 0.3


@pytest.mark.parametrize(
    ("mapping", "field"),
    [
        ({"training": {"steps": 0}}, "solver.neural.training.steps"),
        ({"training": {"lr": -1.0}}, "solver.neural.training.lr"),
        ({"training": {"band_fraction": 1.5}}, "solver.neural.training.band_fraction"),
        ({"device": "tpu"}, "solver.neural.device"),
        ({"network": {"activation": "relu"}}, "solver.neural.network.activation"),
        ({"repair": {"vias": [5, 0]}}, "solver.neural.repair.vias[1]"),
        ({"repair": {"vias": [1] * 65}}, "solver.neural.repair.vias"),
        ({"repair": {"stitch_passes": 0}}, "solver.neural.repair.stitch_passes"),
        ({"speed": {"d_max": 0.01}}, "solver.neural.speed.d_max"),
        ({"bogus": 1}, "solver.neural.bogus"),
        ({"training": {"bogus": 1}}, "solver.neural.training.bogus"),
        ({"steps": 300}, "solver.neural.steps"),  # the flat spelling of before is refused
        ({"network": {"smooth_beta": 5.0}}, "solver.neural.network.smooth_beta"),  # removed
        ({"planning": {"check_spacing": 0.01}}, "solver.neural.planning.check_spacing"),
        ({"network": 3}, "solver.neural.network"),
        ({"threads": -1}, "solver.neural.threads"),
        ({"repair": {"relax_points": 2}}, "solver.neural.repair.relax_points"),
        ({"planning": {"clamp_margin_m": -0.1}}, "solver.neural.planning.clamp_margin_m"),
        ({"planning": {"stall_steps": -1}}, "solver.neural.planning.stall_steps"),
        ({"repair": {"depth": -1}}, "solver.neural.repair.depth"),
        ({"repair": {"growth": 0.5}}, "solver.neural.repair.growth"),
        ({"repair": {"beam": 0}}, "solver.neural.repair.beam"),
    ],
)
def test_config_validation_names_the_dotted_field(mapping, field):
    with pytest.raises(ConfigError) as e:
        build(NeuralConfig, mapping, field="solver.neural")
    assert e.value.field == field
    assert len(str(e.value).splitlines()) == 1


def test_unknown_nested_key_exits_2_naming_the_field(tmp_path, capsys):
    from autopath_data.pipeline.cli import main

    args = ["run", "paper", "--paths", "10", "--out", str(tmp_path / "ds")]
    args += ["--set", "solver.neural.training.stepz=10"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "solver.neural.training.stepz" in err[0], err
    assert not (tmp_path / "ds").exists()


def test_mismatched_query_shapes_raise(tmp_path):
    with pytest.raises(ConfigError, match="goals"):
        _solver(tmp_path).plan(World((0, 0, 1, 1)), np.zeros((2, 2)), np.zeros((3, 2)), FP)


def test_descent_is_clamped_out_of_obstacles(tmp_path):
    # A barely trained field points straight through the disc; the SDF clamp keeps every
    # descended point at least clamp_margin_m clear of it (up to the grid's interpolation).
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    starts = np.array([[0.2, 1.02], [1.0, 0.2]])
    goals = np.array([[1.8, 0.98], [1.03, 1.8]])
    kw = dict(training={"steps": 2}, repair={"vias": []})
    clamped, fld = _run_descent(
        _solver(tmp_path, planning={"clamp_margin_m": 0.03}, **kw), world, starts, goals
    )
    for p in clamped.paths:
        clr = world.interpolate_sdf(p * fld.scale + fld.lo) - FP.radius
        assert clr.min() > 0.03 - 0.01
    unclamped, _ = _run_descent(
        _solver(tmp_path, planning={"clamp_margin_m": 0.0}, **kw), world, starts, goals
    )
    worst = min((world.interpolate_sdf(p * fld.scale + fld.lo) - FP.radius).min()
                for p in unclamped.paths)  # fmt: skip
    assert worst < 0


def test_stalled_ends_stop_early_and_say_so(tmp_path):
    # A barely trained field aims both ends straight at a flat wall; the clamp holds them
    # on its faces, head-on, so their gap stops closing: with stall_steps they stop early.
    world = World((0.0, 0.0, 2.0, 2.0), boxes=[[1.0, 0.8, 0.2, 1.6, 0.0]])
    starts, goals = np.array([[0.2, 0.8]]), np.array([[1.8, 0.8]])
    kw = dict(training={"steps": 2}, repair={"vias": [], "relax_iters": 0})
    d, _ = _run_descent(
        _solver(tmp_path, planning={"max_steps": 400, "stall_steps": 20}, **kw),
        world,
        starts,
        goals,
    )
    assert not d.met[0] and d.iterations[0] < 200
    d, _ = _run_descent(
        _solver(tmp_path, planning={"max_steps": 400, "stall_steps": 0}, **kw),
        world,
        starts,
        goals,
    )
    assert not d.met[0] and d.iterations[0] == 400
    solver = _solver(tmp_path, planning={"max_steps": 400, "stall_steps": 20}, **kw)
    b = solver.plan(world, starts, goals, FP)
    assert b.status[0] == "not_converged" and "stalled" in b.reason[0]


def test_descent_reports_progress_and_is_unchanged_by_it(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    starts = np.array([[0.2, 1.0], [1.0, 0.2], [0.3, 0.3]])
    goals = np.array([[1.8, 1.0], [1.0, 1.8], [1.7, 1.7]])
    solver = _solver(tmp_path, training={"steps": 2}, planning={"batch_queries": 2})
    fld = solver.field(world, FP)
    us, ug = fld.to_unit(starts), fld.to_unit(goals)
    seen = []
    with_sink = descend(fld, us, ug, solver.config.planning, lambda *a: seen.append(a))
    without = descend(fld, us, ug, solver.config.planning)
    assert seen[0] == ("descend", 0, 3) and seen[-1] == ("descend", 3, 3)
    assert ("descend", 2, 3) in seen  # the first batch of 2 done
    done = [d for _, d, _ in seen]
    assert done == sorted(done) and all(t == 3 for _, _, t in seen)
    for a, b in zip(with_sink.paths, without.paths, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(with_sink.iterations, without.iterations)


def test_a_failing_progress_callback_never_fails_a_plan(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    starts, goals = np.array([[0.2, 1.0], [0.3, 0.3]]), np.array([[1.8, 1.0], [1.7, 1.7]])
    calls = []

    def boom(phase, done, total):
        calls.append(phase)
        raise RuntimeError("display gone")

    kw = dict(training={"steps": 3}, cache=False)
    b = _solver(tmp_path, **kw).plan(world, starts, goals, FP, progress=boom)
    ref = _solver(tmp_path, **kw).plan(world, starts, goals, FP)
    assert calls == ["train"]  # switched off after its first exception
    for p, q in zip(b.paths, ref.paths, strict=True):
        np.testing.assert_array_equal(p, q)


@pytest.mark.parametrize("beam", [1, 3])
def test_recursive_jump_points_keep_paths_free(tmp_path, beam):
    # Two staggered walls: a barely trained (straight-line) field stalls on them and the
    # repair goes down its levels; whatever it returns must be free and whole.
    world = World(
        (0.0, 0.0, 2.0, 2.0), boxes=[[0.7, 0.65, 0.1, 1.3, 0.0], [1.3, 1.35, 0.1, 1.3, 0.0]]
    )
    starts = np.array([[0.3, 0.3], [0.3, 1.0], [0.4, 0.2]])
    goals = np.array([[1.7, 0.3], [1.7, 1.0], [1.6, 1.8]])
    solver = _solver(
        tmp_path, training={"steps": 2}, repair={"depth": 2, "beam": beam, "relax_iters": 0}
    )
    events = []
    b = solver.plan(world, starts, goals, FP, progress=lambda *a: events.append(a))
    assert b.ok.any()
    for i in np.nonzero(b.ok)[0]:
        p = b.paths[i]
        assert np.allclose(p[0], starts[i]) and np.allclose(p[-1], goals[i])
        dense = np.concatenate(
            [np.linspace(p[k], p[k + 1], 20, endpoint=False) for k in range(len(p) - 1)]
        )
        assert world.exact_signed_distance(dense).min() > FP.radius
        assert "jump point" in b.reason[i]
    repair = [(d, t) for ph, d, t in events if ph == "repair"]
    assert repair[0][0] == 0 and repair[-1][0] == repair[-1][1] > 0
    assert all(d <= t for d, t in repair)


def test_reload_guard_keeps_epochs_while_the_target_ramps(tmp_path):
    # Progressive speed scaling makes the target harder every epoch, so the loss may rise
    # while alpha ramps; the guard must not throw those epochs away (only at alpha = 1).
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.4]])
    training = dict(steps=80, epoch_steps=10, alpha_start=0.0, alpha_ramp=1.0, reload_factor=1.0001)
    _solver(tmp_path, training=training).field(world, FP)
    blob = torch.load(next(tmp_path.glob("*.pt")), weights_only=True)
    losses = blob["losses"]
    assert len(losses) == 8
    assert any(b > 1.0001 * a for a, b in zip(losses, losses[1:], strict=False))


# ------------------------------------------------------------------ grid encoding (issue 18)
def _grid(levels=1, r=4, features=1):
    from autopath_data.solvers.neural.config import NetworkConfig
    from autopath_data.solvers.neural.model import GridEncoding

    cfg = NetworkConfig(
        encoding="grid", grid_levels=levels, grid_min=r, grid_max=r, grid_features=features
    )
    return GridEncoding(cfg, torch.Generator().manual_seed(0)).double()


def _set_nodes(enc, fn):
    """Node (i, j) of each level (x = i / R, y = j / R) gets ``fn(x, y)``."""
    for r, table in zip(enc.res, enc.tables, strict=True):
        j, i = np.divmod(np.arange((r + 1) ** 2), r + 1)
        with torch.no_grad():
            table[:, 0] = torch.as_tensor(fn(i / r, j / r))


def test_grid_encoding_is_exactly_bilinear():
    enc = _grid(r=4)
    # A bilinear function of the point is reproduced exactly, with its exact gradient.
    _set_nodes(enc, lambda x, y: 2 * x - 3 * y + 5 * x * y)
    u = torch.tensor([[0.1, 0.7], [0.55, 0.2], [0.99, 0.01], [0.0, 1.0]], dtype=torch.float64)
    u.requires_grad_(True)
    f = enc(u)[:, 0]
    x, y = u[:, 0].detach(), u[:, 1].detach()
    torch.testing.assert_close(f, 2 * x - 3 * y + 5 * x * y)
    (g,) = torch.autograd.grad(f.sum(), [u])
    torch.testing.assert_close(g, torch.stack([2 + 5 * y, -3 + 5 * x], -1))
    # A quadratic is matched at the nodes and interpolated between them: error <= h^2/8.
    _set_nodes(enc, lambda x, y: x**2)
    v = torch.tensor([[0.125, 0.5]], dtype=torch.float64)  # mid-cell: (0^2 + 0.25^2) / 2
    assert float(enc(v)[0, 0].detach()) == pytest.approx(0.03125)


def test_grid_encoding_gradient_matches_finite_differences():
    enc = _grid(levels=3, r=8, features=2)
    u = torch.tensor([[0.31, 0.62], [0.77, 0.13]], dtype=torch.float64, requires_grad=True)
    w = torch.randn(enc.dim, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    for t in enc.tables:
        with torch.no_grad():
            t.normal_(generator=torch.Generator().manual_seed(3))
    (g,) = torch.autograd.grad((enc(u) @ w).sum(), [u])
    h = 1e-6  # the points stay inside their cells
    for k in range(2):
        e = torch.zeros_like(u)
        e[:, k] = h
        fd = ((enc(u + e) - enc(u - e)) @ w).detach() / (2 * h)
        torch.testing.assert_close(g[:, k], fd, rtol=1e-6, atol=1e-8)


def test_eikonal_double_backward_through_the_grid():
    # d/d(table) of |grad_u f|: autograd's double backward against central differences.
    enc = _grid(r=4)
    with torch.no_grad():
        enc.tables[0].normal_(generator=torch.Generator().manual_seed(4))
    u = torch.tensor([[0.3, 0.4], [0.6, 0.9]], dtype=torch.float64)

    def eik():
        with torch.enable_grad():
            x = u.clone().requires_grad_(True)
            (g,) = torch.autograd.grad(enc(x).sum(), [x], create_graph=True)
            return g.norm(dim=-1).sum()

    (dt,) = torch.autograd.grad(eik(), [enc.tables[0]])
    table = enc.tables[0]
    # Nodes of the cells the points are in: (1, 1) of cell (1, 1), (2, 3) of cell (2, 3).
    for node in (1 * 5 + 1, 3 * 5 + 2, 4 * 5 + 3):
        with torch.no_grad():
            table[node, 0] += 1e-6
            up = float(eik())
            table[node, 0] -= 2e-6
            down = float(eik())
            table[node, 0] += 1e-6
        assert float(dt[node, 0]) == pytest.approx((up - down) / 2e-6, rel=1e-5, abs=1e-9)
    assert float(dt[0, 0]) == 0.0  # a node of no point's cell


def test_grid_field_avoids_an_obstacle(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    starts = np.array([[0.2, 1.0], [1.0, 0.2]])
    goals = np.array([[1.8, 1.0], [1.0, 1.8]])
    net = {"encoding": "grid", "grid_levels": 2, "grid_min": 8, "grid_max": 32}
    b = _solver(tmp_path, network=net, training={"steps": 150}).plan(world, starts, goals, FP)
    assert b.ok.all(), b.reason
    for p in b.paths:
        assert world.exact_signed_distance(p).min() - FP.radius > -1e-3
        assert np.linalg.norm(p - [1.0, 1.0], axis=1).min() > 0.3


def test_grid_and_obstacle_speed_keys():
    fourier = _config().training_key()
    # Grid keys do not shape a Fourier network (and vice versa); obstacle_speed 0 is neutral.
    assert _config(network={"grid_max": 128}).training_key() == fourier
    assert _config(training={"obstacle_speed": 0.0}).training_key() == fourier
    assert _config(training={"obstacle_speed": 0.01}).training_key() != fourier
    grid = _config(network={"encoding": "grid"}).training_key()
    assert grid != fourier
    assert _config(network={"encoding": "grid", "frequencies": 3}).training_key() == grid
    assert _config(network={"encoding": "grid", "grid_levels": 3}).training_key() != grid


@pytest.mark.parametrize(
    ("mapping", "field"),
    [
        ({"network": {"encoding": "hash"}}, "solver.neural.network.encoding"),
        ({"network": {"grid_min": 64, "grid_max": 32}}, "solver.neural.network.grid_max"),
        ({"network": {"grid_levels": 0}}, "solver.neural.network.grid_levels"),
        ({"network": {"grid_lr_factor": 0}}, "solver.neural.network.grid_lr_factor"),
        ({"training": {"obstacle_speed": 1.5}}, "solver.neural.training.obstacle_speed"),
        ({"planning": {"slide_m": -0.1}}, "solver.neural.planning.slide_m"),
        ({"planning": {"follow_steps": -1}}, "solver.neural.planning.follow_steps"),
        ({"repair": {"shortcut": "yes"}}, "solver.neural.repair.shortcut"),
    ],
)
def test_grid_config_validation_names_the_field(mapping, field):
    with pytest.raises(ConfigError) as e:
        build(NeuralConfig, mapping, field="solver.neural")
    assert e.value.field == field


def test_sliding_ends_never_step_further_into_the_band(tmp_path):
    # A barely trained (straight-line) field pulls the ends into a flat wall. Without sliding
    # they press on to the clamp's margin (0.02 m); with slide_m = 0.3 an end may enter the
    # band by at most one step (max_step_m 0.05) and is never moved further in.
    world = World((0.0, 0.0, 2.0, 2.0), boxes=[[1.0, 0.8, 0.2, 1.6, 0.0]])
    starts, goals = np.array([[0.2, 1.2], [0.2, 0.9]]), np.array([[1.8, 0.5], [1.8, 1.1]])
    kw = dict(training={"steps": 2}, repair={"vias": [], "relax_iters": 0})
    for slide, lo, hi in ((0.0, 0.0, 0.05), (0.3, 0.3 - 0.05 - 0.01, 0.3)):
        planning = {"max_steps": 400, "stall_steps": 20, "slide_m": slide}
        d, fld = _run_descent(_solver(tmp_path, planning=planning, **kw), world, starts, goals)
        for p in d.paths:
            clr = world.exact_signed_distance(p * fld.scale + fld.lo) - FP.radius
            assert lo < clr.min() < hi, (slide, clr.min())


# A wall across the middle of a 2 m box with a gap above and below it: a barely trained
# (straight-line) field presses both ends into it from either side.
WALL = World((0.0, 0.0, 2.0, 2.0), boxes=[[1.0, 1.0, 0.2, 1.2, 0.0]])
ACROSS = (np.array([[0.2, 0.9], [0.3, 1.2]]), np.array([[1.8, 1.1], [1.7, 0.8]]))
FOLLOW = dict(
    training={"steps": 2},
    planning={"follow_steps": 100, "max_steps": 1500},
    repair={"vias": [], "relax_iters": 0},
)


def _free(world, path) -> bool:
    return bool((world.exact_signed_distance(path) - FP.radius).min() > 0)


def test_boundary_following_gets_round_a_wall_that_stalls_the_descent(tmp_path):
    starts, goals = ACROSS
    off = dict(FOLLOW, planning={"max_steps": 1500})
    d0, fld = _run_descent(_solver(tmp_path, **off), WALL, starts, goals)
    assert not d0.met.any()  # pinned against the wall
    assert (d0.first_side == 0).all()
    d, fld = _run_descent(_solver(tmp_path, **FOLLOW), WALL, starts, goals)
    assert d.met.all()
    for i, p in enumerate(d.paths):
        assert _free(WALL, fld.to_world(p, starts[i], goals[i]))
    # Both ends followed the wall, in opposite senses (the same sense would chase round it).
    assert (np.abs(d.first_side) == 1).all()
    np.testing.assert_array_equal(d.first_side[:, 1], -d.first_side[:, 0])


@pytest.mark.parametrize("encoding", ["fourier", "grid"])
def test_compiled_time_gradient_matches_autograd_and_finite_differences(encoding):
    from autopath_data.solvers.neural.config import NetworkConfig
    from autopath_data.solvers.neural.model import TimeFieldNet, time_and_grad

    net = TimeFieldNet(NetworkConfig(encoding=encoding, width=32, layers=2, frequencies=16), 5)
    net.requires_grad_(False)  # as a TrainedField holds it
    gen = torch.Generator().manual_seed(4)
    for n in (7, 1, 300):  # the batch size is dynamic; 1 is specialised by torch
        us, ug = torch.rand(n, 2, generator=gen), torch.rand(n, 2, generator=gen)
        t, gs, gg = time_and_grad(net, us, ug, compiled=True)
        t0, gs0, gg0 = time_and_grad(net, us, ug, compiled=False)
        torch.testing.assert_close(t, t0, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(gs, gs0, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(gg, gg0, rtol=1e-4, atol=1e-4)
    # Against central differences of the time itself, in float64 (not autograd's).
    net64 = net.double()
    us, ug = us[:20].double(), ug[:20].double()
    _, gs, gg = time_and_grad(net64, us, ug, compiled=True)
    h = 1e-6
    for k in range(2):
        e = torch.zeros_like(us)
        e[:, k] = h
        fs = (net64.time(us + e, ug) - net64.time(us - e, ug)) / (2 * h)
        fg = (net64.time(us, ug + e) - net64.time(us, ug - e)) / (2 * h)
        torch.testing.assert_close(gs[:, k], fs, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(gg[:, k], fg, rtol=1e-5, atol=1e-6)


def test_a_failed_compile_warns_and_plans_eagerly(monkeypatch):
    from autopath_data.solvers.neural import model
    from autopath_data.solvers.neural.config import NetworkConfig

    def broken(fn, **kw):
        def call(*a):
            raise RuntimeError("no C++ compiler")

        return call

    monkeypatch.setattr(model.TIME_GRAD, "compiled", None)
    monkeypatch.setattr(model.TIME_GRAD, "failed", False)
    monkeypatch.setattr(torch, "compile", broken)
    net = model.TimeFieldNet(NetworkConfig(width=16, layers=1, frequencies=8), 1)
    us, ug = torch.rand(5, 2), torch.rand(5, 2)
    with pytest.warns(RuntimeWarning, match="no C.. compiler"):
        got = model.time_and_grad(net, us, ug, compiled=True)
    for a, b in zip(got, model.time_and_grad(net, us, ug), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert model.TIME_GRAD.failed  # and it is not tried again in this process


def test_a_compiled_descent_gets_round_the_wall_like_the_eager_one(tmp_path):
    starts, goals = ACROSS
    eager, fld = _run_descent(_solver(tmp_path, **FOLLOW), WALL, starts, goals)
    comp = dict(FOLLOW, planning={**FOLLOW["planning"], "compile": True})
    d, fld = _run_descent(_solver(tmp_path, **comp), WALL, starts, goals)
    assert d.met.all()
    for i, p in enumerate(d.paths):
        assert _free(WALL, fld.to_world(p, starts[i], goals[i]))
        # The same route round the wall (float32 rounding apart): lengths within 1 %.
        assert path_length(p) == pytest.approx(path_length(eager.paths[i]), rel=0.01)
    np.testing.assert_array_equal(d.first_side, eager.first_side)


def test_alternatives_can_be_switched_off(tmp_path):
    starts, goals = ACROSS
    for alt in (True, False):
        phases: list[str] = []
        over = dict(FOLLOW, planning={**FOLLOW["planning"], "alternatives": alt})
        b = _solver(tmp_path, **over).plan(
            WALL, starts, goals, FP, lambda p, k, n, seen=phases: seen.append(p)
        )
        assert ("alternatives" in phases) == alt
        assert (b.status == "ok").all()
        for p in b.paths:
            assert _free(WALL, resample_by_spacing(p, 0.005))


def test_the_first_follow_side_can_be_forced_and_is_reported(tmp_path):
    # +1 is counter-clockwise round the obstacle: from the wall's left face that is down,
    # under the wall; -1 over it. Both are free, and report the side they took.
    starts, goals = ACROSS
    solver = _solver(tmp_path, **FOLLOW)
    fld = solver.field(WALL, FP)
    for side, below in ((1, True), (-1, False)):
        forced = np.full((2, 2), side, dtype=np.int8)
        d = descend(fld, fld.to_unit(starts), fld.to_unit(goals), solver.config.planning,
                    first_side=forced)  # fmt: skip
        assert d.met.all()
        np.testing.assert_array_equal(d.first_side[:, 0], side)  # the start ends followed
        for i, p in enumerate(d.paths):
            q = fld.to_world(p, starts[i], goals[i])
            assert _free(WALL, q)
            assert (q[:, 1].min() < 0.4) if below else (q[:, 1].max() > 1.6)


def test_a_query_stopped_early_keeps_only_its_own_steps(tmp_path):
    # Pinned against the wall (no following), the queries stall at different steps; each one's
    # path is its own track, the one it gets alone, not padded to its batch's longest run.
    starts = np.vstack([ACROSS[0], [[0.15, 0.3]]])
    goals = np.vstack([ACROSS[1], [[1.85, 1.7]]])
    solver = _solver(tmp_path, **dict(FOLLOW, planning={"max_steps": 1500}))
    d, fld = _run_descent(solver, WALL, starts, goals)
    assert not d.met.any()
    assert len({len(p) for p in d.paths}) == len(starts)  # each stopped at its own step
    for i in range(len(starts)):
        one = slice(i, i + 1)
        alone = descend(fld, fld.to_unit(starts[one]), fld.to_unit(goals[one]),
                        solver.config.planning)  # fmt: skip
        assert d.paths[i].shape == alone.paths[0].shape
        np.testing.assert_allclose(d.paths[i], alone.paths[0], atol=1e-5)


def test_shortcut_cuts_detours_and_never_crosses_an_obstacle():
    # An empty world: a zigzag becomes its straight chord.
    empty = World((0.0, 0.0, 2.0, 2.0))
    zig = np.array([[0.2, 0.2], [0.6, 1.5], [1.0, 0.3], [1.4, 1.6], [1.8, 1.8]])
    cut = shortcut(empty, FP, zig)
    np.testing.assert_allclose(cut, zig[[0, -1]])
    # A U round the wall's top with a loop on the way: the loop goes, the U stays free.
    u = np.array([[0.3, 1.0], [0.3, 1.8], [0.1, 1.9], [0.3, 1.8], [1.0, 1.8], [1.7, 1.8],
                  [1.7, 1.0]])  # fmt: skip
    cut = shortcut(WALL, FP, u)
    assert _free(WALL, resample_by_spacing(cut, 0.005))
    assert path_length(cut) < path_length(u) - 0.4  # the 0.45 m loop is gone
    np.testing.assert_allclose(cut[[0, -1]], u[[0, -1]])


def test_shortcuts_of_many_paths_are_each_paths_own():
    # Lockstep over many paths (shared clearance lookups) gives each path the result it gets
    # alone; every cut keeps its ends and stays free where its path was.
    world = World((0.0, 0.0, 4.0, 4.0), circles=[[1.0, 1.0, 0.4], [2.8, 2.5, 0.5]],
                  boxes=[[2.0, 0.6, 1.2, 0.2, 0.3]])  # fmt: skip
    rng = np.random.default_rng(5)
    paths = []
    for _ in range(40):
        a, b = rng.uniform(0.3, 3.7, (2, 2))
        k = int(rng.integers(1, 6))
        mids = a + (b - a) * np.sort(rng.random(k))[:, None] + rng.normal(0.0, 0.5, (k, 2))
        paths.append(np.vstack([a, np.clip(mids, 0.3, 3.7), b]))
    together = shortcuts(world, FP, paths)
    for p, cut in zip(paths, together, strict=True):
        np.testing.assert_array_equal(cut, shortcut(world, FP, p))
        np.testing.assert_array_equal(cut[[0, -1]], p[[0, -1]])
        if _free(world, resample_by_spacing(p, 0.02)):
            assert path_length(cut) <= path_length(p) + 1e-9
    cut_any = [
        len(c) < len(resample_by_spacing(p, 0.02)) for p, c in zip(paths, together, strict=True)
    ]
    assert sum(cut_any) > 20


def test_following_and_shortcut_plan_near_the_reference_optimum(tmp_path):
    # The whole solver (alternative sides, shortcut, relaxation) on the wall world, scored by
    # the 4x FMM reference (not the neural code).
    starts, goals = ACROSS
    over = dict(FOLLOW, repair={"vias": [], "shortcut": True})
    b = _solver(tmp_path, **over).plan(WALL, starts, goals, FP)
    assert b.ok.all(), b.reason
    ratio = Reference(WALL, FP).ratio(b.paths, starts, goals)[0]
    assert (ratio < 1.10).all(), ratio


@pytest.mark.parametrize(
    "fp", [FP, Footprint(radius=0.2), Footprint(kind="box", length=0.5, width=0.3)]
)
def test_the_free_checks_skip_only_poses_proven_clear(fp):
    # The lower-bound shortcut of paths_free / segments_free gives the exact test's answers.
    from autopath_data.solvers.neural.descent import _bad_samples, _check_samples

    world = World((0.0, 0.0, 4.0, 4.0), circles=[[1.0, 1.0, 0.4], [2.8, 2.5, 0.5]],
                  boxes=[[2.0, 0.6, 1.2, 0.2, 0.3], [2.2, 0.7, 0.4, 0.9, 1.0]],
                  polygons=[[[0.5, 3.0], [1.5, 3.2], [1.0, 3.7]]])  # fmt: skip
    rng = np.random.default_rng(5)
    ps = np.column_stack([rng.uniform(-0.2, 4.2, (20000, 2)), rng.uniform(-np.pi, np.pi, 20000)])
    np.testing.assert_array_equal(_bad_samples(world, fp, ps), _check_samples(world, fp, ps)[1])
    assert 0.2 < _bad_samples(world, fp, ps).mean() < 0.8


def _round_the_wall(n: int):
    """A PlanBatch of ``n`` queries whose first two are accepted paths round WALL's ends
    (over the top, under the bottom)."""
    from autopath_data.solvers.base import PlanBatch, Status

    over = np.array([[0.3, 1.0], [0.6, 1.8], [1.4, 1.8], [1.7, 1.0]])
    under = np.array([[0.3, 0.9], [0.6, 0.2], [1.4, 0.2], [1.7, 0.9]])
    out = PlanBatch.empty("neural", n)
    for i, p in enumerate([over, under]):
        out.paths[i], out.status[i] = resample_by_spacing(p, 0.05), Status.OK
    return out


def test_stitching_routes_a_blocked_query_through_the_accepted_paths():
    from autopath_data.solvers.base import PlanBatch
    from autopath_data.solvers.neural.repair import stitch

    # Two accepted paths round the wall's ends and a query straight across the wall.
    out = _round_the_wall(3)
    starts = np.array([[0.3, 1.0], [0.3, 0.9], [0.35, 1.4]])
    goals = np.array([[1.7, 1.0], [1.7, 0.9], [1.65, 1.3]])
    speed = SpeedModel()
    assert not segments_free(WALL, FP, starts[2:], goals[2:])[0]
    found = stitch(WALL, FP, out, [2], starts, goals, speed)
    assert set(found) == {2}
    path = found[2]
    np.testing.assert_allclose(path[[0, -1]], [starts[2], goals[2]])
    assert _free(WALL, resample_by_spacing(path, 0.005))
    assert path[:, 1].max() > 1.6  # over the top, the nearer way round
    assert stitch(WALL, FP, PlanBatch.empty("neural", 3), [2], starts, goals, speed) == {}


def test_stitch_all_never_makes_an_accepted_path_dearer(tmp_path):
    # The whole solver on the wall world, with and without every query's stitched route as an
    # alternative: the same queries succeed, each path free, none dearer with the option.
    rng = np.random.default_rng(8)
    starts = np.column_stack([rng.uniform(0.15, 0.6, 12), rng.uniform(0.15, 1.85, 12)])
    goals = np.column_stack([rng.uniform(1.4, 1.85, 12), rng.uniform(0.15, 1.85, 12)])
    base = dict(FOLLOW, repair={"vias": [], "relax_iters": 0, "stitch": True})
    a = _solver(tmp_path, **base).plan(WALL, starts, goals, FP)
    b = _solver(tmp_path, **dict(base, repair={**base["repair"], "stitch_all": True})).plan(
        WALL, starts, goals, FP
    )
    np.testing.assert_array_equal(a.status == "ok", b.status == "ok")
    ok = a.status == "ok"
    assert ok.sum() >= 10
    assert (b.cost[ok] <= a.cost[ok] + 1e-9).all()
    assert any("cheaper than its descended path" in r for r in b.reason)  # it does act
    for p in b.paths:
        assert _free(WALL, resample_by_spacing(p, 0.005))
    # A second round (stitch_passes = 2) starts from the first's paths: never dearer again.
    two = dict(base, repair={**base["repair"], "stitch_all": True, "stitch_passes": 2})
    c = _solver(tmp_path, **two).plan(WALL, starts, goals, FP)
    np.testing.assert_array_equal(c.status == "ok", b.status == "ok")
    assert (c.cost[ok] <= b.cost[ok] + 1e-9).all()


def test_segments_free_agrees_with_the_path_check():
    # Random segments in a cluttered world: the vectorised test gives the per-path answers.
    world = World((0.0, 0.0, 4.0, 4.0), circles=[[1.0, 1.0, 0.4], [2.8, 2.5, 0.5]],
                  boxes=[[2.0, 0.6, 1.2, 0.2, 0.3]])  # fmt: skip
    rng = np.random.default_rng(3)
    a = rng.uniform(0.2, 3.8, (300, 2))
    b = np.clip(a + rng.normal(0.0, 1.0, (300, 2)), 0.2, 3.8)
    fast = segments_free(world, FP, a, b)
    slow = paths_free(world, FP, [np.stack([x, y]) for x, y in zip(a, b, strict=True)])
    np.testing.assert_array_equal(fast, slow)
    assert 0.2 < fast.mean() < 0.9  # both answers occur


def test_many_path_checks_and_costs_equal_the_single_path_ones():
    from autopath_data.solvers.neural.descent import path_collision, paths_collision
    from autopath_data.solvers.neural.repair import path_costs

    world = World((0.0, 0.0, 4.0, 4.0), circles=[[1.0, 1.0, 0.4], [2.8, 2.5, 0.5]],
                  boxes=[[2.0, 0.6, 1.2, 0.2, 0.3]])  # fmt: skip
    rng = np.random.default_rng(11)
    paths = [rng.uniform(0.2, 3.8, (int(rng.integers(1, 6)), 2)) for _ in range(200)]
    clr, first = paths_collision(world, FP, paths)
    speed = SpeedModel()
    free = first < 0
    cost = path_costs(world, FP, speed, paths, free)
    for p, c, f, t, ok in zip(paths, clr, first, cost, free, strict=True):
        c1, f1, _ = path_collision(world, FP, p)
        assert (c, f) == (c1, f1)
        assert t == (speed.path_cost(world, FP, p) if ok else np.inf)
    assert 0.1 < free.mean() < 0.9 and (first > 0).any()  # free, colliding, and late hits


def test_stitching_serves_queries_to_one_goal_alike():
    # Queries sharing a goal share its Dijkstra: each gets its own route, as when stitched
    # alone.
    from autopath_data.solvers.neural.repair import stitch

    out = _round_the_wall(5)
    starts = np.array([[0.3, 1.0], [0.3, 0.9], [0.35, 1.4], [0.35, 0.5], [0.4, 1.0]])
    goals = np.array([[1.7, 1.0], [1.7, 0.9], [1.65, 1.3], [1.65, 1.3], [1.65, 1.3]])
    speed = SpeedModel()
    together = stitch(WALL, FP, out, [2, 3, 4], starts, goals, speed)
    assert set(together) == {2, 3, 4}
    for q in (2, 3, 4):
        alone = stitch(WALL, FP, out, [q], starts, goals, speed)[q]
        np.testing.assert_allclose(together[q][[0, -1]], [starts[q], goals[q]])
        assert speed.path_cost(WALL, FP, together[q]) == pytest.approx(
            speed.path_cost(WALL, FP, alone), rel=1e-6
        )
    assert together[3][:, 1].min() < 0.4  # from low down: under the wall


def test_the_relaxation_lets_converged_paths_go(tmp_path, monkeypatch):
    # Freezing converged paths (RELAX_TOL) costs next to nothing against relaxing every path
    # to the end.
    from autopath_data.solvers.neural import repair

    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    rng = np.random.default_rng(2)
    starts = np.column_stack([rng.uniform(0.15, 0.5, 8), rng.uniform(0.15, 1.85, 8)])
    goals = np.column_stack([rng.uniform(1.5, 1.85, 8), rng.uniform(0.15, 1.85, 8)])
    kw = {"training": {"steps": 150}, "repair": {"relax_iters": 150}}
    ran = []
    real = repair._relax_paths

    def counting(*a):
        ran.append(real(*a))
        return ran[-1]

    monkeypatch.setattr(repair, "_relax_paths", counting)
    frozen = _solver(tmp_path, **kw).plan(world, starts, goals, FP)
    left = np.concatenate(ran)
    assert left.min() < left.max() <= 150 and left.min() >= repair.RELAX_FREEZE_AFTER
    ran.clear()
    monkeypatch.setattr(repair, "RELAX_TOL", -np.inf)  # nothing ever converges
    full = _solver(tmp_path, **kw).plan(world, starts, goals, FP)
    assert (np.concatenate(ran) == 150).all()
    assert frozen.ok.all() and full.ok.all()
    assert frozen.cost.sum() <= full.cost.sum() * 1.005


def _relax_reference(q, grid, consts, samples):
    """The relaxation's objective per path written with torch's grid_sample (float64), for
    autograd to differentiate: an independent statement of what _relax_pass computes."""
    d = q[:, 1:] - q[:, :-1]
    ln = torch.sqrt((d**2).sum(-1) + 1e-12)
    w = torch.tensor(samples, dtype=q.dtype)
    smp = (q[:, :-1, None] + w[None, None, :, None] * d[:, :, None]).reshape(-1, 2)
    g = torch.stack([smp[:, 0] * consts[0] - 1.0, smp[:, 1] * consts[1] - 1.0], -1)
    look = torch.nn.functional.grid_sample(
        grid[None], g[None, None], mode="bilinear", padding_mode="border", align_corners=True
    )[0, :, 0].T
    slow = 1 / look[:, 0] + consts[2] * torch.relu(consts[3] - look[:, 1])
    cost = (ln * slow.reshape(d.shape[0], d.shape[1], len(samples)).mean(-1)).sum(1)
    spread = ((ln - ln.mean(1, keepdim=True)) ** 2).sum(1) * (q.shape[1] / ln.sum(1).detach())
    return cost + spread


@pytest.mark.parametrize("samples", [(0.5,), (1 / 6, 0.5, 5 / 6)])
def test_the_relaxation_gradient_matches_autograd(samples):
    from autopath_data.solvers.neural.repair import _relax_pass

    rng = np.random.default_rng(5)
    grid = np.stack([rng.uniform(0.1, 1.0, (30, 25)), rng.uniform(-0.1, 0.3, (30, 25))])
    consts = np.array([2.0, 1.7, 30.0, 0.05])
    q = rng.uniform(-0.05, 1.1, (20, 12, 2))  # some samples beyond the border
    qt = torch.tensor(q, requires_grad=True)
    ref = _relax_reference(qt, torch.tensor(grid), torch.tensor(consts), samples)
    ref.sum().backward()
    g, ln = np.empty((12, 2)), np.empty(11)
    for i in range(len(q)):
        f = _relax_pass(q[i], grid, consts, np.array(samples), g, ln)
        assert f == pytest.approx(float(ref[i].detach()), rel=1e-12)
        np.testing.assert_allclose(g, qt.grad[i].numpy(), rtol=1e-9, atol=1e-9)


def _ramp_grid():
    """The descent's node grid over the unit box at 0.1 (11 x 11 nodes): an obstacle filling
    x < 0.5 (clearance x - 0.5, gradient (1, 0)), speed 1; and its geometry vector (step
    0.02, floor 0.25, margin 0.02, slide 0.1, hold 0.1, box [0, 1])."""
    x = np.linspace(0.0, 1.0, 11)[None].repeat(11, 0)
    grid = np.stack([x - 0.5, np.ones_like(x), np.zeros_like(x), np.ones_like(x)])
    return grid, np.array([10.0, 10.0, 0.02, 0.25, 0.02, 0.1, 0.1, 0.0, 0.0, 1.0, 1.0])


def test_descent_steps_by_hand():
    # Hand-computed steps of the descent's geometry next to a straight obstacle face.
    from autopath_data.solvers.neural.descent import _boundary, _clamp, _move, _probe

    grid, geo = _ramp_grid()
    x = np.array([[0.8, 0.5], [0.55, 0.5], [0.8, 0.5]])
    g = np.array([[-2.0, 0.0], [2.0, 1.0], [-0.1, 0.0]])
    nx, cg, sp = np.empty((3, 2)), np.empty((3, 3)), np.empty(3)
    _move(x, g, grid, geo, nx, cg, sp)
    np.testing.assert_allclose(cg, [[0.3, 1, 0], [0.05, 1, 0], [0.3, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(sp, 1.0)
    # a full step down the gradient; pressing into the face within the slide band: only the
    # component along it is left; a shallow gradient: the floor of a quarter step
    np.testing.assert_allclose(nx, [[0.82, 0.5], [0.55, 0.48], [0.805, 0.5]], atol=1e-12)
    # inside the obstacle: one Newton step to the margin (the clearance is linear)
    np.testing.assert_allclose(_clamp(0.45, 0.5, grid, geo), (0.52, 0.5), atol=1e-12)
    np.testing.assert_allclose(_clamp(1.3, -0.2, grid, geo), (1.0, 0.0), atol=1e-12)
    # along the face, counter-clockwise round the obstacle (+y on its +x side), at the hold;
    # from nearer, drawn out by half a step
    out = np.empty((2, 2))
    _boundary(np.array([[0.6, 0.5], [0.55, 0.5]]), np.array([1.0, -1.0]),
              np.array([[0.1, 1, 0], [0.05, 1, 0]]), grid, geo, out)  # fmt: skip
    u = np.array([0.5, -1.0]) / np.hypot(0.5, 1.0)
    np.testing.assert_allclose(out, [[0.6, 0.52], [0.55 + 0.02 * u[0], 0.5 + 0.02 * u[1]]],
                               atol=1e-12)  # fmt: skip
    _probe(np.array([[0.6, 0.5]]), np.array([1.0]), grid, geo, out[:1])
    from autopath_data.solvers.neural.descent import FOLLOW_PROBE

    np.testing.assert_allclose(out[0], [0.6, 0.5 + 0.02 * FOLLOW_PROBE], atol=1e-9)
