"""Several Stage I priors scored on the same pairs of a dataset none of them was trained on.

``autopath-train eval`` scores a checkpoint on its own held-out split, so two priors trained
with different seeds are scored on different worlds. This takes one dataset (make it with
another root seed, e.g. ``autopath-gen run paper --paths 20000 --seed 99 --out DS``), keeps
``--fraction`` of its worlds (split seed 0, the same for every prior) and prints each
prior's validation NLL and geometric checks there.

    .venv/bin/python benchmarks/prior_nll.py DS runs/prior/best.pt runs/prior2/best.pt
"""

from __future__ import annotations

import argparse
import json

from autopath_data.train.evaluate import EvalConfig, SdfWindow, evaluate_prior, footprint_radius
from autopath_data.train.stage1 import load_checkpoint, load_pairs, model_from_checkpoint

KEYS = ("val_nll", "marginal_nll", "mean_collision", "best_of_m_collision", "mean_end_error")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("ckpts", nargs="+")
    ap.add_argument("--fraction", type=float, default=0.95, help="Share of the worlds scored.")
    ap.add_argument("--samples", type=int, default=16)
    args = ap.parse_args()
    splits = load_pairs(args.dataset, args.fraction, 0)
    window = SdfWindow.from_metadata(splits.metadata)
    radius = footprint_radius(splits.metadata)
    print(f"{len(splits.val)} pairs")
    for path in args.ckpts:
        model = model_from_checkpoint(load_checkpoint(path, map_location="cpu"), "cpu")
        model.action_space = splits.action_space
        cfg = EvalConfig(samples=args.samples, max_pairs=0)
        report = evaluate_prior(model, splits.val, window, cfg, "cpu", splits.train,
                                footprint_radius=radius)  # fmt: skip
        print(json.dumps({"ckpt": path, **{k: round(float(report[k]), 4) for k in KEYS}}))


if __name__ == "__main__":
    main()
