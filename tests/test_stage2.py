"""Stage II: PPO on the utility (toy), contexts built by the dataset's code, a short run that is
deterministic and resumable, checkpoints that load like Stage I's, config and CLI errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from autopath_data.config import to_dict
from autopath_data.errors import ConfigError
from autopath_data.train import cli
from autopath_data.train.model import GaussianPathPrior, PriorConfig, gaussian_log_prob
from autopath_data.train.stage1 import load_checkpoint, model_from_checkpoint
from autopath_data.train.stage2 import (
    advantages,
    make_config,
    ppo_loss,
    ppo_update,
    train_stage2,
)

TINY = PriorConfig(channels=(4, 8, 8, 8), features=32, hidden=64)
SMALL_WORLDS = ["world.params.size=5.0"]
CONTEXTS = {
    "worlds": 2,
    "eval_worlds": 1,
    "routes_per_world": 4,
    "eval_routes_per_world": 2,
    "min_route_length": 2.0,
    "max_route_length": 4.0,
}


def _toy_state(b: int = 2, grid: int = 16) -> dict:
    g = torch.Generator().manual_seed(0)
    return {
        "sdf": torch.rand(b, 1, grid, grid, generator=g),
        "rho": torch.full((b,), 2.0),
        "prev_action": torch.zeros(b, 12),
    }


def _toy_model() -> GaussianPathPrior:
    torch.manual_seed(0)
    m = GaussianPathPrior(PriorConfig(grid=16, channels=(4, 4), features=8, hidden=16))
    m.init_output(torch.zeros(12), torch.full((12,), -1.0))
    return m


@pytest.fixture(scope="module")
def recipe():
    from autopath_data.pipeline.recipe import load_recipe

    return load_recipe("paper", SMALL_WORLDS)


@pytest.fixture(scope="module")
def init_ckpt(tmp_path_factory):
    torch.manual_seed(0)
    model = GaussianPathPrior(TINY)
    model.init_output(torch.zeros(12), torch.full((12,), -1.5))
    path = tmp_path_factory.mktemp("prior") / "last.pt"
    torch.save(
        {
            "format": 1,
            "model": model.state_dict(),
            "config": {"model": to_dict(TINY), "use_prev_action": False, "seed": 0},
            "fingerprint": "test",
            "dataset": "",
            "step": 0,
            "epoch": 0,
            "history": [],
        },
        path,
    )
    return path


def _cfg(**kw):
    base = {
        "trials": 64,
        "batch_trials": 32,
        "minibatch": 16,
        "epochs": 2,
        "lr": 1e-4,
        "eval_every": 0,
        "ckpt_every": 1,
        "contexts": CONTEXTS,
        "progress": False,
        "threads": 1,
    }
    base.update(kw)
    return make_config(base)


# -- PPO -------------------------------------------------------------------------------------
def test_ppo_update_raises_the_better_sample():
    model = _toy_model()
    st = _toy_state(1)
    st = {k: v.repeat(2, *([1] * (v.dim() - 1))) for k, v in st.items()}  # one state, 2 trials
    with torch.no_grad():
        mean, log_std = model(st)
    z = mean + torch.tensor([[0.3] * 12, [-0.3] * 12]) * log_std.exp()
    with torch.no_grad():
        lp0 = gaussian_log_prob(z, *model(st))
    adv = torch.as_tensor(advantages(np.array([1.0, -2.0])), dtype=torch.float32)
    assert adv.tolist() == pytest.approx([1.0, -1.0], abs=1e-6)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    cfg = make_config({"batch_trials": 2, "minibatch": 2, "epochs": 5, "w_ent": 0.0,
                       "target_kl": 0.0, "lr": 1e-3})  # fmt: skip
    info = ppo_update(model, opt, st, z, lp0, adv, cfg, torch.Generator().manual_seed(0))
    with torch.no_grad():
        lp1 = gaussian_log_prob(z, *model(st))
    assert info["ppo_steps"] == 5
    assert lp1[0] > lp0[0]  # the higher-utility sample is more likely
    assert lp1[1] < lp0[1]


def test_ppo_clip_stops_the_gradient_outside_the_trust_region():
    model = _toy_model()
    st = _toy_state(1)
    with torch.no_grad():
        mean, log_std = model(st)
    z = mean + 0.5 * log_std.exp()
    with torch.no_grad():
        lp = gaussian_log_prob(z, mean, log_std)

    def grad_norm(logp_old, adv):
        model.zero_grad()
        loss, info = ppo_loss(model, st, z, logp_old, torch.tensor([adv]), 0.2, w_ent=0.0)
        loss.backward()
        g = sum(float(p.grad.abs().sum()) for p in model.parameters() if p.grad is not None)
        return g, float(info["ratio"][0])

    g_in, r_in = grad_norm(lp, 1.0)
    assert r_in == pytest.approx(1.0) and g_in > 0
    g_hi, r_hi = grad_norm(lp - 0.5, 1.0)  # ratio e^0.5 > 1 + eps with A > 0: clipped
    assert r_hi > 1.2 and g_hi == 0.0
    g_lo, r_lo = grad_norm(lp + 0.5, -1.0)  # ratio e^-0.5 < 1 - eps with A < 0: clipped
    assert r_lo < 0.8 and g_lo == 0.0
    g_back, _ = grad_norm(lp - 0.5, -1.0)  # A < 0 with a large ratio: min keeps the gradient
    assert g_back > 0


def test_advantage_kinds():
    u = np.array([1.0, 2.0, 6.0])
    assert advantages(u, "raw").tolist() == u.tolist()
    assert advantages(u, "center").tolist() == pytest.approx([-2, -1, 3])
    s = advantages(u)
    assert s.mean() == pytest.approx(0.0) and s.std() == pytest.approx(1.0, rel=1e-6)
    assert advantages(np.ones(4)).tolist() == [0.0] * 4
    g = advantages(np.array([1.0, 3.0, 10.0, 30.0]), "context", 2)  # per-context baseline
    assert g.tolist() == pytest.approx([-1.0, 1.0, -1.0, 1.0], abs=1e-6)
    with pytest.raises(ConfigError, match="stage2.advantage"):
        make_config({"advantage": "context"})


# -- contexts --------------------------------------------------------------------------------
def test_contexts_are_the_datasets_canonical_states(recipe):
    from autopath_data.canonical.lidar import Lidar
    from autopath_data.canonical.sdf import canonical_sdf
    from autopath_data.geometry import wrap_angle
    from autopath_data.train.contexts import ContextConfig, ContextSource

    src = ContextSource.build(recipe, ContextConfig(**CONTEXTS), "train")
    assert len(src.routes) >= 4 and all(r.length >= 2.0 for r in src.routes)
    cur = src.cursors(6, 12)
    ctx = src.contexts(cur.visit, cur.step, cur.prev_action, cur.has_prev,
                       np.random.default_rng(3))  # fmt: skip
    can = recipe.canonical
    # the goal is on F_s's x axis at rho, rho within the recipe's range, the pose on the route
    assert np.allclose(ctx.goal_s[:, 1], 0.0, atol=1e-9)
    assert np.allclose(ctx.goal_s[:, 0], ctx.rho)
    assert (ctx.rho <= can.rho_max + 1e-9).all()
    for i, r in enumerate(src.route_of(cur.visit)):
        assert np.allclose(ctx.pose[i, :2], src.routes[r].points[0])  # the fixed start
    # the SDF: a full 270 deg scan from the pose, the dataset's canonical_sdf, codec round trip
    lid = Lidar(can.lidar)
    for i in range(len(ctx)):
        w = src.worlds[ctx.world[i]].world
        ranges = lid.scan(w, ctx.pose[i : i + 1])
        rel = ctx.goal[i] - ctx.pose[i, :2]
        psi = wrap_angle(np.arctan2(rel[1:2], rel[0:1]) - ctx.pose[i, 2])
        d = canonical_sdf(lid.points(ranges), psi, can)
        assert np.array_equal(can.codec.decode(can.codec.encode(d))[0], ctx.sdf[i])


def test_walks_advance_along_the_route_then_reset(recipe):
    from autopath_data.train.contexts import ContextConfig, ContextSource

    src = ContextSource.build(recipe, ContextConfig(**CONTEXTS), "train")
    cur = src.cursors(2, 12)
    look = src.lookahead_of(cur.visit)
    steps = int(src.steps[src.route_of(cur.visit)[0]])
    rhos = []
    for k in range(steps):
        ctx = src.contexts(cur.visit, cur.step, cur.prev_action, cur.has_prev,
                           np.random.default_rng(k))  # fmt: skip
        assert ctx.step[0] == k and ctx.has_prev[0] == (k > 0)
        rhos.append(ctx.rho[0])
        a = np.full((2, 12), 0.1 * (k + 1), np.float32)
        cur = src.advance(cur, a)
    assert rhos[0] <= look[0] + 1e-9  # the nominal goal at the lookahead (straight line)
    assert cur.visit[0] >= 2 and cur.step[0] == 0 and not cur.has_prev[0]  # next route
    assert np.all(cur.prev_action[0] == 0)


# -- the trainer -----------------------------------------------------------------------------
def _weights(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_short_run_is_deterministic_resumable_and_loads_like_stage1(recipe, init_ckpt, tmp_path):
    a = train_stage2(init_ckpt, recipe, _cfg(), tmp_path / "a")
    b = train_stage2(init_ckpt, recipe, _cfg(), tmp_path / "b")
    wa, wb = _weights(a.model), _weights(b.model)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert a.history[-1]["eval"] == b.history[-1]["eval"]
    assert a.trials == 64 and len(a.history) == 2  # before and after
    before, after = a.history[0]["eval"]["mean"], a.history[-1]["eval"]["mean"]
    for key in ("success", "collision", "U", "u_safe", "u_len", "u_curv_var", "u_len_var"):
        assert math.isfinite(before[key]) and math.isfinite(after[key])
    # stop after one batch, resume to the end: the same weights as the uninterrupted run
    train_stage2(init_ckpt, recipe, _cfg(trials=32), tmp_path / "c")
    c = train_stage2(init_ckpt, recipe, _cfg(), tmp_path / "c", resume=True)
    wc = _weights(c.model)
    assert all(torch.equal(wa[k], wc[k]) for k in wa)
    # the checkpoint loads with Stage I's loader; the planner's flag says the prior takes a_{t-1}
    ck = load_checkpoint(tmp_path / "a" / "last.pt")
    assert ck["stage"] == 2 and ck["config"]["use_prev_action"] is True
    m = model_from_checkpoint(ck)
    assert all(torch.equal(m.state_dict()[k], wa[k]) for k in wa)
    assert ck["stage2"]["canonical"]["action_space"]["n"] == 6
    assert (tmp_path / "a" / "history.json").is_file()
    with pytest.raises(ConfigError, match="stage2"):
        train_stage2(init_ckpt, recipe, _cfg(lr=3e-4), tmp_path / "c", resume=True)


def test_reset_prev_weights_starts_at_the_stage1_policy(recipe, init_ckpt, tmp_path):
    res = train_stage2(init_ckpt, recipe, _cfg(trials=1, batch_trials=2, minibatch=2, lr=1e-12,
                                               epochs=1), None)  # fmt: skip
    m0 = model_from_checkpoint(load_checkpoint(init_ckpt))
    st = {"sdf": torch.rand(3, 1, 105, 105), "rho": torch.full((3,), 2.0),
          "prev_action": torch.zeros(3, 12)}  # fmt: skip
    with torch.no_grad():
        ref = m0(st)[0]
        st["prev_action"] = torch.rand(3, 12) * 2 - 1
        got = res.model(st)[0]
    assert torch.allclose(ref, got, atol=1e-6)  # any a_{t-1}: the Stage I output at 0


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="stage2.execution"):
        make_config({"execution": "planner"})
    with pytest.raises(ConfigError, match="stage2.minibatch"):
        make_config({"batch_trials": 8, "minibatch": 16})
    with pytest.raises(ConfigError, match="stage2.contexts.advance"):
        make_config({"contexts": {"advance": 0.0}})
    with pytest.raises(ConfigError, match="stage2.utility.temp_space"):
        make_config({"utility": {"temp_space": "polar"}})


def test_cli_stage2_runs_ablates_and_rejects_bad_input(init_ckpt, tmp_path, capsys):
    args = ["stage2", "--init", str(init_ckpt), "--recipe", "paper", "--out", str(tmp_path / "r"),
            "--trials", "32", "--ablate", "curv_var", "--no-progress",
            *(f"--set=recipe.{s}" for s in SMALL_WORLDS), "--set=batch_trials=32",
            "--set=minibatch=16", "--set=epochs=1", "--set=eval_sample=false",
            "--set=samples_per_context=2", "--set=advantage=context",
            *(f"--set=contexts.{k}={v}" for k, v in CONTEXTS.items())]  # fmt: skip
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "stage2: 32 trials" in out and "success" in out
    ck = load_checkpoint(tmp_path / "r" / "last.pt")
    assert ck["stage2"]["config"]["utility"]["curv_var"]["enabled"] is False
    bad = ["stage2", "--init", str(tmp_path / "nope.pt"), "--recipe", "paper", "--out",
           str(tmp_path / "x")]  # fmt: skip
    assert cli.main(bad) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "checkpoint not found" in err[0]
    assert cli.main([*args[:3], "--recipe", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "unknown recipe" in capsys.readouterr().err
    assert cli.main([*args[:6], "--out", str(tmp_path / "y"), "--ablate", "succ"]) == 2
