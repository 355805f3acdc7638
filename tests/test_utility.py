"""Stage II utility: every term against hand-computed values on constructed paths, CVaR on
known distributions, and one execution through an obstacle in a constructed world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopath_data.config import build
from autopath_data.errors import ConfigError
from autopath_data.train.utility import (
    UtilityConfig,
    action_change,
    curvature_variation,
    cvar,
    discrete_curvature,
    excess_length,
    phi,
    resample_by_spacing,
    score,
    segment_length_variation,
)

EPS = 1e-6


def _phi(x, a, b):  # the paper's formula, written out
    return math.tanh(b * x / (a + 1e-6))


def _score(points, rho, dist, action=None, prev=None, success=True, cfg=None, **kw):
    cfg = cfg or UtilityConfig()
    p = np.asarray(points, float)[None]
    length = np.linalg.norm(np.diff(p[0], axis=0), axis=1).sum()
    a = np.zeros((1, 12)) if action is None else np.asarray(action, float)[None]
    b = np.zeros((1, 12)) if prev is None else np.asarray(prev, float)[None]
    return score(
        cfg,
        success=np.array([success]),
        shape_points=p,
        length=np.array([length]),
        rho=np.array([rho]),
        distance=np.asarray(dist, float)[None],
        action=a,
        prev_action=b,
        **kw,
    )


# -- phi and CVaR ---------------------------------------------------------------------------
def test_phi_is_the_papers_squashing():
    assert phi(0.0, 0.15, 0.74) == 0.0
    assert phi(0.3, 0.15, 0.74) == pytest.approx(math.tanh(0.74 * 0.3 / 0.150001), abs=1e-15)
    assert phi(1e9, 0.36, 0.56) == pytest.approx(1.0)


def test_cvar_of_known_distributions():
    v = np.arange(1.0, 101.0)
    assert cvar(v, 0.10) == pytest.approx(95.5)  # mean of 91..100
    assert cvar(v, 0.05) == pytest.approx(98.0)
    # k = 0.3 * 4 = 1.2 samples: the maximum and 0.2 of the next
    assert cvar(np.array([1.0, 2.0, 3.0, 4.0]), 0.3) == pytest.approx((4 + 0.2 * 3) / 1.2)
    assert cvar(np.array([5.0, 1.0]), 0.1) == pytest.approx(5.0)  # k < 1: the maximum
    # Exp(1): CVaR_eta = VaR + 1 = ln(1 / eta) + 1; U(0, 1): 1 - eta / 2
    rng = np.random.default_rng(0)
    assert cvar(rng.exponential(1.0, 400_000), 0.1) == pytest.approx(math.log(10) + 1, rel=5e-3)
    assert cvar(rng.random(400_000), 0.1) == pytest.approx(0.95, abs=2e-3)


def test_cvar_rows_and_masks():
    v = np.array([[1.0, 2.0, 3.0, 100.0], [10.0, 20.0, 0.0, 0.0]])
    mask = np.array([[True, True, True, False], [True, True, False, False]])
    out = cvar(v, 0.5, mask)
    assert out == pytest.approx([(3 + 0.5 * 2) / 1.5, 20.0])
    assert cvar(np.zeros((1, 3)), 0.1, np.zeros((1, 3), bool))[0] == 0.0


# -- shape terms on constructed paths -------------------------------------------------------
def test_straight_evenly_spaced_path_costs_only_the_clearance():
    x = np.linspace(0.0, 2.0, 9)
    pts = np.stack([x, 0 * x], -1)
    assert np.allclose(discrete_curvature(pts[None]), 0.0)
    assert curvature_variation(pts[None])[0] == 0.0
    assert segment_length_variation(pts[None])[0] == 0.0
    assert excess_length(2.0, 2.0)[()] == 0.0
    t = _score(pts, rho=2.0, dist=np.full(50, 1.0))  # 1 m clear everywhere: no margin
    for name in ("safe", "len", "curv_var", "len_var", "temp"):
        assert t.terms[name][0] == 0.0
    assert t.U[0] == 1.0  # success alone


def test_circle_arc_has_curvature_1_over_r_and_no_variation():
    r = 1.5
    a = np.linspace(0.0, 1.2, 12)
    pts = np.stack([r * np.sin(a), r * (1 - np.cos(a))], -1)  # left turn from the origin
    assert np.allclose(discrete_curvature(pts[None]), 1.0 / r, atol=1e-12)
    assert curvature_variation(pts[None])[0] == pytest.approx(0.0, abs=1e-12)
    assert discrete_curvature(pts[None], "turning")[0] == pytest.approx(
        np.full(10, 1.0 / r), rel=1e-2
    )


def test_zig_zag_by_hand():
    pts = np.array([[0, 0], [1, 1], [2, 0], [3, 1], [4, 0]], float)
    # kappa at (1,1): u = (1,1), v = (1,-1): 2 * (-2) / (sqrt2 sqrt2 2) = -1; then +1, -1
    assert discrete_curvature(pts[None])[0] == pytest.approx([-1.0, 1.0, -1.0])
    assert curvature_variation(pts[None])[0] == pytest.approx((2 + 2) / (5 - 3))
    assert segment_length_variation(pts[None])[0] == pytest.approx(0.0)
    rho = 4.0
    d_len = (4 * math.sqrt(2) - 4) / (4 + EPS)
    t = _score(pts, rho, dist=np.full(10, 2.0))
    assert t.stats["delta_L"][0] == pytest.approx(d_len)
    assert t.terms["len"][0] == pytest.approx(-_phi(d_len, 0.15, 0.74))
    assert t.terms["curv_var"][0] == pytest.approx(-_phi(2.0, 0.36, 0.56))
    assert t.U[0] == pytest.approx(
        1 - 1.59 * _phi(d_len, 0.15, 0.74) - 0.98 * _phi(2.0, 0.36, 0.56)
    )


def test_uneven_spacing_by_hand():
    pts = np.array([[0, 0], [1, 0], [3, 0], [4, 0]], float)
    # d = 1, 2, 1: (|1| + |-1|) / (N - 1 = 3) over mean d = 4/3 -> 0.5
    assert segment_length_variation(pts[None])[0] == pytest.approx((2 / 3) / (4 / 3 + EPS))
    t = _score(pts, rho=4.0, dist=np.full(10, 2.0))
    assert t.terms["len_var"][0] == pytest.approx(-_phi(0.5, 0.0409, 0.96), rel=1e-6)
    assert t.terms["curv_var"][0] == 0.0 and t.terms["len"][0] == 0.0


def test_short_goal_uses_rho_min_and_detours_count():
    # rho below rho_min: the excess is divided by rho_min (0.8 m)
    assert excess_length(1.0, 0.5)[()] == pytest.approx(0.5 / (0.8 + EPS))
    assert excess_length(0.4, 0.5)[()] == 0.0  # shorter than rho: no excess


def test_temporal_term_spaces_and_the_first_trial():
    a = np.zeros(12)
    b = np.zeros(12)
    a[0], a[1] = 0.3, 0.4
    assert action_change(a[None], b[None])[0] == pytest.approx(0.5)
    lat = math.hypot(math.atanh(0.3), math.atanh(0.4))
    assert action_change(a[None], b[None], "latent")[0] == pytest.approx(lat)
    pts = np.stack([np.linspace(0, 1, 5), np.zeros(5)], -1)
    t = _score(pts, 1.0, np.full(5, 2.0), a, b)
    assert t.terms["temp"][0] == pytest.approx(-_phi(0.5, 0.32, 0.82))
    skip = _score(pts, 1.0, np.full(5, 2.0), a, b, has_prev=np.array([False]))
    assert skip.terms["temp"][0] == 0.0
    zero = _score(pts, 1.0, np.full(5, 2.0), a, b, has_prev=np.array([False]),
                  cfg=UtilityConfig(temp_without_previous="zero"))  # fmt: skip
    assert zero.terms["temp"][0] == t.terms["temp"][0]


def test_safety_margins_and_ablation():
    pts = np.stack([np.linspace(0, 1, 5), np.zeros(5)], -1)
    dist = np.array([1.0] * 18 + [0.1, -0.2])  # D_t: 18 clear samples, two close ones
    t = _score(pts, 1.0, dist)
    # m = max(0, 0.6 - D): 0 x 18, 0.5, 0.8; worst 10 % of 20 = 2 samples: 0.65
    assert t.stats["cvar_margin"][0] == pytest.approx(0.65)
    assert t.terms["safe"][0] == pytest.approx(-_phi(0.65, 0.6, 1.0))
    assert t.U[0] == pytest.approx(1 - 1.0 * _phi(0.65, 0.6, 1.0))
    cfg = build(UtilityConfig, {"safe": {"alpha": 0.6, "beta": 1.0, "weight": 1.0,
                                         "enabled": False}})  # fmt: skip
    off = _score(pts, 1.0, dist, cfg=cfg)
    assert off.terms["safe"][0] == t.terms["safe"][0]  # still reported
    assert off.U[0] == 1.0  # but left out of U
    assert cfg.active == ("len", "curv_var", "len_var", "temp")


def test_resample_by_spacing_is_even_in_arc_length():
    p = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [0.5, 0], [0.5, 0]]], float)
    q, mask = resample_by_spacing(p, 0.1)
    assert mask.sum(1).tolist() == [21, 6]
    d = np.linalg.norm(np.diff(q[0], axis=0), axis=1)
    assert np.allclose(d, 0.1)
    assert np.allclose(q[1, 5:], [0.5, 0.0])  # padded with the end


def test_config_validation_names_the_field():
    with pytest.raises(ConfigError, match="utility.cvar_eta"):
        build(UtilityConfig, {"cvar_eta": 0.0}, "utility")
    with pytest.raises(ConfigError, match="utility.len.alpha"):
        build(UtilityConfig, {"len": {"alpha": -1, "beta": 1, "weight": 1}}, "utility")
    with pytest.raises(ConfigError, match="utility.curvature"):
        build(UtilityConfig, {"curvature": "spline"}, "utility")


# -- execution in a constructed world ------------------------------------------------------
def test_straight_path_through_an_obstacle(tmp_path):
    """A disc obstacle on the straight decoded path: collision, no success, and the CVaR of
    the margins equals its value for the exact distance profile."""
    from autopath_data.pipeline.recipe import load_recipe
    from autopath_data.train.contexts import ContextConfig, Contexts, ContextSource, _World
    from autopath_data.worlds.collision import PathValidator
    from autopath_data.worlds.world import World

    recipe = load_recipe("paper")
    space = recipe.canonical.action
    a = np.zeros(12)  # theta 0, r_i = r_i_max / 2: evenly spaced points on the x axis
    end = space.n / (space.n + 1) * space.r_max / 2  # 1.714 m
    cx, rad = 0.5 * end, 0.3
    world = World(bounds=(-3.0, -3.0, 3.0, 3.0), circles=np.array([[cx - 1.0, 0.5, rad]]))
    src = ContextSource(recipe, ContextConfig(), "train")
    src.worlds = [_World(world, PathValidator(world, recipe.footprint, clearance=False), 0)]
    pose = np.array([[-1.0, 0.5, 0.0]])
    ctx = Contexts(
        sdf=np.zeros((1, 105, 105), np.float32), rho=np.array([end]),
        prev_action=np.zeros((1, 12), np.float32), last_action=np.zeros((1, 12), np.float32),
        has_prev=np.array([False]), pose=pose, frame_yaw=np.array([0.0]),
        goal=pose[:, :2] + [end, 0.0], goal_s=np.array([[end, 0.0]]),
        world=np.array([0]), route=np.array([0]), step=np.array([0]),
    )  # fmt: skip
    ex = src.execute(ctx, a[None], UtilityConfig())
    assert ex.collision[0] and not ex.success[0] and ex.reached[0]
    u = ex.utility
    assert u.stats["length"][0] == pytest.approx(end, rel=1e-6)
    assert u.stats["delta_kappa"][0] == pytest.approx(0.0, abs=1e-6)
    assert u.stats["delta_l"][0] == pytest.approx(0.0, abs=1e-9)
    assert u.stats["delta_L"][0] == pytest.approx(0.0, abs=1e-6)
    assert u.stats["turn_deg_per_m"][0] == pytest.approx(0.0, abs=1e-6)
    # exact profile: D(x) = |x - cx| - rad - 0.2 (inflation), m = 0.6 - D; the worst 10 % of
    # the length is |x - cx| <= 0.05 end, where m = 1.1 - |x - cx| -> mean 1.1 - 0.025 end
    want = 0.6 + rad + 0.2 - 0.025 * end
    assert u.stats["cvar_margin"][0] == pytest.approx(want, abs=0.02)  # bilinear grid SDF
    assert u.terms["succ"][0] == 0.0
    assert u.U[0] == pytest.approx(-_phi(u.stats["cvar_margin"][0], 0.6, 1.0), abs=1e-9)
    # the same path moved 1 m off the obstacle is free and reaches the goal
    ctx.pose = pose + [0.0, -1.2, 0.0]
    ctx.goal = ctx.pose[:, :2] + [end, 0.0]
    ok = src.execute(ctx, a[None], UtilityConfig())
    assert ok.success[0] and not ok.collision[0]
    assert ok.utility.terms["safe"][0] > u.terms["safe"][0]


def test_turn_measure_by_hand():
    from autopath_data.train.contexts import _turning_per_metre

    pts = np.array([[0, 0], [1, 1], [2, 0], [3, 1], [4, 0]], float)
    assert _turning_per_metre(pts[None])[0] == pytest.approx(3 * 90 / (4 * math.sqrt(2)))
