"""One descent step's field gradients, eager against ``torch.compile`` (issue 18).

Times ``model.time_and_grad`` (T and its gradient at both ends of every query) for the
`paper-pcplanner` network (grid encoding, 64 x 2) at several batch sizes, eager autograd and
compiled (``planning.compile``), on one torch thread, and prints the compile's first-call
time and the largest difference between the two (they agree to float32 rounding). An
untrained network of the recipe's shape: the cost does not depend on the weights.

    .venv/bin/python benchmarks/neural_step.py --batches 300,2000,8000
"""

from __future__ import annotations

import argparse
import time

import torch

from autopath_data.solvers.neural.config import NetworkConfig
from autopath_data.solvers.neural.model import TimeFieldNet, time_and_grad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="300,2000,8000", help="queries per step")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    net = TimeFieldNet(NetworkConfig(encoding="grid", width=64, layers=2), 0)
    net.requires_grad_(False)  # as a TrainedField holds it
    gen = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    time_and_grad(net, torch.rand(64, 2, generator=gen), torch.rand(64, 2, generator=gen), True)
    print(f"first compiled call (compiles): {time.perf_counter() - t0:.1f} s")
    print("| queries | eager ms | compiled ms | speed-up | max |grad| difference |")
    print("|---|---|---|---|---|")
    for n in (int(b) for b in args.batches.split(",")):
        us, ug = torch.rand(n, 2, generator=gen), torch.rand(n, 2, generator=gen)
        ms = {}
        for compiled in (False, True):
            time_and_grad(net, us, ug, compiled)
            t = time.perf_counter()
            for _ in range(args.repeats):
                out = time_and_grad(net, us, ug, compiled)
            ms[compiled] = (time.perf_counter() - t) / args.repeats * 1000
            if compiled:
                ref = time_and_grad(net, us, ug, False)
                diff = max(
                    float((a - b).abs().max()) for a, b in zip(out[1:], ref[1:], strict=True)
                )
        print(
            f"| {n} | {ms[False]:.2f} | {ms[True]:.2f} | {ms[False] / ms[True]:.2f}x | {diff:.1e} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
