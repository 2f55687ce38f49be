"""Large data: the paper's bank (21 systems, 3 inputs, 2 gbell MFs) on 1e4 to 1e7 streamed samples.

Every row is a fresh set of processes (:func:`anfis_torch.distributed.run_local`: 1, or
2 over gloo on the loopback), each streaming its share of the chunks through
:func:`anfis_torch.hybrid.fit_hybrid` (a chunk source: each epoch reads it twice, Gram
sums then gradient; one chunk in memory at a time).  The chunks are made as they are
read, from a generator seeded by the chunk's number, so every process count fits the
same samples and nothing of the data set's size is ever in memory.  Printed per row:

* samples per second per epoch (``N`` over the median epoch's wall time, the slowest rank's),
  and CPU microseconds per sample and epoch (the fit's process CPU time over the samples a
  rank streamed): on a shared machine wall time also counts the time the processes waited
  for a core, CPU time does not;
* peak memory per process: resident set size before the fit (torch, the model) and the
  peak during it, sampled every 5 ms by a thread, and the growth between them;
* the per-epoch FLOPs of the kernel's matrix products (pass 1: distinct strength pairs
  times regressor pairs, ``2 N S U (P(P+1)/2 + P)``; pass 2: rule outputs ``2 N S R P`` and
  gradient ``2 N S D M K``; the elementwise work, grades, strengths and their
  gradients, is not counted) and, for scale, the design-matrix Gram product ``2 N S (RP)^2``
  that a plain implementation forms; and what fraction of this CPU's measured
  batched matmul rate (one thread, the Gram product's shape, the fit's dtype) the fit
  reaches in each count.

The issue's goals are checked at the end: peak memory flat within 20 % from 1e6 to 1e7
samples, and samples per second at 1e7 within 2x of those at 1e5.  The 1e7 rows take
several minutes each on a 2-core machine; ``--sizes`` picks others.

    python benchmarks/bench_scale.py [--sizes 1e4 1e5 1e6 1e7] [--procs 1 2] [--chunk 16384]
                                     [--dtype float64] [--json results.json]
"""

from __future__ import annotations

import anfis_torch  # noqa: F401  (first: sets the OpenMP wait policy before torch loads)

import argparse
import math
import os
import resource
import sys
import threading
import time
from pathlib import Path

import torch

from anfis_torch import ANFIS
from anfis_torch.distributed import rank_and_world, run_local
from anfis_torch.hybrid import fit_hybrid
from anfis_torch.rules import symmetric_pairs

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_train import matmul_rate  # noqa: E402  (one matmul measurement for both benchmarks)

S, D, M = 21, 3, 2
SEED = 0
PAGE = os.sysconf("SC_PAGE_SIZE")


class SyntheticChunks:
    """Chunks ``rank, rank + W, ...`` of an ``n``-sample data set made on the fly: chunk ``c`` is
    ``x (B, S, D)`` uniform in ``[-1, 1]`` from a generator seeded by ``c``, ``y (B, S)`` a smooth
    function of it.  Re-iterable; the same samples whatever ``W``."""

    def __init__(self, n: int, chunk: int, dtype: torch.dtype, rank: int = 0, world: int = 1) -> None:
        self.n, self.chunk, self.dtype, self.rank, self.world = n, chunk, dtype, rank, world
        g = torch.Generator().manual_seed(SEED)
        self.w = torch.randn(S, D, generator=g, dtype=torch.float64) * 2  # (S, D)

    def __iter__(self):
        g = torch.Generator()
        for c in range(self.rank, -(-self.n // self.chunk), self.world):
            b = min(self.chunk, self.n - c * self.chunk)
            g.manual_seed(SEED * 1_000_003 + c)
            x = torch.rand(b, S, D, generator=g, dtype=torch.float64).mul_(2).sub_(1)
            y = torch.sin((x * self.w).sum(-1)) + 0.3 * x[..., 0] ** 2  # (B, S)
            yield x.to(self.dtype), y.to(self.dtype)


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


class _PeakRss:
    """The largest resident set size seen by a thread that samples it every ``period`` seconds."""

    def __init__(self, period: float = 0.005) -> None:
        self.period, self.peak, self._stop = period, _rss(), threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, _rss())
            self._stop.wait(self.period)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _rss())


def model_of(dtype: torch.dtype) -> ANFIS:
    """The bank, initialised like genfis from the inputs' known range ``[-1, 1]``."""
    model = ANFIS(S, D, M, mf="gbell", dtype=dtype)
    ones = torch.ones(S, D, dtype=dtype)
    model.init_from_data(torch.stack([-ones, ones]))  # (2, S, D): the range is all genfis uses
    return model


def fit_share(n: int, chunk: int, epochs: int, dtype_name: str) -> dict:
    """One rank's fit of its share (in a fresh process of :func:`run_local`)."""
    rank, world = rank_and_world()
    dtype = getattr(torch, dtype_name)
    model = model_of(dtype)
    source = SyntheticChunks(n, chunk, dtype, rank, world)
    base = _rss()
    n_local = sum(min(chunk, n - c * chunk) for c in range(rank, -(-n // chunk), world))
    with _PeakRss() as peak:
        cpu = time.process_time()
        hist = fit_hybrid(model, source, epochs=epochs, init=False, progress=False, threads=1, batch_size=chunk)
        cpu = time.process_time() - cpu
    return {"rank": rank, "epoch_seconds": hist.epoch_seconds.tolist(), "rss_before": base, "rss_peak": peak.peak,
            "cpu_us_per_sample": cpu / (n_local * epochs) * 1e6 if n_local else None,  # None: no chunk here
            "maxrss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
            "train_rmse": hist.train_rmse[-1].tolist()}


def kernel_flops_per_sample(model: ANFIS) -> dict:
    """Matrix-product FLOPs per sample and epoch of the streamed kernel, and of a design-matrix Gram."""
    p = model.consequent.n_params
    n_reg = symmetric_pairs(p)[0].numel()
    u, r = model.rules.n_strength_pairs, model.n_rules
    k = model.membership.n_grad_terms
    s, d, m = model.n_systems, model.n_inputs, model.n_mfs
    kernel = s * (2 * u * (n_reg + p) + 2 * r * p + 2 * d * m * k)
    return {"kernel": kernel, "design_gram": 2 * s * (r * p) ** 2}


def epochs_for(n: int, min_samples: float) -> int:
    return max(1, math.ceil(min_samples / n))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=float, nargs="+", default=[1e4, 1e5, 1e6, 1e7])
    ap.add_argument("--procs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--chunk", type=int, default=16384, help="samples per streamed chunk")
    ap.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    ap.add_argument("--min-samples", type=float, default=2e5,
                    help="epochs per row: enough to stream this many samples (at least 1)")
    ap.add_argument("--timeout", type=float, default=7200.0, help="seconds per row")
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args()
    dtype = getattr(torch, args.dtype)
    sizes = [int(n) for n in args.sizes]

    probe = model_of(dtype)
    flops = kernel_flops_per_sample(probe)
    rate = matmul_rate(dtype=dtype, b=min(args.chunk, 4096)) * 1e9  # FLOP/s, one thread
    src = SyntheticChunks(min(sizes[-1], 10 ** 6), args.chunk, dtype)
    t = time.perf_counter()
    n_made = sum(x.shape[0] for x, _ in src)
    gen_us = (time.perf_counter() - t) / n_made * 1e6
    load = os.getloadavg()[0]
    print(f"workload: S={S} systems, D={D} inputs, M={M} gbell MFs (R={M ** D} rules), {args.dtype}, chunks of "
          f"{args.chunk} samples made as they are read (the source alone: {gen_us:.2f} us per sample, read twice "
          f"per epoch); torch {torch.__version__}, 1 thread per process")
    print(f"machine: {os.cpu_count()} CPUs, load average {load:.1f} when started; batched {args.dtype} matmul "
          f"{rate / 1e9:.1f} GFLOP/s on 1 thread (the Gram product's shape)")
    print(f"FLOPs per sample and epoch: kernel matrix products {flops['kernel']} (elementwise work not counted); "
          f"a design-matrix Gram 2 S (RP)^2 = {flops['design_gram']}")
    print(f"{'procs':<6}{'N':>10}{'epochs':>7}{'s/epoch':>9}{'samples/s':>11}{'cpu us':>8}{'GFLOP/ep':>9}{'kernel %':>9}"
          f"{'Gram %':>8}{'RSS before':>11}{'RSS peak':>10}{'growth':>8}{'load':>6}", flush=True)
    rows = []
    for w in args.procs:
        for n in sizes:
            epochs = epochs_for(n, args.min_samples)
            load = os.getloadavg()[0]
            ranks = run_local(fit_share, w, n, args.chunk, epochs, args.dtype, timeout=args.timeout, threads=1)
            per_epoch = [max(r["epoch_seconds"][e] for r in ranks) for e in range(epochs)]  # the slowest rank
            sec = sorted(per_epoch)[len(per_epoch) // 2]
            sps = n / sec
            kernel_pct = 100 * flops["kernel"] * sps / (rate * w)
            gram_pct = 100 * flops["design_gram"] * sps / (rate * w)
            before = max(r["rss_before"] for r in ranks)
            peak = max(r["rss_peak"] for r in ranks)
            growth = max(r["rss_peak"] - r["rss_before"] for r in ranks)
            cpu_us = max(r["cpu_us_per_sample"] for r in ranks if r["cpu_us_per_sample"] is not None)
            row = {"procs": w, "n": n, "epochs": epochs, "epoch_seconds": per_epoch, "samples_per_s": sps,
                   "cpu_us_per_sample": cpu_us,
                   "gflop_per_epoch": flops["kernel"] * n / 1e9, "kernel_pct_of_matmul": kernel_pct,
                   "design_gram_pct_of_matmul": gram_pct, "rss_before": before, "rss_peak": peak,
                   "rss_growth": growth, "load": load, "train_rmse": ranks[0]["train_rmse"]}
            rows.append(row)
            print(f"{w:<6}{n:>10.0e}{epochs:>7}{sec:>9.2f}{sps:>11.0f}{cpu_us:>8.1f}{row['gflop_per_epoch']:>9.2f}"
                  f"{kernel_pct:>8.1f}%"
                  f"{gram_pct:>7.1f}%{before / 2**20:>9.0f}MB{peak / 2**20:>8.0f}MB{growth / 2**20:>6.0f}MB"
                  f"{load:>6.1f}", flush=True)
    by = {(r["procs"], r["n"]): r for r in rows}
    for w in args.procs:
        a, b = by.get((w, 10 ** 6)), by.get((w, 10 ** 7))
        if a and b:
            ratio = b["rss_peak"] / a["rss_peak"]
            print(f"goal, {w} process(es): peak memory 1e7 / 1e6 = {ratio:.3f} (within 20 %: "
                  f"{'yes' if abs(ratio - 1) <= 0.2 else 'NO'}); growth during the fit {a['rss_growth'] / 2**20:.0f} MB"
                  f" -> {b['rss_growth'] / 2**20:.0f} MB")
        a, b = by.get((w, 10 ** 5)), by.get((w, 10 ** 7))
        if a and b:
            ratio = a["samples_per_s"] / b["samples_per_s"]
            cpu_ratio = b["cpu_us_per_sample"] / a["cpu_us_per_sample"]
            print(f"goal, {w} process(es): samples/s at 1e5 / at 1e7 = {ratio:.2f} (within 2x: "
                  f"{'yes' if ratio <= 2 else 'NO'}; load {a['load']:.1f} and {b['load']:.1f}); CPU time per sample "
                  f"at 1e7 / at 1e5 = {cpu_ratio:.2f}")
    if 1 in args.procs and 2 in args.procs:
        for n in sizes:
            a, b = by[(1, n)], by[(2, n)]
            d = max(abs(x - y) for x, y in zip(a["train_rmse"], b["train_rmse"]))
            print(f"N={n:.0e}: 2 processes {b['samples_per_s'] / a['samples_per_s']:.2f}x the samples/s of 1; "
                  f"max |d train RMSE| {d:.1e} (the same samples)")
    if args.json:
        from anfis_torch.io import write_json

        write_json(args.json, {"rows": rows, "flops_per_sample": flops, "matmul_flops_per_s": rate,
                               "source_us_per_sample": gen_us})


if __name__ == "__main__":
    main()
