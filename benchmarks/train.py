"""Stage I benchmark: training throughput, time to a validation NLL, and the acceptance checks.

    .venv/bin/python benchmarks/train.py --data DS [--epochs 5] [--threads 2] [--device cpu]
    .venv/bin/python benchmarks/train.py --generate 100000 --data /tmp/paper_1e5   # make it first

Reports: samples/s of the optimiser steps (data reads included, validation excluded) with
``--threads`` torch CPU threads; the training seconds until the validation NLL first falls to
``--target-nll`` (default: the marginal Gaussian's NLL minus ``--target-gain`` nats); and, on
held-out worlds, the mean path's collision-free rate (acceptance: >= 90 %) and whether it beats
the straight-line-to-goal baseline (lower collision rate). Writes a JSON report (``--json``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch

from autopath_data.config import apply_overrides, build, to_dict
from autopath_data.train.evaluate import (
    EvalConfig,
    SdfWindow,
    evaluate_prior,
    footprint_radius,
    format_report,
)
from autopath_data.train.stage1 import (
    Stage1Config,
    load_checkpoint,
    load_pairs,
    marginal_gaussian_nll,
    model_from_checkpoint,
    train_stage1,
)


def generate(n_paths: int, out: str, workers: int) -> None:
    from autopath_data.pipeline.runner import RunOptions, run

    run(RunOptions("paper", n_paths, out, workers=workers, progress=True))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset store (paper recipe, ~1e5 pairs)")
    ap.add_argument("--generate", type=int, default=0, help="first make DATA with N paths")
    ap.add_argument("--workers", type=int, default=2, help="pipeline workers for --generate")
    ap.add_argument("--out", default="/tmp/autopath_train_bench")
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--max-steps", type=int, default=0)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--eval-every", type=int, default=200, help="steps between validations")
    ap.add_argument("--val-batches", type=int, default=8, help="batches per validation")
    ap.add_argument("--target-nll", type=float, default=None)
    ap.add_argument("--target-gain", type=float, default=2.0)
    ap.add_argument("--eval-pairs", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--margin", type=float, default=None, help="default: the footprint radius")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default="", help="write the report here")
    args = ap.parse_args(argv)

    if args.generate and not Path(args.data).exists():
        t = time.perf_counter()
        generate(args.generate, args.data, args.workers)
        print(f"generated {args.data} in {time.perf_counter() - t:.0f} s")
    base = to_dict(Stage1Config())
    base.update(
        epochs=args.epochs,
        max_steps=args.max_steps,
        batch_size=args.batch,
        device=args.device,
        threads=args.threads,
        eval_every=args.eval_every,
        val_max_batches=args.val_batches,
    )
    cfg = build(Stage1Config, apply_overrides(base, args.set), field="stage1")
    splits = load_pairs(args.data, cfg.val_fraction, cfg.seed)
    rng = (cfg.model.log_std_min, cfg.model.log_std_max)
    marginal = marginal_gaussian_nll(splits.train, splits.val, rng)["nll"]
    target = args.target_nll if args.target_nll is not None else marginal - args.target_gain
    print(
        f"dataset {args.data}: {len(splits.train)} train / {len(splits.val)} val pairs; "
        f"marginal NLL {marginal:.3f}, target {target:.3f}; torch threads {args.threads}"
    )

    reached: dict[str, float] = {}

    def on_val(rec: dict) -> None:
        if "step" not in reached and rec["val_nll"] <= target:
            reached.update(step=rec["step"], train_seconds=rec["train_seconds"])

    res = train_stage1(splits, cfg, args.out, callback=on_val)
    device = "cuda" if args.device in ("cuda", "auto") and torch.cuda.is_available() else "cpu"
    best = load_checkpoint(Path(args.out) / "best.pt", map_location=device)
    model = model_from_checkpoint(best, device)  # the lowest validation NLL
    model.action_space = splits.action_space
    ecfg = EvalConfig(collision_margin=args.margin, samples=args.samples, max_pairs=args.eval_pairs)
    rep = evaluate_prior(
        model,
        splits.val,
        SdfWindow.from_metadata(splits.metadata),
        ecfg,
        device,
        footprint_radius=footprint_radius(splits.metadata),
    )
    rep["marginal_nll"] = marginal
    rep["best_step"] = int(best["step"])
    print(format_report(rep))
    out = {
        "dataset": args.data,
        "train_pairs": len(splits.train),
        "val_pairs": len(splits.val),
        "device": str(res.model.head.weight.device),
        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "threads": args.threads,
        "batch": args.batch,
        "steps": res.step,
        "samples_per_s": res.samples_per_second,
        "train_seconds": res.train_seconds,
        "wall_seconds": res.seconds,
        "target_nll": target,
        "steps_to_target": reached.get("step"),
        "seconds_to_target": reached.get("train_seconds"),
        "history": res.history,
        "eval": rep,
        "accept_collision_free_90": rep["mean_collision_free"] >= 0.9,
        "accept_beats_straight": rep["beats_straight"],
    }
    stt = out["seconds_to_target"]
    print(
        f"throughput {out['samples_per_s']:.0f} samples/s ({args.threads} threads, "
        f"batch {args.batch}, {out['device']}); "
        + (
            f"val NLL <= {target:.3f} after {stt:.0f} s ({out['steps_to_target']} steps)"
            if stt is not None
            else f"val NLL never reached {target:.3f}"
        )
    )
    print(
        f"acceptance (best.pt, step {rep['best_step']}): mean path collision-free "
        f"{rep['mean_collision_free']:.1%} "
        f"(>= 90 %: {out['accept_collision_free_90']}), straight-line collision "
        f"{rep['straight_collision']:.1%} (beaten: {out['accept_beats_straight']})"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=_num))
    return 0


def _num(v):
    return None if isinstance(v, float) and not math.isfinite(v) else str(v)


if __name__ == "__main__":
    sys.exit(main())
