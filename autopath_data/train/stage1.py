"""Stage I: offline maximum-likelihood initialisation of the Gaussian path prior.

Loss per batch (paper, Sec. "Stage I"): negative log-likelihood of the dataset's latent
actions ``z = atanh(a_norm)`` + ``w_ent * (-entropy)`` (Gaussian entropy of z, the proxy for
the tanh-Gaussian's) + ``w_l2 * mean(mu^2)`` (L2 on the latent mean, which keeps tanh out of
saturation); AdamW's ``weight_decay`` is the L2 on the parameters. The NLL in z-space and in
a_norm-space differ by the tanh Jacobian of the data only, so their gradients are equal;
reported NLLs are in a_norm space (nats per pair). The previous action is zeroed unless
``use_prev_action``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from autopath_data.config import build, check, to_dict
from autopath_data.errors import ConfigError, DatasetError
from autopath_data.fields import STATE_FIELDS, field_specs
from autopath_data.train.model import (
    GaussianPathPrior,
    PriorConfig,
    gaussian_entropy,
    gaussian_log_prob,
    safe_atanh,
    tanh_gaussian_log_prob,
)

CKPT_FORMAT = 1
STATE_KEYS = STATE_FIELDS  # the model's state: the stored fields of the schema's "state" role
# ... plus the optional state fields a dataset may hold (``samples/goal_direction``)
OPTIONAL_STATE_KEYS = tuple(
    s.name for s in field_specs().values() if s.group == "samples" and s.optional and s.state
)


@dataclass(frozen=True)
class Stage1Config:
    """Stage I hyper-parameters. Steps are optimiser steps; lr in AdamW units."""

    model: PriorConfig = field(default_factory=PriorConfig)
    epochs: int = 10
    max_steps: int = 0  # 0: epochs * batches per epoch
    batch_size: int = 256
    lr: float = 1e-3
    min_lr_ratio: float = 0.05
    warmup_steps: int = 200
    weight_decay: float = 1e-4
    w_ent: float = 1e-3
    w_l2: float = 1e-3
    grad_clip: float = 5.0
    use_prev_action: bool = False
    init_from_marginal: bool = True  # start at the train split's marginal Gaussian over z
    val_fraction: float = 0.1
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    amp: bool = True  # only used on CUDA
    amp_dtype: Literal["bfloat16", "float16"] = "bfloat16"
    num_workers: int = 0
    threads: int = 0  # torch intra-op CPU threads; 0: leave torch's setting alone
    eval_every: int = 0  # steps; 0: once per epoch
    ckpt_every: int = 500  # steps; also at every epoch end
    val_max_batches: int = 0  # 0: the whole validation split
    progress: bool = True

    def __post_init__(self) -> None:
        check(self.epochs >= 1, "epochs", f"must be >= 1, got {self.epochs}")
        check(self.max_steps >= 0, "max_steps", f"must be >= 0, got {self.max_steps}")
        check(self.batch_size >= 1, "batch_size", f"must be >= 1, got {self.batch_size}")
        check(self.lr > 0, "lr", f"must be > 0, got {self.lr}")
        check(0 <= self.min_lr_ratio <= 1, "min_lr_ratio", "must be in [0, 1]")
        check(self.warmup_steps >= 0, "warmup_steps", "must be >= 0")
        check(self.weight_decay >= 0, "weight_decay", "must be >= 0")
        check(self.w_ent >= 0, "w_ent", "must be >= 0")
        check(self.w_l2 >= 0, "w_l2", "must be >= 0")
        check(self.grad_clip >= 0, "grad_clip", "must be >= 0 (0: off)")
        check(0 < self.val_fraction < 1, "val_fraction", "must be in (0, 1)")
        check(self.num_workers >= 0, "num_workers", "must be >= 0")
        check(self.threads >= 0, "threads", "must be >= 0 (0: torch default)")
        check(self.eval_every >= 0, "eval_every", "must be >= 0")
        check(self.ckpt_every >= 0, "ckpt_every", "must be >= 0")
        check(self.val_max_batches >= 0, "val_max_batches", "must be >= 0")


def make_config(overrides: Mapping[str, Any] | None = None) -> Stage1Config:
    """Stage1Config from a (nested) mapping; unknown keys raise ConfigError('stage1.x')."""
    return build(Stage1Config, overrides or {}, field="stage1")


# -- data ------------------------------------------------------------------------------
class TensorPairs(Dataset):
    """Map-style dataset over in-memory tensors; yields the loader's dict-of-tensors contract."""

    def __init__(self, tensors: Mapping[str, torch.Tensor]):
        lengths = {k: len(v) for k, v in tensors.items()}
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"tensor fields differ in length: {lengths}")
        self.tensors = dict(tensors)
        self._n = next(iter(lengths.values()))

    def __len__(self) -> int:
        return self._n

    returns_batches = True

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[i] for k, v in self.tensors.items()}

    def __getitems__(self, idx: list[int]) -> dict[str, torch.Tensor]:
        t = torch.as_tensor(idx)
        return {k: v[t] for k, v in self.tensors.items()}


@dataclass
class PairSplits:
    """Train / validation pair datasets (split by world) and what the trainer records."""

    train: Dataset
    val: Dataset
    fingerprint: str
    metadata: dict = field(default_factory=dict)
    action_space: Any = None
    source: str = ""


FINGERPRINT_KEYS = ("format", "schema_version", "recipe", "canonical", "layout", "provenance")


def fingerprint_of(metadata: Mapping[str, Any]) -> str:
    """A short stable hash of what defines the dataset: layout and counts, recipe, canonical
    parameters and provenance (creation time, seeds); not the stats, which may be rewritten."""
    keep = {k: metadata.get(k) for k in FINGERPRINT_KEYS}
    counts = dict(metadata.get("counts") or {})
    keep["counts"] = {k: counts.get(k) for k in ("samples", "paths", "worlds", "shards")}
    text = json.dumps(keep, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _split_tensor_pairs(
    tensors: Mapping[str, torch.Tensor], val_fraction: float, seed: int
) -> tuple[TensorPairs, TensorPairs]:
    worlds = np.unique(tensors["world_index"].numpy())
    rng = np.random.default_rng(seed)
    n_val = max(1, int(round(val_fraction * len(worlds))))
    if len(worlds) < 2:
        raise DatasetError("a split by world needs at least 2 worlds")
    val_worlds = rng.choice(worlds, size=min(n_val, len(worlds) - 1), replace=False)
    is_val = torch.from_numpy(np.isin(tensors["world_index"].numpy(), val_worlds))
    tr = {k: v[~is_val] for k, v in tensors.items()}
    va = {k: v[is_val] for k, v in tensors.items()}
    return TensorPairs(tr), TensorPairs(va)


def splits_from_tensors(
    tensors: Mapping[str, torch.Tensor], val_fraction: float = 0.1, seed: int = 0
) -> PairSplits:
    """PairSplits over in-memory tensors (must include ``world_index``)."""
    tr, va = _split_tensor_pairs(tensors, val_fraction, seed)
    meta = {"pairs": len(tensors["rho"]), "source": "tensors"}
    h = hashlib.sha256()
    for k in sorted(tensors):
        h.update(k.encode())
        h.update(tensors[k].numpy().tobytes())
    return PairSplits(tr, va, h.hexdigest()[:16], meta, None, "tensors")


def load_pairs(path: str | os.PathLike, val_fraction: float = 0.1, seed: int = 0) -> PairSplits:
    """Open a dataset store written by ``autopath_data.dataset`` and split it by world.

    The splits read whole batches (``AutoPathTorchDataset(batched=True)``) and keep the stored
    previous action; the trainer zeroes it unless ``use_prev_action``.
    """
    from autopath_data.dataset import open_dataset
    from autopath_data.dataset.torch_data import AutoPathTorchDataset

    p = str(path)
    if "://" not in p and not Path(p).exists():
        raise DatasetError(f"{p}: dataset not found")
    ds = open_dataset(p)
    train_idx, val_idx = ds.split_by_world(val_fraction, seed)
    if len(train_idx) == 0 or len(val_idx) == 0:
        raise DatasetError(
            f"{p}: split by world left an empty side ({len(train_idx)} train, "
            f"{len(val_idx)} val samples)"
        )
    meta = dict(ds.metadata)

    def make(idx):
        return AutoPathTorchDataset(idx, stage1_zero_prev_action=False, batched=True)

    return PairSplits(
        make(train_idx),
        make(val_idx),
        fingerprint_of(meta),
        meta,
        action_space_from_metadata(meta),
        p,
    )


def action_space_from_metadata(meta: Mapping[str, Any]):
    """The dataset's PolarActionSpace (``canonical.action_space``: n, r_max, cone)."""
    from autopath_data.canonical.action import PolarActionSpace

    node = (meta.get("canonical") or {}).get("action_space") or {}
    names = ("n", "r_max", "theta_min", "theta_max")
    return PolarActionSpace(**{k: node[k] for k in names if k in node})


# -- training --------------------------------------------------------------------------
def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device", "cuda requested but no CUDA device is available")
    if name not in ("cpu", "cuda"):
        raise ConfigError("device", f"must be auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def state_of(batch: Mapping[str, torch.Tensor], device, use_prev_action: bool) -> dict:
    """The model's state dict from a loader batch, on ``device``; prev_action 0 unless asked."""
    sdf = batch["sdf"].to(device, non_blocking=True).float()
    rho = batch["rho"].to(device, non_blocking=True).float().reshape(-1)
    prev = batch["prev_action"].to(device, non_blocking=True).float()
    if not use_prev_action:
        prev = torch.zeros_like(prev)
    state = {"sdf": sdf, "rho": rho, "prev_action": prev}
    for k in OPTIONAL_STATE_KEYS:  # present when the dataset stores them
        if k in batch:
            state[k] = batch[k].to(device, non_blocking=True).float()
    return state


def latent_of(batch: Mapping[str, torch.Tensor], device) -> torch.Tensor:
    if "z" in batch:
        return batch["z"].to(device, non_blocking=True).float()
    return safe_atanh(batch["action"].to(device, non_blocking=True).float())


def lr_lambda(cfg: Stage1Config, total_steps: int) -> Callable[[int], float]:
    """Linear warmup to 1, then cosine to ``min_lr_ratio`` at ``total_steps``."""
    warm = min(cfg.warmup_steps, max(total_steps - 1, 0))

    def f(step: int) -> float:
        if warm and step < warm:
            return (step + 1) / warm
        t = min(1.0, (step - warm) / max(1, total_steps - warm))
        return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t))

    return f


def stage1_loss(
    model: GaussianPathPrior, state: dict, z: torch.Tensor, cfg: Stage1Config
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Stage I loss of a batch and its detached parts (NLL of z, entropy), as tensors."""
    mean, log_std = model(state)
    nll = -gaussian_log_prob(z, mean, log_std).mean()
    ent = gaussian_entropy(log_std).mean()
    l2 = (mean * mean).mean()
    loss = nll - cfg.w_ent * ent + cfg.w_l2 * l2
    return loss, {"nll_z": nll.detach(), "entropy": ent.detach()}


@torch.no_grad()
def validation_nll(
    model: GaussianPathPrior,
    loader,
    device,
    use_prev_action: bool = False,
    max_batches: int = 0,
) -> dict[str, float]:
    """Mean NLL per pair on ``loader``: in a_norm space (``nll``) and latent space (``nll_z``)."""
    was = model.training
    model.eval()
    tot_a = tot_z = 0.0
    count = 0
    for i, batch in enumerate(loader):
        if max_batches and i >= max_batches:
            break
        state = state_of(batch, device, use_prev_action)
        mean, log_std = model(state)
        a = batch["action"].to(device).float()
        tot_a += float(-tanh_gaussian_log_prob(a, mean, log_std).sum())
        tot_z += float(-gaussian_log_prob(latent_of(batch, device), mean, log_std).sum())
        count += a.shape[0]
    model.train(was)
    if count == 0:
        raise DatasetError("validation split is empty")
    return {"nll": tot_a / count, "nll_z": tot_z / count, "pairs": count}


@torch.no_grad()
def marginal_gaussian(train, max_pairs: int = 20000, batch_size: int = 1024):
    """(mean, log_std) [2n] of the latent actions z over (the first ``max_pairs`` of) ``train``."""
    zs, n = [], 0
    for b in eval_loader(train, batch_size):
        zs.append(latent_of(b, "cpu"))
        n += len(zs[-1])
        if n >= max_pairs:
            break
    z = torch.cat(zs)[:max_pairs].double()
    return z.mean(0).float(), z.std(0).clamp_min(1e-6).log().float()


@torch.no_grad()
def marginal_gaussian_nll(
    train,
    val,
    log_std_range: tuple[float, float] | None = None,
    batch_size: int = 1024,
) -> dict[str, float]:
    """Baseline: a state-independent diagonal Gaussian over z fitted to the train actions,
    scored (tanh-Gaussian, a_norm space) on the validation actions. ``log_std_range`` clamps
    its log-std to the model's range, for a comparison within the same family."""
    mean, log_std = marginal_gaussian(train, max_pairs=1 << 62, batch_size=batch_size)
    if log_std_range is not None:
        log_std = log_std.clamp(*log_std_range)
    tot = 0.0
    n = 0
    for b in eval_loader(val, batch_size):
        a = b["action"].float()
        tot += float(-tanh_gaussian_log_prob(a, mean, log_std).sum())
        n += a.shape[0]
    return {"nll": tot / max(n, 1), "pairs": n}


def save_checkpoint(path: Path, payload: dict) -> None:
    """Atomic torch.save (tmp + rename) so a killed run never leaves a torn checkpoint."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def save_run_checkpoints(out: Path, payload: dict, is_best: bool = False) -> None:
    """A training run's checkpoints in its folder ``out``: ``payload`` to ``last.pt``, and to
    ``best.pt`` too when ``is_best`` (each written atomically)."""
    save_checkpoint(out / "last.pt", payload)
    if is_best:
        save_checkpoint(out / "best.pt", payload)


def resume_checkpoint(out: Path | None, map_location="cpu") -> dict:
    """The checkpoint ``out/last.pt`` that a resumed run continues from; DatasetError when there
    is none (or no ``out``)."""
    if out is None or not (out / "last.pt").is_file():
        raise DatasetError(f"{out}/last.pt: nothing to resume")
    return load_checkpoint(out / "last.pt", map_location=map_location)


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """Load a checkpoint safely (``weights_only=True``); DatasetError names a bad file."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: checkpoint not found")
    try:
        ck = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad file
        raise DatasetError(f"{p}: not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(ck, dict) or ck.get("format") != CKPT_FORMAT:
        raise DatasetError(f"{p}: not an autopath-train checkpoint (format {CKPT_FORMAT})")
    return ck


def model_from_checkpoint(ck: Mapping[str, Any], device="cpu") -> GaussianPathPrior:
    cfg = build(PriorConfig, ck["config"]["model"], field="model")
    model = GaussianPathPrior(cfg).to(device)
    model.load_state_dict(ck["model"])
    model.eval()
    return model


@dataclass
class Stage1Result:
    model: GaussianPathPrior
    step: int
    epoch: int
    history: list[dict]
    checkpoint: Path | None
    seconds: float  # wall time of this call (training, validation, checkpoints)
    samples: int  # pairs seen by the optimiser in this call
    train_seconds: float = 0.0  # of ``seconds``, the optimiser steps and data reads only

    @property
    def samples_per_second(self) -> float:
        return self.samples / max(self.train_seconds, 1e-9)


def _identity(x):
    return x


def _returns_batches(data: Dataset) -> bool:
    """Whether ``data.__getitems__`` returns one batch dict (also through a ``Subset``)."""
    inner = getattr(data, "dataset", None)
    return bool(getattr(data, "returns_batches", getattr(inner, "returns_batches", False)))


def eval_loader(data: Dataset, batch_size: int = 512, num_workers: int = 0) -> DataLoader:
    """An in-order loader over ``data`` yielding batch dicts (whatever the dataset kind)."""
    batched = _returns_batches(data)
    return DataLoader(
        data,
        batch_size=batch_size,
        shuffle=False,
        num_workers=num_workers,
        collate_fn=_identity if batched else None,
    )


class _Batches:
    """Epoch-seeded shuffling so a resumed run sees the same batch order without re-reading
    the batches it skips. Datasets with ``__getitems__`` returning a batch dict (TensorPairs)
    are fetched a batch at a time."""

    def __init__(self, data: Dataset, cfg: Stage1Config, pin: bool):
        self.data, self.cfg, self.pin = data, cfg, pin

    def __len__(self) -> int:
        n, b = len(self.data), self.cfg.batch_size
        return n // b if n > b else 1

    def epoch(self, epoch: int, skip: int = 0) -> DataLoader:
        g = torch.Generator()
        g.manual_seed(self.cfg.seed * 1_000_003 + epoch)
        order = torch.randperm(len(self.data), generator=g).tolist()
        b = self.cfg.batch_size
        batches = [order[i * b : (i + 1) * b] for i in range(len(self))][skip:]
        batched = _returns_batches(self.data)
        return DataLoader(
            self.data,
            batch_sampler=batches,
            num_workers=self.cfg.num_workers,
            pin_memory=self.pin,
            collate_fn=_identity if batched else None,
        )


def train_stage1(
    splits: PairSplits,
    cfg: Stage1Config,
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    callback: Callable[[dict], bool | None] | None = None,
) -> Stage1Result:
    """Fit the prior by maximum likelihood. Writes ``last.pt`` / ``best.pt`` in ``out_dir``.

    ``resume`` continues from ``out_dir/last.pt`` (same dataset fingerprint required).
    ``callback(record)`` is called after each validation; returning True stops training.
    """
    device = resolve_device(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    has_goal = "goal_direction" in splits.train[0]
    if has_goal and not cfg.model.goal_direction:  # the dataset's goal input: feed it
        cfg = replace(cfg, model=replace(cfg.model, goal_direction=True))
    elif cfg.model.goal_direction and not has_goal:
        raise ConfigError(
            "stage1.model.goal_direction",
            "the dataset stores no samples/goal_direction (canonical.goal_direction = false)",
        )
    if cfg.model.n * 2 != _action_dim(splits.train):
        raise ConfigError(
            "stage1.model.n",
            f"dataset actions have {_action_dim(splits.train)} dims, model expects "
            f"{2 * cfg.model.n}",
        )
    model = GaussianPathPrior(cfg.model, action_space=splits.action_space).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    batches = _Batches(splits.train, cfg, pin=device.type == "cuda")
    per_epoch = len(batches)
    total = cfg.max_steps or cfg.epochs * per_epoch
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg, total))
    val_loader = eval_loader(splits.val, max(cfg.batch_size, 512), cfg.num_workers)
    step = epoch = 0
    history: list[dict] = []
    best = math.inf
    if resume:
        ck = resume_checkpoint(out, device)
        if ck["fingerprint"] != splits.fingerprint:
            raise DatasetError(
                f"{out}/last.pt: trained on dataset {ck['fingerprint']}, not {splits.fingerprint}"
            )
        if ck["config"]["model"] != to_dict(cfg.model):
            raise ConfigError("stage1.model", f"differs from the model in {out}/last.pt")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        step, epoch, history = ck["step"], ck["epoch"], list(ck["history"])
        best = min((h["val_nll"] for h in history), default=math.inf)
        torch.set_rng_state(ck["rng"])
    elif cfg.init_from_marginal:
        model.init_output(*marginal_gaussian(splits.train))
        torch.manual_seed(cfg.seed)  # the same draws whatever the data read

    amp = device.type == "cuda" and cfg.amp
    amp_dtype = torch.bfloat16 if cfg.amp_dtype == "bfloat16" else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=amp and amp_dtype == torch.float16)

    def payload() -> dict:
        return {
            "format": CKPT_FORMAT,
            "model": model.state_dict(),
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "step": step,
            "epoch": epoch,
            "config": to_dict(cfg),
            "fingerprint": splits.fingerprint,
            "dataset": splits.source,
            "history": history,
            "rng": torch.get_rng_state(),
        }

    def checkpoint(is_best: bool = False) -> None:
        if out is not None:
            save_run_checkpoints(out, payload(), is_best)

    def evaluate_now() -> bool:
        nonlocal best
        v = validation_nll(model, val_loader, device, cfg.use_prev_action, cfg.val_max_batches)
        rec = {
            "step": step,
            "epoch": epoch,
            "val_nll": v["nll"],
            "val_nll_z": v["nll_z"],
            "lr": float(sched.get_last_lr()[0]),
            "seconds": time.perf_counter() - t0 + prior_seconds,
            "train_seconds": train_s + prior_train,
            "samples": samples + prior_samples,
        }
        history.append(rec)
        is_best = v["nll"] < best
        best = min(best, v["nll"])
        checkpoint(is_best)
        return bool(callback(rec)) if callback else False

    prior_seconds = history[-1]["seconds"] if history else 0.0
    prior_train = history[-1].get("train_seconds", 0.0) if history else 0.0
    prior_samples = history[-1].get("samples", 0) if history else 0
    t0 = time.perf_counter()
    samples = 0
    train_s = 0.0
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=step, desc="stage1", unit="step", dynamic_ncols=True)
    stop = False
    model.train()
    while step < total and not stop:
        skip = step - epoch * per_epoch  # batches already done in this epoch (resume)
        tb = time.perf_counter()
        for batch in batches.epoch(epoch, skip):
            state = state_of(batch, device, cfg.use_prev_action)
            z = latent_of(batch, device)
            with torch.autocast(device.type, dtype=amp_dtype, enabled=amp):
                loss, info = stage1_loss(model, state, z, cfg)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            if cfg.grad_clip:
                scaler.unscale_(opt)
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            scaler.step(opt)
            scaler.update()
            sched.step()
            step += 1
            samples += z.shape[0]
            train_s += time.perf_counter() - tb
            if step - epoch * per_epoch >= per_epoch:
                epoch += 1
            if bar is not None:
                bar.update(1)
                if step % 10 == 0 or step == total:  # float() syncs a GPU: not every step
                    bar.set_postfix(
                        loss=f"{float(loss.detach()):.3f}", nll_z=f"{float(info['nll_z']):.3f}"
                    )
            at_epoch_end = step == epoch * per_epoch
            if (cfg.eval_every and step % cfg.eval_every == 0) or (
                not cfg.eval_every and at_epoch_end
            ):
                stop = evaluate_now()
            elif (cfg.ckpt_every and step % cfg.ckpt_every == 0) or at_epoch_end:
                checkpoint()
            if stop or step >= total:
                break
            tb = time.perf_counter()
    if not history or history[-1]["step"] != step:
        evaluate_now()
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t0
    model.eval()
    return Stage1Result(
        model, step, epoch, history, (out / "last.pt") if out else None, seconds, samples, train_s
    )


def _action_dim(data: Dataset) -> int:
    return int(data[0]["action"].shape[-1])


__all__ = [
    "PairSplits",
    "Stage1Config",
    "Stage1Result",
    "TensorPairs",
    "fingerprint_of",
    "load_checkpoint",
    "load_pairs",
    "make_config",
    "marginal_gaussian_nll",
    "model_from_checkpoint",
    "resume_checkpoint",
    "save_run_checkpoints",
    "splits_from_tensors",
    "train_stage1",
    "validation_nll",
]
