"""Stage II: interaction-driven refinement of the path prior with the risk-sensitive utility.

The paper's one-step contextual bandit (Sec. III-D2): each trial takes a context s (a
canonical state on a reference route of a training world, :mod:`contexts`), samples a latent
z ~ N(mu(s), sigma(s)), decodes tau = D(tanh z), executes it once in the world and scores it
with U (:mod:`utility`). A batch of ``batch_trials`` trials (one per parallel route walk)
updates the policy by PPO's clipped objective on U itself, without a critic:

    max E[min(rho A, clip(rho, 1 - eps, 1 + eps) A)] + w_ent H,
    rho = pi(a | s) / pi_old(a | s) (= the latent densities' ratio: the tanh Jacobian cancels),

for ``epochs`` passes over shuffled minibatches of ``minibatch`` trials. A is U with a
baseline, **our choice** (the paper writes U itself): ``advantage = "standardize"`` (default)
A = (U - mean_batch U) / (std_batch U + 1e-8), a constant baseline per batch, which leaves
the objective's gradient at rho = 1 unbiased and makes the step size independent of U's
scale; ``"center"`` subtracts the mean only; ``"raw"`` is the paper's formula as written;
``"context"`` (with ``samples_per_context`` k >= 2: each context's state is sampled k times)
standardises U among the k samples of each context, a per-context baseline that removes the
contexts' difficulty from A (the walk continues with the first sample's action).
H is the Gaussian entropy of z (the Stage I proxy). KL monitor: the estimate
mean((rho - 1) - log rho) of KL(pi_old || pi) on each minibatch before its step; the
epochs of a batch stop once it exceeds 1.5 ``target_kl`` (0: monitor only).

The previous action: Stage I fed a_{t-1} = 0, so the prior's first-layer weights on it were
never trained. With ``prev_action = "previous"`` (the paper's state) Stage II feeds the walk's
previous action, and ``reset_prev_weights`` zeroes those weights first (only when the Stage I
run had ``use_prev_action = false``): training starts exactly at the Stage I policy and learns
to use a_{t-1}. The checkpoint's ``config.use_prev_action`` then says true, so a planner
reading it feeds its previous action.

Checkpoints (``OUT/last.pt`` every ``ckpt_every`` batches, ``OUT/best.pt`` at the best held-out
mean success): Stage I's format (``load_checkpoint`` / ``model_from_checkpoint`` load them;
``config`` is the Stage I run's, ``model`` the refined weights) plus ``stage: 2`` and a
``stage2`` table: the Stage II config, the recipe, the canonical metadata (action space), the
history (learning curve), the optimiser, the cursors and the counters. ``resume`` continues
``last.pt``: every batch's randomness is a pure function of (seed, batch index), so a stopped and
resumed CPU run ends with the same weights as an uninterrupted one.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from autopath_data.config import build, check, check_range, to_dict
from autopath_data.errors import ConfigError, DatasetError
from autopath_data.train.contexts import ContextConfig, ContextSource, Cursors
from autopath_data.train.model import GaussianPathPrior, gaussian_entropy, gaussian_log_prob
from autopath_data.train.stage1 import (
    CKPT_FORMAT,
    load_checkpoint,
    model_from_checkpoint,
    resolve_device,
    resume_checkpoint,
    save_run_checkpoints,
)
from autopath_data.train.utility import TERMS, UtilityConfig

STAGE = 2
_TRAIN_DRAWS, _TORCH, _SHUFFLE, _EVAL = 21, 22, 23, 24


@dataclass(frozen=True)
class Stage2Config:
    """Stage II settings (module docstring). ``trials``: total one-step trials; a batch of
    ``batch_trials`` trials is one PPO update; ``eval_every`` / ``ckpt_every`` in batches."""

    utility: UtilityConfig = field(default_factory=UtilityConfig)
    contexts: ContextConfig = field(default_factory=ContextConfig)
    trials: int = 131072
    batch_trials: int = 256
    epochs: int = 4
    minibatch: int = 64
    lr: float = 1e-5
    weight_decay: float = 0.0
    clip_eps: float = 0.2
    w_ent: float = 1e-3
    target_kl: float = 0.03
    grad_clip: float = 1.0
    advantage: Literal["standardize", "center", "raw", "context"] = "standardize"
    samples_per_context: int = 1
    prev_action: Literal["previous", "zero"] = "previous"
    reset_prev_weights: bool = True
    execution: Literal["decoded", "planner"] = "decoded"
    eval_every: int = 16
    eval_sample: bool = True
    ckpt_every: int = 16
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "cpu"
    threads: int = 1
    progress: bool = True

    def __post_init__(self) -> None:
        check_range(self.trials, "trials", 1, 10**9)
        check_range(self.batch_trials, "batch_trials", 2, 2**16)
        check_range(self.epochs, "epochs", 1, 1000)
        check_range(self.minibatch, "minibatch", 1, 2**16)
        check(
            self.minibatch <= self.batch_trials,
            "minibatch",
            f"must be <= batch_trials ({self.batch_trials}), got {self.minibatch}",
        )
        check_range(self.lr, "lr", 0, 10, lo_open=True)
        check_range(self.weight_decay, "weight_decay", 0, 10)
        check_range(self.clip_eps, "clip_eps", 0, 10, lo_open=True)
        check_range(self.w_ent, "w_ent", 0, 1000)
        check_range(self.target_kl, "target_kl", 0, 1000)
        check_range(self.grad_clip, "grad_clip", 0, 10**6)
        check_range(self.eval_every, "eval_every", 0, 10**9)
        check_range(self.ckpt_every, "ckpt_every", 0, 10**9)
        check_range(self.seed, "seed", 0, 2**63, hi_open=True)
        check_range(self.samples_per_context, "samples_per_context", 1, 1024)
        check(
            self.batch_trials % self.samples_per_context == 0,
            "samples_per_context",
            f"must divide batch_trials ({self.batch_trials}), got {self.samples_per_context}",
        )
        check(
            self.advantage != "context" or self.samples_per_context >= 2,
            "advantage",
            "'context' standardises U among the samples of one context: it needs "
            "samples_per_context >= 2",
        )
        check_range(self.threads, "threads", 0, 1024)
        for name, allowed in (
            ("advantage", ("standardize", "center", "raw", "context")),
            ("prev_action", ("previous", "zero")),
            ("execution", ("decoded", "planner")),
            ("device", ("auto", "cpu", "cuda")),
        ):
            v = getattr(self, name)
            check(v in allowed, name, f"must be one of {list(allowed)}, got {v!r}")
        if self.execution == "planner":
            try:
                import autopath_data.planner  # noqa: F401
            except ImportError:
                raise ConfigError(
                    "execution",
                    "'planner' executes through autopath_data.planner's refinement, which this "
                    "installation does not have; use 'decoded' (the default)",
                ) from None
            raise ConfigError(
                "execution",
                "'planner' (execution through the planner's refinement) is not wired to "
                "autopath_data.planner yet; use 'decoded' (the default)",
            )

    @property
    def batches(self) -> int:
        return math.ceil(self.trials / self.batch_trials)


def make_config(overrides: Mapping[str, Any] | None = None) -> Stage2Config:
    """Stage2Config from a (nested) mapping; unknown keys raise ConfigError('stage2.x')."""
    return build(Stage2Config, overrides or {}, field="stage2")


def _seed(seed: int, *key: int) -> int:
    ss = np.random.SeedSequence(seed, spawn_key=tuple(int(k) for k in key))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def _generator(seed: int, *key: int) -> torch.Generator:
    return torch.Generator().manual_seed(_seed(seed, *key))


# -- PPO ---------------------------------------------------------------------------------
def advantages(u: np.ndarray, kind: str = "standardize", group: int = 1) -> np.ndarray:
    """A from the utilities U [B] of a batch (module docstring); ``"context"``: standardised
    within each run of ``group`` consecutive trials (the samples of one context)."""
    u = np.asarray(u, dtype=np.float64)
    if kind == "context":
        g = u.reshape(-1, group)
        c = g - g.mean(1, keepdims=True)
        return (c / (g.std(1, keepdims=True) + 1e-8)).reshape(-1)
    if kind == "raw":
        return u
    c = u - u.mean()
    if kind == "center":
        return c
    return c / (u.std() + 1e-8)


def ppo_loss(
    model: GaussianPathPrior,
    state: dict,
    z: torch.Tensor,
    logp_old: torch.Tensor,
    adv: torch.Tensor,
    clip_eps: float,
    w_ent: float = 0.0,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """-(mean min(rho A, clip(rho) A) + w_ent H) of a minibatch and its monitors (detached):
    ``kl`` (mean (rho - 1) - log rho), ``clip_frac`` (|rho - 1| > eps), ``entropy``, ``ratio``."""
    mean, log_std = model(state)
    logp = gaussian_log_prob(z, mean, log_std)
    log_ratio = logp - logp_old
    ratio = torch.exp(log_ratio)
    surr = torch.minimum(ratio * adv, ratio.clamp(1.0 - clip_eps, 1.0 + clip_eps) * adv)
    ent = gaussian_entropy(log_std).mean()
    loss = -surr.mean() - w_ent * ent
    with torch.no_grad():
        info = {
            "kl": ((ratio - 1.0) - log_ratio).mean(),
            "clip_frac": ((ratio - 1.0).abs() > clip_eps).float().mean(),
            "entropy": ent.detach(),
            "ratio": ratio.detach(),
        }
    return loss, info


def ppo_update(
    model: GaussianPathPrior,
    opt: torch.optim.Optimizer,
    state: dict,
    z: torch.Tensor,
    logp_old: torch.Tensor,
    adv: torch.Tensor,
    cfg: Stage2Config,
    generator: torch.Generator | None = None,
) -> dict[str, float]:
    """``cfg.epochs`` passes of shuffled minibatches over one batch of trials; returns the
    monitors (last KL seen, mean clip fraction, minibatch steps, whether the KL stop fired)."""
    b = len(z)
    kl = clip = 0.0
    steps = 0
    stopped = False
    model.train()
    for _ in range(cfg.epochs):
        order = torch.randperm(b, generator=generator)
        for i in range(0, b, cfg.minibatch):
            idx = order[i : i + cfg.minibatch]
            sub = {k: v[idx] for k, v in state.items()}
            loss, info = ppo_loss(model, sub, z[idx], logp_old[idx], adv[idx], cfg.clip_eps,
                                  cfg.w_ent)  # fmt: skip
            kl = float(info["kl"])
            if cfg.target_kl and kl > 1.5 * cfg.target_kl:
                stopped = True
                break
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            clip += float(info["clip_frac"])
            steps += 1
        if stopped:
            break
    model.eval()
    return {"kl": kl, "clip_frac": clip / max(steps, 1), "ppo_steps": steps, "kl_stop": stopped}


# -- one-step measures on held-out contexts ----------------------------------------------
@torch.no_grad()
def evaluate_contexts(
    model: GaussianPathPrior,
    src: ContextSource,
    cfg: Stage2Config,
    device="cpu",
    modes: tuple[str, ...] = ("mean", "sample"),
) -> dict[str, dict[str, float]]:
    """Walk every route of ``src`` once from its start (one trial per step, the previous
    action the walk's own) with the prior's mean action (``mean``: the paper's ablation
    executes the mean) and with one sample per context (``sample``); returns the means over
    all contexts of success, collision, reached, U, each term and statistic, per mode. The
    draws (headings, LiDAR noise, samples) depend only on the seed and the step."""
    dim = 2 * model.config.n
    out = {}
    n = len(src.routes)
    visits = np.arange(n)  # pass 0 of the route order: every route once
    total = src.steps[src.route_of(visits)]
    for mode in modes:
        step = np.zeros(n, np.int64)
        prev = np.zeros((n, dim), np.float32)
        has = np.zeros(n, bool)
        acc: dict[str, list] = {}
        for k in range(int(total.max())):
            act = np.nonzero(step < total)[0]
            rng = np.random.default_rng(_seed(cfg.seed, _EVAL, k))
            state_prev = prev[act] if cfg.prev_action == "previous" else np.zeros_like(prev[act])
            ctx = src.contexts(visits[act], step[act], state_prev, has[act], rng, prev[act])
            st = ctx.state(device)
            if mode == "mean":
                a = model.mean_action(st)
            else:
                a = model.sample(st, 1, generator=_generator(cfg.seed, _EVAL, k, 1))[:, 0]
            a = a.cpu().numpy()
            ex = src.execute(ctx, a, cfg.utility)
            for key, v in _per_trial(ex).items():
                acc.setdefault(key, []).append(v)
            prev[act], has[act] = a, True
            step[act] += 1
        out[mode] = {k: float(np.mean(np.concatenate(v))) for k, v in acc.items()}
        out[mode]["contexts"] = int(total.sum())
    return out


def _per_trial(ex) -> dict[str, np.ndarray]:
    u = ex.utility
    d = {"success": ex.success, "collision": ex.collision, "reached": ex.reached, "U": u.U}
    d |= {f"u_{k}": v for k, v in u.terms.items()}
    d |= dict(u.stats)
    return {k: np.asarray(v, dtype=np.float64) for k, v in d.items()}


# -- the trainer --------------------------------------------------------------------------
@dataclass
class Stage2Result:
    model: GaussianPathPrior
    batches: int
    trials: int
    history: list[dict]
    checkpoint: Path | None
    seconds: float  # wall time of this call


def check_action_space(recipe, init: Mapping[str, Any], model: GaussianPathPrior) -> None:
    """The recipe's action space must be the one the prior was trained on: the same n, and
    (when the Stage I dataset is readable) the same r_max and cone."""
    space = recipe.canonical.action
    if space.n != model.config.n:
        raise ConfigError(
            "recipe.canonical.action.n",
            f"the recipe's action space has n = {space.n}, the prior n = {model.config.n}",
        )
    path = init.get("dataset") or ""
    if path and "://" not in str(path) and Path(path).exists():
        from autopath_data.dataset import open_dataset

        node = (open_dataset(str(path)).metadata.get("canonical") or {}).get("action_space") or {}
        for key in ("r_max", "theta_min", "theta_max"):
            if key in node and not math.isclose(float(node[key]), float(getattr(space, key))):
                raise ConfigError(
                    f"recipe.canonical.action.{key}",
                    f"{getattr(space, key)} differs from the prior's dataset ({node[key]})",
                )


def _reset_prev_weights(model: GaussianPathPrior) -> None:
    """Zero the first MLP layer's weights on the previous action (the last 2n inputs)."""
    first = model.mlp[0]
    with torch.no_grad():
        first.weight[:, -model.config.action_dim :] = 0.0


def train_stage2(
    init: str | os.PathLike | Mapping[str, Any],
    recipe,
    cfg: Stage2Config,
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    callback: Callable[[dict], bool | None] | None = None,
) -> Stage2Result:
    """Refine the Stage I prior ``init`` (a checkpoint path or its loaded dict) on the
    contexts of ``recipe`` (a resolved :class:`~autopath_data.pipeline.recipe.Recipe`).
    Writes ``last.pt`` / ``best.pt`` in ``out_dir``; ``resume`` continues ``out_dir/last.pt``.
    ``callback(record)`` after each evaluation; returning True stops."""
    t0 = time.perf_counter()
    device = resolve_device(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    ck0 = load_checkpoint(init) if not isinstance(init, Mapping) else dict(init)
    model = model_from_checkpoint(ck0, device)
    model.action_space = recipe.canonical.action
    check_action_space(recipe, ck0, model)
    init_cfg = dict(ck0["config"])
    fed_before = bool(init_cfg.get("use_prev_action", False))
    if cfg.prev_action == "previous" and cfg.reset_prev_weights and not fed_before:
        _reset_prev_weights(model)
    init_cfg["use_prev_action"] = cfg.prev_action == "previous" or fed_before
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    train_src = ContextSource.build(recipe, cfg.contexts, "train")
    eval_src = (
        ContextSource.build(recipe, cfg.contexts, "eval") if cfg.contexts.eval_worlds else None
    )
    dim = 2 * model.config.n
    cursors = train_src.cursors(cfg.batch_trials // cfg.samples_per_context, dim)
    batch = 0
    history: list[dict] = []
    recipe_table = recipe.to_table()
    best = -math.inf
    if resume:
        ck = resume_checkpoint(out, device)
        s2 = ck.get("stage2")
        if ck.get("stage") != STAGE or not isinstance(s2, dict):
            raise DatasetError(f"{out}/last.pt: not a Stage II checkpoint")
        if s2["recipe"] != recipe_table:
            raise ConfigError("recipe", f"differs from the recipe of {out}/last.pt")
        if _same_run(s2["config"]) != _same_run(to_dict(cfg)):
            raise ConfigError("stage2", f"settings differ from those of {out}/last.pt")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(s2["optimizer"])
        cursors = Cursors.from_dict(s2["cursors"])
        batch, history = int(s2["batch"]), list(s2["history"])
        best = max((h["eval"]["mean"]["success"] for h in history if h.get("eval")), default=best)
        init_cfg = dict(ck["config"])
    prior_seconds = history[-1]["seconds"] if history else 0.0

    def payload() -> dict:
        return {
            "format": CKPT_FORMAT,
            "stage": STAGE,
            "model": model.state_dict(),
            "config": init_cfg,
            "fingerprint": ck0.get("fingerprint", ""),
            "dataset": ck0.get("dataset", ""),
            "step": int(ck0.get("step", 0)),
            "epoch": int(ck0.get("epoch", 0)),
            "history": list(ck0.get("history", [])),
            "stage2": {
                "config": to_dict(cfg),
                "recipe": recipe_table,
                "canonical": recipe.canonical.metadata(),
                "init": str(init) if not isinstance(init, Mapping) else "",
                "batch": batch,
                "trials": batch * cfg.batch_trials,
                "history": history,
                "optimizer": opt.state_dict(),
                "cursors": cursors.to_dict(),
            },
        }

    def checkpoint(is_best: bool = False) -> None:
        if out is not None:
            save_run_checkpoints(out, payload(), is_best)

    def evaluate_now(train_rec: dict | None) -> bool:
        nonlocal best
        rec = {
            "batch": batch,
            "trials": batch * cfg.batch_trials,
            "seconds": time.perf_counter() - t0 + prior_seconds,
            "train": train_rec or {},
        }
        if eval_src is not None:
            modes = ("mean", "sample") if cfg.eval_sample else ("mean",)
            te = time.perf_counter()
            rec["eval"] = evaluate_contexts(model, eval_src, cfg, device, modes)
            rec["eval_seconds"] = time.perf_counter() - te
        history.append(rec)
        if out is not None:
            _write_json(out / "history.json", history)
        sr = rec.get("eval", {}).get("mean", {}).get("success", -math.inf)
        is_best = sr > best
        best = max(best, sr)
        checkpoint(is_best)
        return bool(callback(rec)) if callback else False

    if not history:
        evaluate_now(None)  # "before": the Stage I prior on the held-out contexts
    total = cfg.batches
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total * cfg.batch_trials, initial=batch * cfg.batch_trials,
                   desc="stage2", unit="trial", dynamic_ncols=True)  # fmt: skip
    stop = False
    while batch < total and not stop:
        rec = _one_batch(model, opt, train_src, cursors, cfg, batch, device)
        cursors = rec.pop("cursors")
        batch += 1
        if bar is not None:
            bar.update(cfg.batch_trials)
            bar.set_postfix_str(_postfix(rec))
        if (cfg.eval_every and batch % cfg.eval_every == 0) or batch == total:
            stop = evaluate_now(rec)
        elif cfg.ckpt_every and batch % cfg.ckpt_every == 0:
            checkpoint()
    if bar is not None:
        bar.close()
    model.eval()
    return Stage2Result(
        model,
        batch,
        batch * cfg.batch_trials,
        history,
        (out / "last.pt") if out else None,
        time.perf_counter() - t0,
    )


def _write_json(path: Path, data) -> None:
    import json

    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
    os.replace(tmp, path)


def _same_run(d: Mapping[str, Any]) -> dict:
    """The settings a resumed run must share (the length, display and checkpoint cadence
    may change)."""
    skip = {"trials", "progress", "eval_every", "ckpt_every", "threads", "device"}
    return {k: v for k, v in d.items() if k not in skip}


def _one_batch(model, opt, src: ContextSource, cursors: Cursors, cfg: Stage2Config, batch: int,
               device) -> dict:  # fmt: skip
    """Collect one batch of trials with the current policy (pi_old), score them, update."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(_seed(cfg.seed, _TRAIN_DRAWS, batch))
    prev = cursors.prev_action if cfg.prev_action == "previous" else 0 * cursors.prev_action
    ctx = src.contexts(cursors.visit, cursors.step, prev, cursors.has_prev, rng,
                       cursors.prev_action)  # fmt: skip
    k = cfg.samples_per_context
    if k > 1:  # k samples of each context, consecutive
        ctx = ctx.take(np.repeat(np.arange(len(ctx)), k))
    state = ctx.state(device)
    with torch.no_grad():
        mean, log_std = model(state)
        eps = torch.randn(mean.shape, generator=_generator(cfg.seed, _TORCH, batch)).to(device)
        z = mean + eps * log_std.exp()
        logp_old = gaussian_log_prob(z, mean, log_std)
        a = torch.tanh(z)
    t1 = time.perf_counter()
    ex = src.execute(ctx, a.cpu().numpy(), cfg.utility)
    t2 = time.perf_counter()
    adv = torch.as_tensor(advantages(ex.utility.U, cfg.advantage, k), dtype=torch.float32)
    info = ppo_update(model, opt, state, z, logp_old, adv.to(device), cfg,
                      _generator(cfg.seed, _SHUFFLE, batch))  # fmt: skip
    rec = ex.means() | info
    rec |= {"s_contexts": t1 - t0, "s_execute": t2 - t1, "s_update": time.perf_counter() - t2}
    rec["cursors"] = src.advance(cursors, a.cpu().numpy()[::k])  # the walk goes on with sample 0
    return rec


def _postfix(rec: Mapping[str, Any]) -> str:
    short = {"safe": "safe", "len": "len", "curv_var": "curv", "len_var": "lvar", "temp": "temp"}
    parts = [f"U={rec['U']:.2f}", f"succ={rec['success']:.2f}"]
    parts += [f"{short[t]}={rec[f'u_{t}']:.2f}" for t in TERMS]
    parts.append(f"kl={rec['kl']:.3f}")
    return " ".join(parts)


def format_history(history: list[dict], mode: str = "mean") -> str:
    """The learning curve as a text table: held-out one-step measures per evaluation."""
    cols = ["success", "collision", "U", *(f"u_{t}" for t in TERMS)]
    lines = ["trials    " + " ".join(f"{c:>10}" for c in cols)]
    for h in history:
        e = h.get("eval", {}).get(mode)
        if e:
            lines.append(f"{h['trials']:<9} " + " ".join(f"{e[c]:>10.4f}" for c in cols))
    return "\n".join(lines)


__all__ = [
    "Stage2Config",
    "Stage2Result",
    "advantages",
    "evaluate_contexts",
    "format_history",
    "make_config",
    "ppo_loss",
    "ppo_update",
    "train_stage2",
]
