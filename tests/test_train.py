"""Stage I prior and trainer: density, learning signal, checkpoints, resume, checks, CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from fixtures import synthetic_pairs
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.distributions import Independent, Normal, TanhTransform, TransformedDistribution

from autopath_data.canonical.action import PolarActionSpace
from autopath_data.errors import ConfigError, DatasetError
from autopath_data.train import cli
from autopath_data.train.evaluate import (
    EvalConfig,
    SdfWindow,
    evaluate_prior,
    footprint_radius,
    path_checks,
    straight_paths,
)
from autopath_data.train.model import (
    GaussianPathPrior,
    PriorConfig,
    tanh_gaussian_log_prob,
    tanh_log_det,
)
from autopath_data.train.stage1 import (
    TensorPairs,
    eval_loader,
    load_checkpoint,
    load_pairs,
    make_config,
    marginal_gaussian_nll,
    model_from_checkpoint,
    splits_from_tensors,
    train_stage1,
    validation_nll,
)

TINY = {"channels": [4, 8, 8, 8], "features": 32, "hidden": 64}


def tiny_cfg(**kw):
    base = {
        "model": TINY,
        "batch_size": 32,
        "warmup_steps": 5,
        "device": "cpu",
        "progress": False,
        "val_max_batches": 2,
        "threads": 1,  # the test machine is shared: 2 contended threads are ~10x slower
    }
    base.update(kw)
    return make_config(base)


@pytest.fixture(scope="module")
def small_splits():
    return splits_from_tensors(synthetic_pairs(400, seed=1, worlds=8), 0.25, 0)


def _state(b: int, n: int = 6, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "sdf": torch.rand(b, 1, 105, 105, generator=g) * 2 - 0.5,
        "rho": torch.rand(b, generator=g) * 3 + 0.5,
        "prev_action": torch.zeros(b, 2 * n),
    }


# -- density ---------------------------------------------------------------------------------
def test_log_prob_matches_torch_tanh_transform():
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(64, 12, generator=g)
    log_std = torch.rand(64, 12, generator=g) * 3 - 2.5
    ref = TransformedDistribution(
        Independent(Normal(mean, log_std.exp()), 1), TanhTransform(cache_size=1)
    )
    a = ref.sample().clamp(-0.999, 0.999)
    mine = tanh_gaussian_log_prob(a, mean, log_std)
    theirs = ref.log_prob(a)
    assert torch.allclose(mine, theirs, atol=1e-5, rtol=0), (mine - theirs).abs().max()


def test_model_log_prob_matches_reference_and_sampling():
    torch.manual_seed(0)
    model = GaussianPathPrior(PriorConfig(**{**TINY, "channels": (4, 8, 8, 8)}))
    torch.nn.init.normal_(model.head.weight, std=0.1)  # a non-trivial mean / std per state
    state = _state(8)
    mean, log_std = model(state)
    assert mean.shape == log_std.shape == (8, 12)
    assert float(log_std.detach().min()) >= -5 and float(log_std.detach().max()) <= 2
    a = model.sample(state, 5)
    assert a.shape == (8, 5, 12) and float(a.abs().max()) < 1
    ref = TransformedDistribution(
        Independent(Normal(mean, log_std.exp()), 1), TanhTransform(cache_size=1)
    )
    a0 = a[:, 0].clamp(-0.999, 0.999)
    assert torch.allclose(model.log_prob(state, a0), ref.log_prob(a0), atol=1e-5, rtol=0)
    assert torch.allclose(model.mean_action(state), torch.tanh(mean))
    # Samples' latent mean approaches mu for many draws.
    z = torch.atanh(model.sample(_state(1), 4000).clamp(-0.9999, 0.9999))
    mu1, ls1 = model(_state(1))
    tol = 4 * float(ls1.detach().exp().max()) / math.sqrt(4000) + 0.05
    assert torch.allclose(z.mean(1), mu1, atol=tol)


@settings(max_examples=50, deadline=None)
@given(st.floats(-30, 30))
def test_tanh_log_det_is_stable(z):
    v = float(tanh_log_det(torch.tensor(z, dtype=torch.float64)))
    assert math.isfinite(v) and v <= 1e-12
    if abs(z) < 8:
        assert v == pytest.approx(math.log(1 - math.tanh(z) ** 2), abs=1e-9)


def test_decode_goes_through_the_action_space():
    model = GaussianPathPrior(PriorConfig(**{**TINY, "channels": (4, 8, 8, 8)}))
    space = PolarActionSpace()
    a = torch.rand(3, 12) * 1.8 - 0.9
    assert np.allclose(model.decode(a, 16).numpy(), space.path(a.numpy(), 16), atol=1e-5)


# -- training --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def real_ds(tmp_path_factory):
    """A tiny dataset made by the real pipeline (paper recipe, 5 m worlds): 10 worlds."""
    from autopath_data.pipeline.runner import RunOptions, run

    out = tmp_path_factory.mktemp("ds") / "paper_tiny"
    overrides = (
        "run.paths_per_world=20",
        "run.paths_per_shard=20",
        "world.params.size=5.0",
        "canonical.poses_per_path=4",
        'solver.chain=["fmm"]',
    )
    run(RunOptions("paper", 200, str(out), workers=1, progress=False, overrides=overrides))
    return out


def test_learning_signal_on_a_generated_dataset(real_ds):
    splits = load_pairs(real_ds, 0.2, 0)
    cfg = tiny_cfg(max_steps=150, lr=3e-3, val_max_batches=0, eval_every=75, val_fraction=0.2)
    rng = (cfg.model.log_std_min, cfg.model.log_std_max)
    base = marginal_gaussian_nll(splits.train, splits.val, rng)["nll"]
    start = validation_nll(
        train_stage1(splits, tiny_cfg(max_steps=1, lr=1e-9)).model,
        eval_loader(splits.val),
        "cpu",
    )["nll"]
    assert start == pytest.approx(base, abs=0.05)  # the prior starts at the marginal Gaussian
    res = train_stage1(splits, cfg)
    assert res.step == 150
    # The acceptance: validation NLL below the marginal Gaussian's, by a clear margin (the
    # held-out split is two small worlds, so the last evaluation is noisy; the best is not).
    assert res.history[-1]["val_nll"] < base - 0.5, (res.history, base)
    assert min(h["val_nll"] for h in res.history) < base - 1.0, (res.history, base)


def test_learning_signal_on_synthetic_pairs():
    splits = splits_from_tensors(synthetic_pairs(1200, seed=3, worlds=12), 0.25, 0)
    cfg = tiny_cfg(max_steps=100, lr=3e-3, val_max_batches=0, w_l2=0.0)
    res = train_stage1(splits, cfg)
    base = marginal_gaussian_nll(splits.train, splits.val)["nll"]
    assert res.history[-1]["val_nll"] < base - 1.0, (res.history, base)


def test_real_split_is_by_world_and_cli_round_trip(real_ds, tmp_path, capsys):
    import json

    splits = load_pairs(real_ds, 0.2, 0)
    tw = set(np.asarray(splits.train.indices))
    assert not tw & set(np.asarray(splits.val.indices))
    wi = {b["world_index"].item() for b in map(splits.val.__getitem__, range(len(splits.val)))}
    wt = {splits.train[i]["world_index"].item() for i in range(0, len(splits.train), 7)}
    assert wi and not wi & wt
    args = ["stage1", "--data", str(real_ds), "--out", str(tmp_path), "--device", "cpu"]
    small = ["--quiet", "--batch", "16", "--set", "threads=1"]
    for k, v in TINY.items():
        small += ["--set", f"model.{k}={v}"]
    assert cli.main([*args, "--max-steps", "4", *small]) == 0
    assert load_checkpoint(tmp_path / "last.pt")["step"] == 4
    assert cli.main([*args, "--max-steps", "6", "--resume", "--quiet"]) == 0
    ck = load_checkpoint(tmp_path / "last.pt")
    assert ck["step"] == 6 and ck["config"]["model"]["features"] == TINY["features"]
    capsys.readouterr()
    ev = ["eval", "--ckpt", str(tmp_path / "last.pt"), "--data", str(real_ds), "--json"]
    assert cli.main([*ev, "--samples", "2", "--max-pairs", "20"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["same_dataset"] and rep["step"] == 6 and rep["pairs_checked"] == 20
    # The stored expert actions avoid the stored SDF: the data is consistent.
    assert rep["expert_collision"] <= 0.05 and rep["expert_end_error"] < 0.1


def test_split_is_by_world(small_splits):
    tw = set(small_splits.train.tensors["world_index"].tolist())
    vw = set(small_splits.val.tensors["world_index"].tolist())
    assert tw and vw and not (tw & vw)


def test_determinism_and_resume_continue_the_same_run(tmp_path, small_splits):
    full = train_stage1(small_splits, tiny_cfg(max_steps=10, eval_every=5))
    again = train_stage1(small_splits, tiny_cfg(max_steps=10, eval_every=5))
    for k, v in full.model.state_dict().items():
        assert torch.equal(v, again.model.state_dict()[k]), k

    out = tmp_path / "run"
    first = train_stage1(
        small_splits,
        tiny_cfg(max_steps=10, eval_every=5),
        out,
        callback=lambda rec: rec["step"] >= 5,  # stop half-way: a "killed" run
    )
    assert first.step == 5
    ck = load_checkpoint(out / "last.pt")
    assert ck["step"] == 5 and ck["fingerprint"] == small_splits.fingerprint
    resumed = train_stage1(small_splits, tiny_cfg(max_steps=10, eval_every=5), out, resume=True)
    assert resumed.step == 10
    assert [h["step"] for h in resumed.history] == [5, 10]
    for k, v in full.model.state_dict().items():
        assert torch.allclose(v, resumed.model.state_dict()[k], atol=1e-6), k


def test_checkpoint_round_trip_weights_only(tmp_path, small_splits):
    res = train_stage1(small_splits, tiny_cfg(max_steps=3), tmp_path)
    ck = torch.load(tmp_path / "last.pt", weights_only=True)
    assert ck["config"]["model"]["features"] == 32 and ck["step"] == 3
    model = model_from_checkpoint(load_checkpoint(tmp_path / "last.pt"))
    state = _state(4)
    for x, y in zip(model(state), res.model(state), strict=True):
        assert torch.equal(x, y)
    assert (tmp_path / "best.pt").is_file()


def test_resume_refuses_another_dataset(tmp_path, small_splits):
    train_stage1(small_splits, tiny_cfg(max_steps=2), tmp_path)
    other = splits_from_tensors(synthetic_pairs(400, seed=2, worlds=8), 0.25, 0)
    with pytest.raises(DatasetError, match="trained on dataset"):
        train_stage1(other, tiny_cfg(max_steps=4), tmp_path, resume=True)
    with pytest.raises(ConfigError, match="stage1.model"):
        wider = tiny_cfg(max_steps=4, model={**TINY, "hidden": 8})
        train_stage1(small_splits, wider, tmp_path, resume=True)
    with pytest.raises(DatasetError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "nope.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DatasetError, match="junk.pt"):
        load_checkpoint(tmp_path / "junk.pt")


def test_config_errors_name_the_field(small_splits):
    with pytest.raises(ConfigError, match="stage1.batch_size"):
        make_config({"batch_size": 0})
    with pytest.raises(ConfigError, match="stage1.bogus"):
        make_config({"bogus": 1})
    with pytest.raises(ConfigError, match="stage1.model.n"):
        train_stage1(small_splits, tiny_cfg(max_steps=1, model={**TINY, "n": 5}))
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="device"):
            train_stage1(small_splits, tiny_cfg(max_steps=1, device="cuda"))


# -- geometric checks ------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(
    st.floats(0.05, 4.15),
    st.floats(-2.05, 2.05),
    st.floats(-1, 1),
    st.floats(-1, 1),
)
def test_window_sampling_is_exact_for_linear_fields(x, y, ax, ay):
    win = SdfWindow()
    xs = (np.arange(105) + 0.5) * 0.04
    ys = -2.1 + (np.arange(105) + 0.5) * 0.04
    field = ax * xs[None, :] + ay * ys[:, None]
    sdf = torch.tensor(field, dtype=torch.float64)[None, None]
    v, inside = win.sample(sdf, torch.tensor([[[x, y]]], dtype=torch.float64))
    xc, yc = np.clip(x, xs[0], xs[-1]), np.clip(y, ys[0], ys[-1])  # border-clamped
    assert bool(inside[0, 0])
    assert float(v[0, 0]) == pytest.approx(ax * xc + ay * yc, abs=1e-4)


def test_path_checks_see_a_wall_across_the_straight_line():
    win = SdfWindow()
    xs = (np.arange(105) + 0.5) * 0.04
    ys = -2.1 + (np.arange(105) + 0.5) * 0.04
    gx, gy = np.meshgrid(xs, ys)
    wall = np.maximum(np.abs(gx - 2.0) - 0.1, np.abs(gy) - 0.5)  # box SDF-like field
    sdf = torch.tensor(np.clip(wall, -0.5, 2.0), dtype=torch.float32)[None, None].repeat(2, 1, 1, 1)
    rho = torch.tensor([3.0, 1.5])
    c = path_checks(win, sdf, straight_paths(rho, 64), rho, 0.1)
    assert c["collide"].tolist() == [True, False]
    assert torch.allclose(c["end_error"], torch.zeros(2), atol=1e-6)
    # A detour through y = 1 m clears the wall.
    t = torch.linspace(0, 1, 64)
    detour = torch.stack([3.0 * t, torch.sin(math.pi * t) * 1.0], -1)[None]
    d = path_checks(win, sdf[:1], detour, rho[:1], 0.1)
    assert not bool(d["collide"][0]) and float(d["end_error"][0]) < 1e-5
    # Points outside the window are not counted.
    far = torch.tensor([[[0.1, 0.0], [0.1, 3.0]]])
    f = path_checks(win, sdf[:1], far, rho[:1], 0.1)
    assert float(f["outside"][0]) == 0.5


def test_evaluate_prior_report(small_splits):
    res = train_stage1(small_splits, tiny_cfg(max_steps=20))
    ecfg = EvalConfig(samples=4, max_pairs=40)
    with pytest.raises(ConfigError, match="collision_margin"):  # no footprint, no margin
        evaluate_prior(res.model, small_splits.val, cfg=ecfg)
    radius = footprint_radius({"footprint": {"kind": "disc", "radius": 0.2}})
    assert radius == 0.2
    box = {"kind": "box", "length": 0.6, "width": 0.8}
    assert footprint_radius({"footprint": box}) == pytest.approx(0.5)
    rep = evaluate_prior(
        res.model, small_splits.val, cfg=ecfg, train=small_splits.train, footprint_radius=radius
    )
    assert rep["pairs_checked"] == 40
    assert rep["collision_margin"] == radius  # the real footprint, not a smaller margin
    for k in ("mean", "best_of_m", "straight", "expert"):
        assert 0 <= rep[f"{k}_collision"] <= 1
    assert rep["best_of_m_collision"] <= rep["sample_collision"] + 1e-9
    assert math.isfinite(rep["val_nll"]) and math.isfinite(rep["marginal_nll"])


def test_tensor_pairs_rejects_ragged_fields():
    with pytest.raises(DatasetError):
        TensorPairs({"a": torch.zeros(3), "b": torch.zeros(4)})


# -- CLI -------------------------------------------------------------------------------------
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    assert cli.main(["stage1", "--data", str(tmp_path / "missing"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0]
    if not torch.cuda.is_available():
        args = ["stage1", "--data", str(tmp_path), "--out", str(tmp_path), "--device", "cuda"]
        rc = cli.main(args)
        assert rc == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "device" in err[0]
    rc = cli.main(["stage1", "--data", "x", "--out", "y", "--device", "tpu"])
    assert rc == 2 and "device" in capsys.readouterr().err
    assert cli.main(["eval", "--ckpt", str(tmp_path / "no.pt"), "--data", str(tmp_path)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
