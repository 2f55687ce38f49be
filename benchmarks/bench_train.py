"""The paper's training workload, batched against a loop of single systems.

21 ANFIS systems (9 PP + 12 IK), 3 inputs, 2 gbell MFs (8 rules), 6750 samples,
30 hybrid epochs, trained (a) as one batched bank and (b) as 21 single systems
in a Python loop, in the same run.  Prints both times and the ratio for float32
and float64, with one torch thread and with all cores (``--threads``).

    python benchmarks/bench_train.py [--repeats 3] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from anfis_torch import ANFIS
from anfis_torch.hybrid import fit_hybrid

S, D, M, N, EPOCHS = 21, 3, 2, 6750, 30


def workload(dtype: torch.dtype):
    """Smooth nonlinear targets of fingertip-like inputs: ``x (N, S, D)``, ``y (N, S)``."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(N, S, D, generator=g, dtype=torch.float64) * 0.06 + 0.05
    w = torch.randn(S, D, generator=g, dtype=torch.float64) * 40
    y = torch.sin((x * w).sum(-1)) + 0.01 * torch.randn(N, S, generator=g, dtype=torch.float64)
    return x.to(dtype), y.to(dtype)


def batched(x, y, dtype):
    model = ANFIS(S, D, M, dtype=dtype)
    return fit_hybrid(model, x, y, epochs=EPOCHS, progress=False)


def looped(x, y, dtype):
    out = []
    for s in range(S):
        model = ANFIS(1, D, M, dtype=dtype)
        out.append(fit_hybrid(model, x[:, s], y[:, s:s + 1], epochs=EPOCHS, progress=False))
    return out


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        res = fn()
        times.append(time.perf_counter() - t)
    return min(times), res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, os.cpu_count() or 1])
    args = ap.parse_args()
    print(f"workload: S={S} systems, D={D} inputs, M={M} gbell MFs (R={M ** D} rules), "
          f"N={N} samples, {EPOCHS} hybrid epochs, torch {torch.__version__}")
    print(f"{'threads':<8}{'dtype':<9}{'batched s':>11}{'loop s':>9}{'ratio':>8}{'max |dRMSE|':>13}")
    for threads, dtype in [(t, d) for t in dict.fromkeys(args.threads) for d in (torch.float32, torch.float64)]:
        torch.set_num_threads(threads)
        x, y = workload(dtype)
        batched(x, y, dtype)  # warm-up
        tb, hb = best_of(lambda: batched(x, y, dtype), args.repeats)
        tl, hl = best_of(lambda: looped(x, y, dtype), args.repeats)
        loop_rmse = torch.stack([h.train_rmse[:, 0] for h in hl], 1)
        diff = float((hb.train_rmse - loop_rmse).abs().max())
        print(f"{threads:<8}{str(dtype).replace('torch.', ''):<9}{tb:>11.3f}{tl:>9.3f}{tl / tb:>7.1f}x{diff:>13.2e}")


if __name__ == "__main__":
    main()
