"""World families and the BARN importer: determinism, SDF accuracy, family properties, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopath_data.errors import ConfigError, WorldError
from autopath_data.worlds import barn
from autopath_data.worlds.families import (
    FAMILIES,
    CellularConfig,
    ca_step,
    family_rng,
    grid_to_boxes,
    make_world,
)
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

PROCEDURAL = ["random_dense", "rects", "cellular", "rooms"]
DISC = Footprint(kind="disc", radius=0.2)


def _largest_share(world: World) -> float:
    counts = np.bincount(DISC.free_components(world).ravel())[1:]
    return counts.max() / counts.sum()


def _same(a: World, b: World) -> bool:
    aa, bb = a.to_arrays(), b.to_arrays()
    return all(np.array_equal(aa[k], bb[k]) for k in aa) and np.array_equal(a.sdf, b.sdf)


@pytest.mark.parametrize("family", [*PROCEDURAL, "barn"])
def test_deterministic_and_seed_dependent(family):
    a = make_world(family, {}, 3)
    b = make_world(family, {}, 3)
    c = make_world(family, {}, 4)
    assert _same(a, b) and a.content_hash == b.content_hash
    assert a.content_hash != c.content_hash
    assert a.family == family and a.seed == 3 and isinstance(a.params, dict)


def _check_sdf_accuracy(w: World, rng: np.random.Generator, n: int) -> None:
    """Grid nodes exact near obstacles; point queries within res / 2 of the exact
    analytic distance (the issue's bound); the bilinear interpolant within res / sqrt(2)."""
    res = w.resolution
    jj = rng.integers(0, w.ny, n)
    ii = rng.integers(0, w.nx, n)
    nodes = np.stack([w.xs[ii], w.ys[jj]], 1)
    exact = w.exact_signed_distance(nodes)
    node_err = np.abs(w.sdf[jj, ii] - exact)
    assert node_err[exact < w.exact_band].max(initial=0.0) <= 1e-4  # exact band
    assert node_err.max() <= 0.25 * res  # far field: nearest-candidate search
    x0, y0, x1, y1 = w.bounds
    p = rng.uniform((x0, y0), (x1, y1), (n, 2))
    exact = w.exact_signed_distance(p)
    assert np.abs(w.signed_distance(p) - exact).max() <= 0.5 * res
    assert np.abs(w.interpolate_sdf(p) - exact).max() <= res / np.sqrt(2) + 1e-6


@pytest.mark.parametrize("family", [*PROCEDURAL, "barn"])
def test_sdf_matches_exact_distance(family):
    _check_sdf_accuracy(make_world(family, {}, 1), np.random.default_rng(0), 4000)


def _random_primitives(rng: np.random.Generator, n_circles: int, n_boxes: int):
    """(circles, boxes) arrays scattered over a 4 x 4 m world, overlaps allowed."""
    circles = np.c_[rng.uniform(0, 4, (n_circles, 2)), rng.uniform(0.05, 0.6, n_circles)]
    boxes = np.c_[
        rng.uniform(0, 4, (n_boxes, 2)),
        rng.uniform(0.05, 1.5, (n_boxes, 2)),
        rng.uniform(-3, 3, n_boxes),
    ]
    return circles, boxes


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_circles=st.integers(1, 6),
    n_boxes=st.integers(0, 6),
    res=st.sampled_from([0.04, 0.05, 0.08]),
)
def test_sdf_accuracy_random_primitives(seed, n_circles, n_boxes, res):
    rng = np.random.default_rng(seed)
    circles, boxes = _random_primitives(rng, n_circles, n_boxes)
    w = World((0.0, 0.0, 4.0, 4.0), circles=circles, boxes=boxes, resolution=res)
    _check_sdf_accuracy(w, rng, 1500)


@settings(max_examples=20, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_circles=st.integers(0, 8),
    n_boxes=st.integers(0, 8),
    polygon=st.booleans(),
    res=st.sampled_from([0.04, 0.05, 0.08]),
)
def test_sdf_lower_bound_is_below_the_exact_sdf_and_within_a_cell_diagonal(
    seed, n_circles, n_boxes, polygon, res
):
    rng = np.random.default_rng(seed)
    circles, boxes = _random_primitives(rng, n_circles, n_boxes)  # overlaps included
    polys = [rng.uniform(0.5, 3.5, 2) + rng.uniform(-0.5, 0.5, (5, 2))] if polygon else []
    w = World((0.0, 0.0, 4.0, 4.0), circles=circles, boxes=boxes, polygons=polys, resolution=res)
    p = rng.uniform(-0.3, 4.3, (3000, 2))  # beyond the bounds too
    lb, exact = w.sdf_lower_bound(p), w.exact_signed_distance(p)
    # Below the exact SDF of the union and the labelled point query (float32 nodes: 1e-6).
    assert (lb <= exact + 1e-6).all()
    assert (lb <= w.signed_distance(p) + 1e-6).all()
    # And near it where it matters (inside the bounds, within the exact band): the nearest
    # node is at most half a cell diagonal away, so the gap is at most a diagonal.
    near = (p >= 0).all(1) & (p <= 4).all(1) & (np.abs(exact) < w.exact_band - res)
    if w.n_primitives:
        assert (lb[near] >= exact[near] - res * np.sqrt(2) - 1e-6).all()


def test_sdf_far_field_sees_sub_cell_primitives():
    rng = np.random.default_rng(25)
    circles = np.c_[rng.uniform(0, 4, (2, 2)), rng.uniform(0.05, 0.6, 2)]
    boxes = np.c_[rng.uniform(0, 4, (6, 2)), rng.uniform(0.05, 1.5, (6, 2)), rng.uniform(-3, 3, 6)]
    w = World((0.0, 0.0, 4.0, 4.0), circles=circles, boxes=boxes, resolution=0.08)
    p = np.array([[3.2, 1.92]])  # 1.087 m from the r = 0.05 m circle (sub-cell at 0.08 m)
    assert abs(w.signed_distance(p)[0] - w.exact_signed_distance(p)[0]) <= 0.04
    assert abs(w.sdf[24, 40] - w.exact_signed_distance(np.array([[3.2, 1.92]]))[0]) <= 1e-4


def test_registry_descriptions_and_configs():
    assert {"random_dense", "rects", "cellular", "rooms", "barn", "rosmap"} <= set(FAMILIES)
    for fam in FAMILIES.values():
        assert fam.description and callable(fam.builder)
    assert list(FAMILIES)[:6] == ["random_dense", "rects", "cellular", "rooms", "barn", "rosmap"]
    # procedural families know their bounds before building (the grid is bounded first)
    assert all(FAMILIES[f].bounds is not None for f in PROCEDURAL)
    assert FAMILIES["barn"].bounds is None and FAMILIES["rosmap"].bounds is None


def test_register_family_decorator_and_typed_params():
    from dataclasses import dataclass

    from autopath_data.worlds.families import register_family, unregister_family

    @dataclass(frozen=True)
    class EmptyConfig:
        size: float = 3.0

    @register_family(
        "empty_test", EmptyConfig, description="nothing", bounds=lambda c: (0, 0, 3, 3)
    )
    def build_empty(cfg, seed, resolution):
        return World((0.0, 0.0, cfg.size, cfg.size), resolution=resolution)

    try:
        assert FAMILIES["empty_test"].builder is build_empty
        cfg = FAMILIES["empty_test"].parse({"size": 3})
        assert cfg == EmptyConfig(3.0) and FAMILIES["empty_test"].parse(cfg) is cfg
        w = make_world("empty_test", cfg, 4, resolution=0.1)  # a typed config is taken as is
        assert (w.family, w.seed, w.params) == ("empty_test", 4, {"size": 3.0})
        assert make_world("empty_test", {"size": 3.0}, 4, resolution=0.1).content_hash == (
            w.content_hash
        )
        with pytest.raises(ConfigError) as e:
            make_world("empty_test", {"sides": 3}, 0)
        assert e.value.field == "world.params.sides"
        with pytest.raises(ValueError, match="already registered"):
            register_family("empty_test", EmptyConfig, build_empty)
    finally:
        unregister_family("empty_test")
    assert "empty_test" not in FAMILIES


# ---------------------------------------------------------------------------- errors


def test_unknown_family_lists_known():
    with pytest.raises(ConfigError) as e:
        make_world("nope", {}, 0)
    assert e.value.field == "world.family" and "random_dense" in str(e.value)


@pytest.mark.parametrize("family", PROCEDURAL)
def test_unknown_key_and_negative_size(family):
    with pytest.raises(ConfigError) as e:
        make_world(family, {"bogus": 1}, 0)
    assert e.value.field == "world.params.bogus"
    with pytest.raises(ConfigError) as e:
        make_world(family, {"size": -2.0}, 0)
    assert e.value.field == "world.params.size"


@pytest.mark.parametrize(
    ("family", "params", "field"),
    [
        ("random_dense", {"density": "high"}, "world.params.density"),
        ("random_dense", {"density": 0.9}, "world.params.density"),
        ("random_dense", {"radius_min": -0.1}, "world.params.radius_min"),
        ("rects", {"n": 2.5}, "world.params.n"),
        ("rects", {"min_gap": -1}, "world.params.min_gap"),
        ("cellular", {"fill_min": 0.4, "fill_max": 0.3}, "world.params.fill_max"),
        ("cellular", {"cell": 0}, "world.params.cell"),
        ("rooms", {"door_width": 0.3}, "world.params.door_width"),
        ("rooms", {"rows": 0}, "world.params.rows"),
        ("barn", {"margin": -1.0}, "world.params.margin"),
        ("rosmap", {}, "world.params.path"),
    ],
)
def test_bad_params_name_the_key(family, params, field):
    with pytest.raises(ConfigError) as e:
        make_world(family, params, 0)
    assert e.value.field == field


@pytest.mark.parametrize("seed", [-1, 300, 1.5])
def test_barn_seed_out_of_range(seed):
    with pytest.raises(ConfigError) as e:
        make_world("barn", {}, seed)
    assert e.value.field == "seed"


# ------------------------------------------------------------------------ random_dense


@pytest.mark.parametrize("density", [0.1, 0.25])
def test_random_dense_density_and_connectivity(density):
    w = make_world("random_dense", {"density": density}, 5)
    t = 0.1
    inner = w.occupancy[:, (w.xs > t) & (w.xs < 10 - t)][(w.ys > t) & (w.ys < 10 - t)]
    assert abs(inner.mean() - density) < 0.02
    assert len(w.circles) > 5 and np.any(np.abs(w.boxes[4:, 4]) > 0.01)
    assert w.occupancy[1, 1:-1].all() and w.occupancy[1:-1, -2].all()  # walls (edge nodes: sdf 0)
    assert _largest_share(w) >= 0.8  # min_connected


def test_random_dense_no_walls_and_too_dense():
    w = make_world("random_dense", {"walls": False, "density": 0.05}, 0)
    assert not w.occupancy[1].all()
    with pytest.raises(WorldError, match="connected"):
        make_world("random_dense", {"density": 0.5, "min_connected": 1.0, "max_tries": 2}, 0)


# ------------------------------------------------------------------------------ rects


def test_rects_sides_gap_and_walls():
    for seed in range(4):
        w = make_world("rects", {}, seed)
        r = w.boxes[4:]  # after the 4 walls
        assert len(r) == 10 and np.all(r[:, 4] == 0)
        assert np.all((r[:, 2:4] >= 0.5 - 1e-9) & (r[:, 2:4] <= 2.0 + 1e-9))
        lo, hi = r[:, :2] - r[:, 2:4] / 2, r[:, :2] + r[:, 2:4] / 2
        for i in range(10):
            for j in range(i + 1, 10):
                sep = max(
                    lo[j, 0] - hi[i, 0],
                    lo[i, 0] - hi[j, 0],
                    lo[j, 1] - hi[i, 1],
                    lo[i, 1] - hi[j, 1],
                )
                assert sep >= 1.0 - 1e-9
        assert _largest_share(w) == 1.0


def test_rects_unit_box_and_jam():
    w = make_world("rects", {"size": 1.0, "wall_thickness": 0.01}, 0, resolution=0.01)
    assert w.bounds == (0.0, 0.0, 1.0, 1.0) and len(w.boxes) == 14
    with pytest.raises(WorldError, match="rects"):
        make_world("rects", {"n": 60, "max_tries": 2000}, 0)


# --------------------------------------------------------------------------- cellular


def test_ca_step_matches_neighbour_count_rule():
    rng = np.random.default_rng(1)
    occ = rng.random((12, 15)) < 0.4
    out = ca_step(occ, 5, 1, walls=True)
    pad = np.pad(occ, 1, constant_values=True)
    for j in range(12):
        for i in range(15):
            n = pad[j : j + 3, i : i + 3].sum() - pad[j + 1, i + 1]
            assert out[j, i] == (True if n >= 5 else False if n <= 1 else occ[j, i])


def test_grid_to_boxes_covers_exactly_the_cells():
    from autopath_data.worlds.families import cellular_grid

    occ = cellular_grid(CellularConfig(), family_rng(2))
    boxes = grid_to_boxes(occ, (1.0, -2.0), 0.15)
    assert len(boxes) < occ.sum() / 2  # merged
    cov = np.zeros(occ.shape, dtype=int)
    for x, y, ln, wd, _ in boxes:
        i0, j0 = round((x - ln / 2 - 1.0) / 0.15), round((y - wd / 2 + 2.0) / 0.15)
        cov[j0 : j0 + round(wd / 0.15), i0 : i0 + round(ln / 0.15)] += 1
    assert np.array_equal(cov, occ.astype(int))  # no gaps, no overlaps


def test_cellular_connected_for_footprint_and_fill():
    for seed in range(3):
        w = make_world("cellular", {}, seed)
        assert w.bounds == (0.0, 0.0, 10.0, 10.0)
        assert 0.03 < 1 - w.free_fraction() < 0.5
        assert _largest_share(w) >= 0.97
    with pytest.raises(WorldError, match="connected"):
        make_world(
            "cellular",
            {"fill_min": 0.5, "fill_max": 0.5, "smooth_min": 0, "smooth_max": 0, "max_tries": 3},
            0,
        )


# ------------------------------------------------------------------------------ rooms


def test_rooms_all_reachable_with_long_walls_and_doors():
    for seed in range(4):
        w = make_world("rooms", {}, seed)
        assert _largest_share(w) == 1.0
        assert w.boxes[:, 2:4].max() >= 10.0 - 1e-9 and (w.boxes[4:, 2:4].max(1) > 2.0).any()
    # door gaps narrower than the footprint are rejected at config time
    with pytest.raises(ConfigError):
        make_world("rooms", {"door_width": 0.35, "robot_radius": 0.2}, 0)
    w = make_world("rooms", {"corridor": False, "rows": 2, "cols": 4, "extra_door_prob": 0.0}, 7)
    assert _largest_share(w) == 1.0


# ------------------------------------------------------------------------------- BARN


def test_barn_all_300_worlds_load():
    counts = []
    for i in range(barn.BARN_N_WORLDS):
        xy = barn.barn_cylinders(i)
        counts.append(len(xy))
        assert np.all((xy[:, 0] > -4.5) & (xy[:, 0] < 0) & (xy[:, 1] > 0) & (xy[:, 1] < 10))
        path = barn.barn_reference_path(i)
        # exact clearance of the densified path to the cylinder surfaces (claimed 0.225 m)
        t = np.linspace(0, 1, 8, endpoint=False)
        q = (path[:-1, None] * (1 - t)[None, :, None] + path[1:, None] * t[None, :, None]).reshape(
            -1, 2
        )
        d = (
            np.hypot(q[:, None, 0] - xy[None, :, 0], q[:, None, 1] - xy[None, :, 1]).min(1)
            - barn.BARN_RADIUS
        )
        assert d.min() >= 0.225 - 1e-6
    assert sum(counts) == 78925 and min(counts) > 100
    w = make_world("barn", {}, 299, resolution=0.1)
    assert len(w.circles) == counts[-1] and np.all(w.circles[:, 2] == 0.075)
    pts = np.array([barn.BARN_START[:2], barn.BARN_GOAL])
    assert w.in_bounds(pts, margin=1.0).all() and (w.signed_distance(pts) > 1.0).all()


def _barn_sdf_clearance(indices, resolution=0.04):
    for i in indices:
        w = make_world("barn", {}, i, resolution)
        path = barn.barn_reference_path(i)
        t = np.linspace(0, 1, 8, endpoint=False)
        q = (path[:-1, None] * (1 - t)[None, :, None] + path[1:, None] * t[None, :, None]).reshape(
            -1, 2
        )
        # 0.2 m disc: BARN's paths keep >= 0.225 m from every cylinder surface, so >= 0.025 m
        # of disc clearance; `signed_distance` is exact to a small fraction of a cell.
        assert (DISC.clearance(w, q) >= 0.02).all(), i
        assert DISC.is_free(w, path).all()


def test_barn_reference_paths_clear_under_sdf_test_worlds():
    _barn_sdf_clearance(barn.BARN_TEST_WORLDS)


def test_barn_reference_paths_clear_under_sdf_all():
    # All 300 (the acceptance); a coarser grid keeps it fast, the queries stay exact.
    _barn_sdf_clearance(range(barn.BARN_N_WORLDS), resolution=0.1)


def test_barn_reference_path_formula_and_constants():
    p = barn.barn_reference_path(0)
    assert np.allclose(p[0], (26 * 0.15 - 0.075 - 4.5, 0 * 0.15 + 0.075 + 5))
    assert np.all(np.abs(np.diff(p, axis=0)).max(1) <= 0.15 + 1e-9)  # 8-connected cells
    assert len(barn.BARN_TEST_WORLDS) == 50 and barn.BARN_TEST_WORLDS[1] == 6
    lab = DISC.free_components(make_world("barn", {}, 0))
    s, g = DISC.component_of(
        make_world("barn", {}, 0), np.array([barn.BARN_START[:2], barn.BARN_GOAL]), lab
    )
    assert s == g != 0


# ------------------------------------------------------------------ bounded inputs
@pytest.mark.parametrize(
    ("family", "params", "field", "needle"),
    [
        ("random_dense", {"size": float("inf")}, "world.params.size", "(0, 1000] m, got inf"),
        ("random_dense", {"size": 1e6}, "world.params.size", "(0, 1000] m"),
        ("random_dense", {"max_obstacles": 10**9}, "world.params.max_obstacles", "10^6"),
        ("random_dense", {"radius_max": float("inf")}, "world.params.radius_max", "(0, 100]"),
        ("random_dense", {"density": float("nan")}, "world.params.density", "[0, 0.6]"),
        ("random_dense", {"max_tries": 10**9}, "world.params.max_tries", "[1, 10000]"),
        ("rects", {"n": 10**6}, "world.params.n", "[0, 500]"),
        ("rects", {"max_tries": 10**12}, "world.params.max_tries", "[1, 1_000_000]"),
        ("rects", {"min_gap": float("inf")}, "world.params.min_gap", "[0, 10] m"),
        ("cellular", {"cell": 1e-7}, "world.params.cell", "connectivity raster"),
        ("cellular", {"smooth_max": 10**9}, "world.params.smooth_max", "[0, 100]"),
        ("rooms", {"rows": 10**4}, "world.params.rows", "[1, 100]"),
        ("rooms", {"wall_thickness": float("inf")}, "world.params.wall_thickness", "must be"),
    ],
)
def test_family_params_are_bounded(family, params, field, needle):
    needle = needle.replace("10^6", "1_000_000")
    with pytest.raises(ConfigError) as e:
        make_world(family, params, 0)
    assert e.value.field == field, str(e.value)
    assert needle in str(e.value), str(e.value)


@pytest.mark.parametrize("res", [float("inf"), float("nan"), 1e-9, 1e6])
def test_make_world_resolution_bounded(res):
    with pytest.raises(ConfigError) as e:
        make_world("rects", {}, 0, resolution=res)
    assert e.value.field == "resolution"


def test_make_world_grid_bounded_before_building():
    import tracemalloc

    # refused before any grid exists: building 625 M nodes would trace gigabytes
    tracemalloc.start()
    with pytest.raises(ConfigError, match="exceeds 100_000_000 nodes") as e:
        make_world("random_dense", {"size": 1000.0}, 0, resolution=0.04)
    peak_mb = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    assert e.value.field == "resolution" and peak_mb < 50, peak_mb
    with pytest.raises(WorldError, match="exceeds"):
        World((0.0, 0.0, 1e5, 1e5), resolution=1.0)
