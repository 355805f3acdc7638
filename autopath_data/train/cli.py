"""``autopath-train``: Stage I maximum-likelihood training and evaluation of the path prior, and
Stage II refinement (``autopath-train stage2 --init CKPT --recipe R --out DIR``).

``autopath-train stage1 DS --out DIR [--epochs E] [--batch B] [--device D] [--resume]
[--set key=value ...] [--no-progress]`` trains; ``autopath-train eval DS --ckpt C [--json]``
reports the validation NLL and the geometric checks on held-out worlds. The dataset may also be
given as ``--data DS`` (the older spelling) and ``--quiet`` is ``--no-progress``. Parsing, errors
and exit statuses come from :mod:`autopath_data.cli`; bad input: exit 2, one line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from autopath_data.cli import (
    add_command,
    add_dataset,
    add_no_progress,
    add_out,
    add_overrides,
    root_parser,
    run_main,
    subcommands,
)
from autopath_data.config import apply_overrides, build, check_range, to_dict
from autopath_data.errors import ConfigError

PROG = "autopath-train"

# Upper bounds of the training settings (docs/reliability.md, "Bounded inputs"); Stage1Config
# checks the lower bounds. (lo, hi) closed, (lo, hi, "(]") open at lo. (EvalConfig declares
# its ranges with its fields.)
STAGE1_RANGES = {
    "epochs": (1, 10**6),
    "max_steps": (0, 10**9),
    "batch_size": (1, 2**20),
    "lr": (0, 10, "(]"),
    "warmup_steps": (0, 10**9),
    "weight_decay": (0, 10),
    "w_ent": (0, 1000),
    "w_l2": (0, 1000),
    "grad_clip": (0, 10**6),
    "num_workers": (0, 256),
    "threads": (0, 1024),
    "eval_every": (0, 10**9),
    "ckpt_every": (0, 10**9),
    "val_max_batches": (0, 10**9),
    "seed": (0, 2**63, "[)"),
}


def _bound(cfg, prefix: str, ranges: dict) -> None:
    """ConfigError("prefix.key", "must be in [lo, hi], got X") for a setting out of range."""
    for key, spec in ranges.items():
        if getattr(cfg, key, None) is not None:
            br = spec[2] if len(spec) > 2 else "[]"
            check_range(
                getattr(cfg, key),
                f"{prefix}.{key}",
                spec[0],
                spec[1],
                lo_open=br[0] == "(",
                hi_open=br[1] == ")",
            )


def _check_out_dir(out: str) -> None:
    """OUT is created (with its parents) by the trainer; refuse only a file in its way."""
    for p in (Path(out), *Path(out).parents):
        if p.exists():
            if not p.is_dir():
                raise ConfigError("--out", f"{out}: {p} exists and is not a directory")
            break


def _stage1(args: argparse.Namespace) -> int:
    from autopath_data.train.stage1 import Stage1Config, load_pairs, resolve_device, train_stage1

    data = to_dict(Stage1Config())
    if args.resume and (Path(args.out) / "last.pt").is_file():
        from autopath_data.train.stage1 import load_checkpoint

        data = load_checkpoint(Path(args.out) / "last.pt")["config"]
    for key, val in (("epochs", args.epochs), ("batch_size", args.batch), ("device", args.device)):
        if val is not None:
            data[key] = val
    if args.max_steps is not None:
        data["max_steps"] = args.max_steps
    if args.no_progress:
        data["progress"] = False
    cfg = build(Stage1Config, apply_overrides(data, args.set or []), field="stage1")
    _bound(cfg, "stage1", STAGE1_RANGES)
    _check_out_dir(args.out)
    resolve_device(cfg.device)  # fail fast, before opening the dataset
    splits = load_pairs(args.dataset, cfg.val_fraction, cfg.seed)
    res = train_stage1(splits, cfg, args.out, resume=args.resume)
    last = res.history[-1] if res.history else {}
    if args.json:
        keys = ("step", "epoch", "seconds", "samples", "samples_per_second", "checkpoint")
        _print_json({**{k: getattr(res, k) for k in keys}, "history": res.history})
        return 0
    print(
        f"stage1: {res.step} steps, {res.samples_per_second:.0f} samples/s, "
        f"val NLL {last.get('val_nll', float('nan')):.3f} -> {res.checkpoint}"
    )
    return 0


def _eval(args: argparse.Namespace) -> int:
    from autopath_data.train.evaluate import (
        EvalConfig,
        SdfWindow,
        evaluate_prior,
        footprint_radius,
        format_report,
    )
    from autopath_data.train.stage1 import (
        load_checkpoint,
        load_pairs,
        model_from_checkpoint,
        resolve_device,
    )

    device = resolve_device(args.device)
    if Path(args.ckpt).is_dir():
        raise ConfigError("--ckpt", f"{args.ckpt} is a directory, expected a checkpoint file")
    ck = load_checkpoint(args.ckpt, map_location=device)
    tcfg = ck["config"]
    splits = load_pairs(args.dataset, tcfg["val_fraction"], tcfg["seed"])
    model = model_from_checkpoint(ck, device)
    model.action_space = splits.action_space
    ecfg = build(
        EvalConfig,
        apply_overrides(
            {
                "samples": args.samples,
                "max_pairs": args.max_pairs,
                "collision_margin": args.margin,
                "use_prev_action": bool(tcfg.get("use_prev_action", False)),
            },
            args.set or [],
        ),
        field="eval",
    )
    report = evaluate_prior(
        model,
        splits.val,
        SdfWindow.from_metadata(splits.metadata),
        ecfg,
        device,
        splits.train,
        footprint_radius=footprint_radius(splits.metadata),
    )
    report["same_dataset"] = ck["fingerprint"] == splits.fingerprint
    report["step"] = int(ck["step"])
    if args.json:
        print(json.dumps(report, indent=2, sort_keys=True))
    else:
        print(format_report(report))
        if not report["same_dataset"]:
            print("note: the checkpoint was trained on another dataset (fingerprint differs)")
    return 0


def _print_json(report: dict) -> None:
    """``report`` as JSON on stdout (numpy scalars as numbers, paths as text)."""

    def plain(o):
        return o.item() if hasattr(o, "item") else str(o)

    print(json.dumps(report, indent=2, default=plain))


def _stage2(args: argparse.Namespace) -> int:
    from autopath_data.pipeline.recipe import load_recipe
    from autopath_data.train.stage1 import load_checkpoint
    from autopath_data.train.stage2 import Stage2Config, format_history, train_stage2

    data = to_dict(Stage2Config())
    last = Path(args.out) / "last.pt"
    if args.resume and last.is_file():
        data = load_checkpoint(last).get("stage2", {}).get("config", data)
    recipe_set = [s.split(".", 1)[1] for s in args.set or [] if s.startswith("recipe.")]
    sets = [s for s in args.set or [] if not s.startswith("recipe.")]
    sets += [f"utility.{t}.enabled=false" for t in args.ablate or []]
    if args.trials is not None:
        data["trials"] = args.trials
    if args.no_progress:
        data["progress"] = False
    cfg = build(Stage2Config, apply_overrides(data, sets), field="stage2")
    if Path(args.init).is_dir():
        raise ConfigError("--init", f"{args.init} is a directory, expected a checkpoint file")
    _check_out_dir(args.out)
    recipe = load_recipe(args.recipe, recipe_set)
    res = train_stage2(args.init, recipe, cfg, args.out, resume=args.resume)
    if args.json:
        keys = ("trials", "batches", "seconds", "checkpoint")
        _print_json({**{k: getattr(res, k) for k in keys}, "history": res.history})
        return 0
    print(format_history(res.history))
    first = res.history[0].get("eval", {}).get("mean", {})
    end = res.history[-1].get("eval", {}).get("mean", {})
    print(
        f"stage2: {res.trials} trials in {res.seconds:.0f} s; held-out mean-path success "
        f"{first.get('success', float('nan')):.3f} -> {end.get('success', float('nan')):.3f}, "
        f"U {first.get('U', float('nan')):.3f} -> {end.get('U', float('nan')):.3f} "
        f"-> {res.checkpoint}"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = root_parser(
        PROG,
        "Stage I maximum-likelihood training and evaluation of the AutoPath path prior, "
        "and its Stage II refinement.",
        epilog="example:\n  autopath-train stage1 data/paper --out runs/prior --epochs 5",
    )
    sub = subcommands(parser)
    s = add_command(
        sub,
        "stage1",
        help="Train the path prior by maximum likelihood on a dataset.",
        description="Train the path prior by maximum likelihood on a dataset (split by world "
        "into train and validation); checkpoints go to DIR/last.pt and DIR/best.pt.",
        example=(
            "autopath-train stage1 data/paper --out runs/prior --epochs 5 --batch 256",
            "autopath-train stage1 data/paper --out runs/prior --resume",
        ),
    )
    add_dataset(s, option="--data")
    add_out(s, "Checkpoint folder (last.pt, best.pt), created when missing.")
    s.add_argument(
        "--epochs",
        type=int,
        metavar="E",
        help="Training epochs; the default is Stage1Config's (10), or the checkpoint's with "
        "--resume.",
    )
    s.add_argument(
        "--batch",
        type=int,
        metavar="B",
        help="Batch size; the default is Stage1Config's (256), or the checkpoint's with --resume.",
    )
    s.add_argument(
        "--max-steps",
        type=int,
        dest="max_steps",
        metavar="N",
        help="Stop after N optimiser steps in all; the default is Stage1Config's (0: run every "
        "epoch), or the checkpoint's with --resume.",
    )
    s.add_argument(
        "--device",
        metavar="DEVICE",
        help="Where to train: auto, cpu or cuda; the default is Stage1Config's (auto), or the "
        "checkpoint's with --resume.",
    )
    s.add_argument(
        "--resume",
        action="store_true",
        help="Continue from DIR/last.pt with its settings (flags given here override them).",
    )
    add_overrides(s, "Override a Stage1Config value (a TOML value), e.g. lr=3e-4; repeatable.")
    add_no_progress(s, "--quiet")
    s.add_argument(
        "--json", action="store_true", help="Print the result (steps, speed, history) as JSON."
    )
    s.set_defaults(func=_stage1)
    e = add_command(
        sub,
        "eval",
        help="Report the validation NLL and geometric checks on held-out worlds.",
        description="Report the validation NLL and the geometric checks of sampled paths on "
        "the held-out worlds of the dataset (the checkpoint's split).",
        example="autopath-train eval data/paper --ckpt runs/prior/best.pt --samples 16",
    )
    add_dataset(e, option="--data")
    e.add_argument(
        "--ckpt",
        required=True,
        metavar="FILE",
        help="Checkpoint written by 'autopath-train stage1' (last.pt or best.pt).",
    )
    e.add_argument(
        "--device", default="cpu", metavar="DEVICE", help="Where to run: auto, cpu or cuda."
    )
    e.add_argument(
        "--samples",
        type=int,
        default=16,
        metavar="M",
        help="Paths sampled per state (M).",
    )
    e.add_argument(
        "--max-pairs",
        type=int,
        default=2000,
        dest="max_pairs",
        metavar="N",
        help="Held-out pairs checked; 0 checks them all.",
    )
    e.add_argument(
        "--margin",
        type=float,
        default=None,
        metavar="METRES",
        help="Collision margin: a path point collides where the SDF is below it. "
        "Default: the dataset's footprint (its circumscribed radius).",
    )
    add_overrides(
        e, "Override an EvalConfig value (a TOML value), e.g. path_points=32; repeatable."
    )
    e.add_argument("--json", action="store_true", help="Print the report as JSON.")
    e.set_defaults(func=_eval)
    t = add_command(
        sub,
        "stage2",
        help="Refine a prior by one-step interaction with the risk-sensitive utility (PPO).",
        description="Stage II: refine a Stage I prior on a recipe's training worlds by one-step "
        "trials (sample, decode, execute once, score with the utility U) and PPO's clipped "
        "objective; checkpoints DIR/last.pt and DIR/best.pt load like Stage I's. The learning "
        "curve (held-out one-step measures) goes to DIR/history.json.",
        example=(
            "autopath-train stage2 --init runs/prior/last.pt --recipe paper --out runs/stage2",
            "autopath-train stage2 --init runs/prior/last.pt --recipe paper --out runs/no-curv "
            "--ablate curv_var --trials 32768",
        ),
    )
    t.add_argument(
        "--init", required=True, metavar="CKPT", help="The Stage I checkpoint to refine."
    )
    t.add_argument(
        "--recipe",
        required=True,
        metavar="RECIPE",
        help="Recipe whose training worlds give the contexts (name or TOML file).",
    )
    add_out(t, "Checkpoint folder, created when missing.")
    t.add_argument(
        "--trials",
        type=int,
        metavar="N",
        help="One-step trials in all; the default is Stage2Config's, or the checkpoint's with "
        "--resume.",
    )
    t.add_argument(
        "--ablate",
        action="append",
        choices=("safe", "len", "curv_var", "len_var", "temp"),
        metavar="TERM",
        help="Leave a shaping term out of U (safe, len, curv_var, len_var, temp); repeatable.",
    )
    t.add_argument(
        "--resume",
        action="store_true",
        help="Continue from DIR/last.pt with its settings (flags given here override them).",
    )
    add_overrides(
        t,
        "Override a Stage2Config value (a TOML value), e.g. lr=3e-5 or contexts.worlds=64; "
        "keys starting with 'recipe.' override the recipe; repeatable.",
    )
    add_no_progress(t)
    t.add_argument(
        "--json", action="store_true", help="Print the result (trials, history) as JSON."
    )
    t.set_defaults(func=_stage2)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run_main(PROG, build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
