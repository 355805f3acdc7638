"""autopath_data.geometry: the pure planar helpers, against hand-computed cases and formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopath_data.geometry import (
    CELL_TOP,
    arclength,
    cell_corners,
    chord_deviation,
    finite_bilinear,
    grid_cell,
    nodes_in_bounds,
    path_length,
    point_polyline_distance,
    resample_by_count,
    resample_by_spacing,
    resample_polylines,
    scalar_bilinear,
    segment_offset,
    split_polylines,
    to_frame,
    turning_per_metre,
    wrap_angle,
)

# A 4 x 3 node grid (nx = 4, ny = 3) with node 0 at (1, 2) m, 0.5 m apart.
ORIGIN, RES, SHAPE = (1.0, 2.0), 0.5, (3, 4)


# ----------------------------------------------------------------------- grids
def test_grid_cell_inside_the_grid():
    pts = np.array([[1.75, 2.25], [1.0, 2.0], [2.0, 2.5], [2.375, 2.875]])
    i, j, tx, ty = grid_cell(pts, ORIGIN, RES, SHAPE)
    assert i.dtype == np.int64 and j.dtype == np.int64
    assert i.tolist() == [1, 0, 2, 2] and j.tolist() == [0, 0, 1, 1]
    np.testing.assert_allclose(tx, [0.5, 0.0, 0.0, 0.75], atol=1e-12)
    np.testing.assert_allclose(ty, [0.5, 0.0, 0.0, 0.75], atol=1e-12)


def test_grid_cell_clamps_to_the_border_cells():
    # the last node (2.5, 3.0) and points far outside land in the last / first cell
    pts = np.array([[2.5, 3.0], [100.0, -100.0], [-5.0, 50.0], [np.inf, -np.inf]])
    i, j, tx, ty = grid_cell(pts, ORIGIN, RES, SHAPE)
    assert i.tolist() == [2, 2, 0, 2] and j.tolist() == [1, 0, 1, 0]
    top = 1.0 - (CELL_TOP - 1.0)  # just below 1: the corner i + 1 is the last node
    np.testing.assert_allclose(tx, [top, top, 0.0, top], atol=1e-9)
    np.testing.assert_allclose(ty, [top, 0.0, top, 0.0], atol=1e-9)
    assert (i + 1 < SHAPE[1]).all() and (j + 1 < SHAPE[0]).all()


def test_cell_corners_order():
    g = np.arange(12).reshape(SHAPE)  # g[j, i] = 4 j + i
    c = cell_corners(g, np.array([0, 2]), np.array([1, 0]))
    assert c.tolist() == [[4, 5, 8, 9], [2, 3, 6, 7]]


def test_scalar_bilinear_reproduces_bilinear_functions():
    # bilinear interpolation is exact for f = a + b x + c y + d x y
    xs = ORIGIN[0] + RES * np.arange(SHAPE[1])
    ys = ORIGIN[1] + RES * np.arange(SHAPE[0])
    gx, gy = np.meshgrid(xs, ys)

    def f(x, y):
        return 0.3 - 1.5 * x + 2.0 * y + 0.7 * x * y

    sample = scalar_bilinear(f(gx, gy), ORIGIN, RES)
    rng = np.random.default_rng(0)
    for x, y in rng.uniform([1.0, 2.0], [2.5, 3.0], size=(200, 2)):
        assert sample(float(x), float(y)) == pytest.approx(f(x, y), abs=1e-12)
    # outside: the value at the clamped point (the border is a straight edge of the grid)
    assert sample(1.5, -10.0) == pytest.approx(f(1.5, 2.0), abs=1e-12)
    assert sample(9.0, 2.5) == pytest.approx(f(2.5, 2.5), abs=1e-5)
    assert isinstance(sample(1.2, 2.2), float)


# ---------------------------------------------------------------- angles, frames
def test_wrap_angle():
    a = np.array([0.0, 1.5 * math.pi, math.pi, -math.pi, 2 * math.pi + 0.25, -0.25])
    np.testing.assert_allclose(
        wrap_angle(a), [0.0, -0.5 * math.pi, -math.pi, -math.pi, 0.25, -0.25]
    )


def test_to_frame_rotates_by_minus_yaw():
    v = np.array([[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]] * 2)  # [2, 3, 2]
    out = to_frame(v, np.array([math.pi / 2, math.pi]))
    np.testing.assert_allclose(out[0], [[0.0, -1.0], [1.0, 0.0], [1.0, -1.0]], atol=1e-15)
    np.testing.assert_allclose(out[1], [[-1.0, 0.0], [0.0, -1.0], [-1.0, -1.0]], atol=1e-15)
    # lengths are kept
    rng = np.random.default_rng(1)
    w = rng.normal(size=(5, 7, 2))
    r = to_frame(w, rng.uniform(-4, 4, 5))
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), np.linalg.norm(w, axis=-1))


# ------------------------------------------------------------------- polylines
L_PATH = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])  # 3 m east, then 4 m north


def test_length_and_arclength():
    assert path_length(L_PATH) == 7.0
    assert arclength(L_PATH).tolist() == [0.0, 3.0, 7.0]
    assert path_length(L_PATH[:1]) == 0.0 and arclength(L_PATH[:1]).tolist() == [0.0]


def test_resample_by_count_and_spacing():
    pts = resample_by_count(L_PATH, 8)  # every metre
    expected = [[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2], [3, 3], [3, 4]]
    np.testing.assert_allclose(pts, expected, atol=1e-12)
    assert resample_by_count(np.array([[2.0, 1.0], [2.0, 1.0]]), 3).tolist() == [[2, 1]] * 3
    sp = resample_by_spacing(L_PATH, 2.0)  # ceil(7 / 2) + 1 = 5 points, 1.75 m apart
    assert len(sp) == 5
    np.testing.assert_allclose(np.linalg.norm(np.diff(sp, axis=0), axis=1)[:1], [1.75])
    np.testing.assert_allclose(sp[[0, -1]], L_PATH[[0, -1]])


def test_resample_polylines_batched():
    batch = np.stack([L_PATH, L_PATH[::-1] * 2.0])  # [2, 3, 2]
    out = resample_polylines(batch, 8)
    np.testing.assert_allclose(out[0], resample_by_count(L_PATH, 8), atol=1e-12)
    np.testing.assert_allclose(out[1], resample_by_count(L_PATH[::-1] * 2.0, 8), atol=1e-12)
    ragged = resample_polylines([L_PATH, np.array([[0.0, 0.0], [0.0, -2.0]])], 3)
    np.testing.assert_allclose(ragged[1], [[0, 0], [0, -1], [0, -2]], atol=1e-12)
    np.testing.assert_allclose(ragged[0], [[0, 0], [3, 0.5], [3, 4]], atol=1e-12)


def test_turning_per_metre():
    assert turning_per_metre(L_PATH) == pytest.approx(90.0 / 7.0)
    assert turning_per_metre(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])) == 0.0
    zigzag = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0]])  # left then right
    assert turning_per_metre(zigzag) == pytest.approx(180.0 / 3.0)


def test_segment_offset_cases():
    a, b = np.array([0.0, 0.0]), np.array([2.0, 0.0])
    p = np.array([[1.0, 1.0], [3.0, 1.0], [-1.0, 0.0], [0.5, -0.25]])
    np.testing.assert_allclose(
        segment_offset(p, a, b), [[0, 1], [1, 1], [-1, 0], [0, -0.25]], atol=1e-15
    )
    # a degenerate segment is its end point
    np.testing.assert_allclose(segment_offset(p, a, a), p)


def test_point_polyline_distance():
    pts = np.array([[0.5, 0.2], [4.0, 4.0], [3.0, 2.0], [-3.0, 4.0]])
    d = point_polyline_distance(pts, L_PATH)
    np.testing.assert_allclose(d, [0.2, 1.0, 0.0, 5.0], atol=1e-12)
    # one-point polyline: distance to the point
    one = point_polyline_distance(pts, L_PATH[1:2])
    np.testing.assert_allclose(one, np.hypot(pts[:, 0] - 3.0, pts[:, 1]))
    # batched: one polyline per row [B, K, 2], points [B, M, 2]
    lines = np.stack([L_PATH, L_PATH + [10.0, 0.0]])
    pb = np.stack([pts, pts + [10.0, 0.0]])
    np.testing.assert_allclose(point_polyline_distance(pb, lines), np.stack([d, d]), atol=1e-12)


def test_chord_deviation():
    bump = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    assert chord_deviation(bump, resample_by_count(bump, 2)) == pytest.approx(1.0)
    assert chord_deviation(bump, resample_by_count(bump, 3)) == pytest.approx(0.0, abs=1e-12)
    # the vertex (3, 0) against the chord from (0, 0) to (3, 4): |4 * 3| / 5
    assert chord_deviation(L_PATH, resample_by_count(L_PATH, 2)) == pytest.approx(12.0 / 5.0)
    line = np.array([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0]])
    assert chord_deviation(line, resample_by_count(line, 4)) == pytest.approx(0.0, abs=1e-12)


def test_finite_bilinear_renormalises_over_finite_corners():
    inf = math.inf
    grid = np.array([[1.0, 3.0, inf], [5.0, inf, inf]])  # [ny=2, nx=3], unit cells from (0, 0)
    pts = np.array([[0.5, 0.5], [0.25, 0.0], [1.0, 0.0], [1.6, 0.5]])
    v = finite_bilinear(grid, *grid_cell(pts, (0.0, 0.0), 1.0, grid.shape))
    # (0.5, 0.5): corners 1, 3, 5 (weights 1/4 each, inf dropped) -> (9/4) / (3/4) = 3
    assert v[0] == pytest.approx(3.0)
    assert v[1] == pytest.approx(0.75 * 1 + 0.25 * 3)  # on the bottom edge
    assert v[2] == pytest.approx(3.0)  # on a finite node
    assert v[3] == pytest.approx(3.0)  # the one finite corner of its cell
    # On an inf node whose finite neighbours carry no weight: the smallest finite corner;
    # no finite corner at all: inf.
    grid = np.array([[inf, 2.0, inf], [4.0, inf, inf]])
    pts = np.array([[0.0, 0.0], [1.5, 0.5]])
    v = finite_bilinear(grid, *grid_cell(pts, (0.0, 0.0), 1.0, grid.shape))
    assert v[0] == 2.0
    grid[0, 1] = inf
    v = finite_bilinear(grid, *grid_cell(pts, (0.0, 0.0), 1.0, grid.shape))
    assert v[0] == 4.0 and v[1] == inf


def test_split_polylines_pieces_and_lengths():
    paths = [np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.25]]), np.zeros((1, 2))]
    pc = split_polylines(paths, 0.5)
    assert pc.n == 2 and pc.keep.tolist() == [0]
    assert pc.m.tolist() == [2, 1]  # 1 m in 2 pieces, 0.25 m in one
    np.testing.assert_allclose(pc.mid, [[0.25, 0.0], [0.75, 0.0], [1.0, 0.125]])
    np.testing.assert_allclose(pc.piece, [0.5, 0.5, 0.25])
    np.testing.assert_allclose(pc.per_polyline(np.ones(3)), [3.0])
    np.testing.assert_allclose(pc.lengths(), [1.25, np.nan])
    assert split_polylines([np.zeros((1, 2))], 0.5) is None


def test_nodes_in_bounds():
    xs = ys = np.arange(5.0)
    m = nodes_in_bounds(xs, ys, (0.0, 0.0, 4.0, 4.0), 1.0)
    assert m.shape == (5, 5) and m.sum() == 9 and m[1:4, 1:4].all()
