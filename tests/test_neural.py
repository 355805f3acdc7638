"""NeuralTimeField: empty-space optimality, obstacle avoidance, weight cache, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from autopath_data.config import build
from autopath_data.errors import ConfigError
from autopath_data.solvers.base import SpeedModel
from autopath_data.solvers.neural import NeuralConfig, NeuralTimeField
from autopath_data.worlds import Footprint, World

TINY = dict(
    frequencies=16,
    width=32,
    layers=2,
    batch=256,
    steps=60,
    epoch_steps=20,
    threads=1,
    fourier_scale=1.0,
    max_step_m=0.05,
)
FP = Footprint(radius=0.05)


def _solver(tmp_path, **kw) -> NeuralTimeField:
    return NeuralTimeField(NeuralConfig(cache_dir=str(tmp_path), **{**TINY, **kw}))


def test_empty_world_gives_straight_segment_at_free_speed(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0))
    starts = np.array([[0.2, 0.2], [0.3, 1.7], [1.8, 1.0]])
    goals = np.array([[1.8, 1.8], [1.6, 0.4], [0.2, 1.1]])
    b = _solver(tmp_path, steps=20).plan(world, starts, goals, FP)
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
    b = _solver(tmp_path, steps=150).plan(world, starts, goals, FP)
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
    # Runtime-only options keep the key; training options and another world change it.
    assert _solver(tmp_path, max_steps=100).cache_path(world, FP) == first.cache_path(world, FP)
    assert _solver(tmp_path, steps=61).cache_path(world, FP) != first.cache_path(world, FP)
    other = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.1, 0.2]])
    assert first.cache_path(other, FP) != first.cache_path(world, FP)
    assert first.cache_path(world, Footprint(radius=0.1)) != first.cache_path(world, FP)


def test_training_is_deterministic_for_a_seed(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), boxes=[[1.0, 1.0, 0.4, 0.3, 0.3]])
    states = []
    for seed in (3, 3, 4):
        solver = NeuralTimeField(
            NeuralConfig(cache=False, seed=seed, **{**TINY, "steps": 4, "batch": 128})
        )
        fld = solver.field(world, FP)
        states.append(torch.cat([p.flatten() for p in fld.model.state_dict().values()]))
    assert torch.equal(states[0], states[1])
    assert not torch.equal(states[0], states[2])


def test_threads_option_is_scoped(tmp_path):
    before = torch.get_num_threads()
    world = World((0.0, 0.0, 1.0, 1.0))
    _solver(tmp_path, steps=2, threads=1).plan(world, [[0.2, 0.2]], [[0.8, 0.8]], FP)
    assert torch.get_num_threads() == before


def test_bad_queries_and_unconverged_are_reported(tmp_path):
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    solver = _solver(tmp_path, steps=5, max_steps=2, repair_vias=(), relax_iters=0)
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
    raw = _solver(tmp_path, steps=150, relax_iters=0).plan(world, starts, goals, FP)
    relaxed = _solver(tmp_path, steps=150).plan(world, starts, goals, FP)
    assert raw.ok.all() and relaxed.ok.all()
    assert (relaxed.cost <= raw.cost + 1e-9).all()
    assert relaxed.cost.sum() < raw.cost.sum()
    for p in relaxed.paths:
        assert world.exact_signed_distance(p).min() > FP.radius
        assert np.linalg.norm(p - [1.0, 1.0], axis=1).min() > 0.3


@pytest.mark.parametrize(
    ("mapping", "field"),
    [
        ({"steps": 0}, "solver.steps"),
        ({"lr": -1.0}, "solver.lr"),
        ({"band_fraction": 1.5}, "solver.band_fraction"),
        ({"device": "tpu"}, "solver.device"),
        ({"activation": "relu"}, "solver.activation"),
        ({"repair_vias": [5, 0]}, "solver.repair_vias[1]"),
        ({"speed": {"d_max": 0.01}}, "solver.speed.d_max"),
        ({"bogus": 1}, "solver.bogus"),
        ({"threads": -1}, "solver.threads"),
        ({"relax_points": 2}, "solver.relax_points"),
        ({"clamp_margin_m": -0.1}, "solver.clamp_margin_m"),
        ({"stall_steps": -1}, "solver.stall_steps"),
        ({"repair_depth": -1}, "solver.repair_depth"),
        ({"repair_growth": 0.5}, "solver.repair_growth"),
        ({"repair_beam": 0}, "solver.repair_beam"),
    ],
)
def test_config_validation_names_the_field(mapping, field):
    with pytest.raises(ConfigError) as e:
        build(NeuralConfig, mapping, field="solver")
    assert e.value.field == field


def test_mismatched_query_shapes_raise(tmp_path):
    with pytest.raises(ConfigError, match="goals"):
        _solver(tmp_path).plan(World((0, 0, 1, 1)), np.zeros((2, 2)), np.zeros((3, 2)), FP)


def test_descent_is_clamped_out_of_obstacles(tmp_path):
    # A barely trained field points straight through the disc; the SDF clamp keeps every
    # descended point at least clamp_margin_m clear of it (up to the grid's interpolation).
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.3]])
    solver = _solver(tmp_path, steps=2, clamp_margin_m=0.03, repair_vias=())
    fld = solver.field(world, FP)
    starts = np.array([[0.2, 1.02], [1.0, 0.2]])
    goals = np.array([[1.8, 0.98], [1.03, 1.8]])
    paths, _, _ = solver._descend(fld, (starts - fld.lo) / fld.scale, (goals - fld.lo) / fld.scale)
    for p in paths:
        pts = p * fld.scale + fld.lo
        clr = world.interpolate_sdf(pts) - FP.radius
        assert clr.min() > 0.03 - 0.01
    unclamped = _solver(tmp_path, steps=2, clamp_margin_m=0.0, repair_vias=())
    paths, _, _ = unclamped._descend(
        unclamped.field(world, FP), (starts - fld.lo) / fld.scale, (goals - fld.lo) / fld.scale
    )
    assert min((world.interpolate_sdf(p * fld.scale + fld.lo) - FP.radius).min() for p in paths) < 0


def test_stalled_ends_stop_early_and_say_so(tmp_path):
    # A barely trained field aims both ends straight at a flat wall; the clamp holds them
    # on its faces, head-on, so their gap stops closing: with stall_steps they stop early.
    world = World((0.0, 0.0, 2.0, 2.0), boxes=[[1.0, 0.8, 0.2, 1.6, 0.0]])
    starts, goals = np.array([[0.2, 0.8]]), np.array([[1.8, 0.8]])
    kw = dict(steps=2, max_steps=400, repair_vias=(), relax_iters=0)
    fld = _solver(tmp_path, **kw).field(world, FP)
    us, ug = (starts - fld.lo) / fld.scale, (goals - fld.lo) / fld.scale
    _, met, iters = _solver(tmp_path, stall_steps=20, **kw)._descend(fld, us, ug)
    assert not met[0] and iters[0] < 200
    _, met, iters = _solver(tmp_path, stall_steps=0, **kw)._descend(fld, us, ug)
    assert not met[0] and iters[0] == 400
    b = _solver(tmp_path, stall_steps=20, **kw).plan(world, starts, goals, FP)
    assert b.status[0] == "not_converged" and "stalled" in b.reason[0]


@pytest.mark.parametrize("beam", [1, 3])
def test_recursive_jump_points_keep_paths_free(tmp_path, beam):
    # Two staggered walls: a barely trained (straight-line) field stalls on them and the
    # repair goes down its recursive levels; whatever it returns must be free and whole.
    world = World(
        (0.0, 0.0, 2.0, 2.0), boxes=[[0.7, 0.65, 0.1, 1.3, 0.0], [1.3, 1.35, 0.1, 1.3, 0.0]]
    )
    starts = np.array([[0.3, 0.3], [0.3, 1.0], [0.4, 0.2]])
    goals = np.array([[1.7, 0.3], [1.7, 1.0], [1.6, 1.8]])
    solver = _solver(tmp_path, steps=2, repair_depth=2, repair_beam=beam, relax_iters=0)
    b = solver.plan(world, starts, goals, FP)
    assert b.ok.any()
    for i in np.nonzero(b.ok)[0]:
        p = b.paths[i]
        assert np.allclose(p[0], starts[i]) and np.allclose(p[-1], goals[i])
        dense = np.concatenate(
            [np.linspace(p[k], p[k + 1], 20, endpoint=False) for k in range(len(p) - 1)]
        )
        assert world.exact_signed_distance(dense).min() > FP.radius
        assert "jump point" in b.reason[i]


def test_reload_guard_keeps_epochs_while_the_target_ramps(tmp_path):
    # Progressive speed scaling makes the target harder every epoch, so the loss may rise
    # while alpha ramps; the guard must not throw those epochs away (only at alpha = 1).
    world = World((0.0, 0.0, 2.0, 2.0), circles=[[1.0, 1.0, 0.4]])
    solver = _solver(
        tmp_path, steps=80, epoch_steps=10, alpha_start=0.0, alpha_ramp=1.0, reload_factor=1.0001
    )
    solver.field(world, FP)
    blob = torch.load(next(tmp_path.glob("*.pt")), weights_only=True)
    losses = blob["losses"]
    assert len(losses) == 8
    assert any(b > 1.0001 * a for a, b in zip(losses, losses[1:], strict=False))
