"""``autopath-train``: Stage I maximum-likelihood training and evaluation of the path prior.

``autopath-train stage1 --data DS --out DIR [--epochs E] [--batch B] [--device D] [--resume]
[--set key=value ...]`` trains; ``autopath-train eval --ckpt C --data DS [--json]`` reports the
validation NLL and the geometric checks on held-out worlds. Bad input: exit 2, one line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from autopath_data.config import apply_overrides, build, to_dict
from autopath_data.errors import AutoPathError, ConfigError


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
    if args.quiet:
        data["progress"] = False
    cfg = build(Stage1Config, apply_overrides(data, args.set or []), field="stage1")
    resolve_device(cfg.device)  # fail fast, before opening the dataset
    splits = load_pairs(args.data, cfg.val_fraction, cfg.seed)
    res = train_stage1(splits, cfg, args.out, resume=args.resume)
    last = res.history[-1] if res.history else {}
    print(
        f"stage1: {res.step} steps, {res.samples_per_second:.0f} samples/s, "
        f"val NLL {last.get('val_nll', float('nan')):.3f} -> {res.checkpoint}"
    )
    return 0


def _eval(args: argparse.Namespace) -> int:
    from autopath_data.train.evaluate import EvalConfig, SdfWindow, evaluate_prior, format_report
    from autopath_data.train.stage1 import (
        load_checkpoint,
        load_pairs,
        model_from_checkpoint,
        resolve_device,
    )

    device = resolve_device(args.device)
    ck = load_checkpoint(args.ckpt, map_location=device)
    tcfg = ck["config"]
    splits = load_pairs(args.data, tcfg["val_fraction"], tcfg["seed"])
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
        model, splits.val, SdfWindow.from_metadata(splits.metadata), ecfg, device, splits.train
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


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="autopath-train", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("stage1", help="maximum-likelihood training on a dataset")
    s.add_argument("--data", required=True, help="dataset store (path or URL)")
    s.add_argument("--out", required=True, help="checkpoint folder (last.pt, best.pt)")
    s.add_argument("--epochs", type=int)
    s.add_argument("--batch", type=int)
    s.add_argument("--max-steps", type=int, dest="max_steps")
    s.add_argument("--device", help="auto, cpu or cuda")
    s.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="Stage1Config override")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_stage1)
    e = sub.add_parser("eval", help="NLL and geometric checks on held-out worlds")
    e.add_argument("--ckpt", required=True)
    e.add_argument("--data", required=True)
    e.add_argument("--device", default="cpu", help="auto, cpu or cuda")
    e.add_argument("--samples", type=int, default=16, help="M sampled paths per state")
    e.add_argument("--max-pairs", type=int, default=2000, dest="max_pairs")
    e.add_argument("--margin", type=float, default=0.1, help="collision margin (m)")
    e.add_argument("--set", action="append", metavar="KEY=VALUE", help="EvalConfig override")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (AutoPathError, ConfigError) as e:
        print(f"autopath-train: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
