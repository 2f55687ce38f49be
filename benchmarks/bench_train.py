"""The paper's training workload: batched against a loop of single systems, and against the CPU's limit.

21 ANFIS systems (9 PP + 12 IK), 3 inputs, 2 gbell MFs (8 rules), 6750 samples,
30 hybrid epochs, trained (a) as one batched bank and (b) as 21 single systems
in a Python loop, in the same run, for float32 and float64, with one torch
thread and with all cores.  Printed beside them:

* the matmul limit: this CPU's batched float32 matmul rate, measured here on the
  Gram product's own shape (``(S, B, R*P)^T (S, B, R*P)``, one thread), and the
  time the 30 epochs' Gram sums ``2 N S (R P)^2`` would take at that rate (the
  one part of an epoch no method skips; the rest is elementwise work);
* the native kernel (C, :mod:`anfis_torch.native`) beside the torch kernel
  (``ANFIS_NATIVE=0``), each row its own batched fit and loop, and the time to
  build the native library (a fresh cache, in a fresh process) against loading
  it from the cache (another fresh process);
* the autograd path (``kernel=False``, the code before the training kernel) at
  one thread, for the before/after ratio;
* what bounds batched / loop: each one-thread row split into the kernel's work per system
  and epoch and the per-fit, per-epoch overhead, and the ratio with the kernel at the matmul
  limit, for the full Gram product and for the distinct pair sums the kernels form instead
  (27 x 14 per sample: every elementwise pass free), and the kernel time the 8x goal needs
  (:func:`ratio_bound`; the matmul rate there is the faster of the start's and the end's);
* CPU seconds beside wall seconds: the machine may be shared, and a process
  that is descheduled loses wall time, not CPU time.

``--device cuda`` runs the same workload on the GPU (the batched bank, the loop,
float32 and float64, the autograd path; the matmul limit is the GPU's batched
matmul on the same shape; wall times after ``torch.cuda.synchronize``).

``--busy`` adds the thread check: each configuration in a fresh process, once
alone and once beside a busy process (``while True: pass``): 1 thread, 2
threads and the library's default choice with its wait policy
(``OMP_WAIT_POLICY=PASSIVE``), and 2 threads with OpenMP's spin-waiting
(``OMP_WAIT_POLICY=ACTIVE``).  ``--profile`` prints the
torch.profiler table of one batched fit.

    python benchmarks/bench_train.py [--repeats 3] [--threads 1 2] [--busy] [--profile] [--device cuda]
"""

from __future__ import annotations

import anfis_torch  # noqa: F401  (first: sets the OpenMP wait policy before torch loads)

import argparse
import json
import os
import subprocess
import sys
import time

import torch

from anfis_torch import ANFIS
from anfis_torch.hybrid import fit_hybrid

S, D, M, N, EPOCHS = 21, 3, 2, 6750, 30
K = M ** D * (D + 1)  # consequent parameters per system, R * P
U = (M * (M + 1) // 2) ** D  # distinct strength pairs wbar_r wbar_r' (27)
NP = (D + 1) * (D + 2) // 2 + D + 1  # distinct regressor pairs x'_p x'_q, then x'_p y (14)


def workload(dtype: torch.dtype, device: str = "cpu"):
    """Smooth nonlinear targets of fingertip-like inputs: ``x (N, S, D)``, ``y (N, S)``."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(N, S, D, generator=g, dtype=torch.float64) * 0.06 + 0.05
    w = torch.randn(S, D, generator=g, dtype=torch.float64) * 40
    y = torch.sin((x * w).sum(-1)) + 0.01 * torch.randn(N, S, generator=g, dtype=torch.float64)
    return x.to(device, dtype), y.to(device, dtype)


def batched(x, y, dtype, threads, kernel=None):
    model = ANFIS(S, D, M, dtype=dtype).to(x.device)
    return fit_hybrid(model, x, y, epochs=EPOCHS, progress=False, threads=threads, kernel=kernel)


def looped(x, y, dtype, threads):
    out = []
    for s in range(S):
        model = ANFIS(1, D, M, dtype=dtype).to(x.device)
        out.append(fit_hybrid(model, x[:, s], y[:, s:s + 1], epochs=EPOCHS, progress=False, threads=threads))
    return out


def _sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, repeats, device="cpu"):
    """Best wall and CPU seconds over ``repeats`` calls, and the last result (GPU work waited for)."""
    walls, cpus = [], []
    for _ in range(repeats):
        _sync(device)
        w, c = time.perf_counter(), time.process_time()
        res = fn()
        _sync(device)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus), res


def matmul_rate(repeats: int = 7, dtype: torch.dtype = torch.float32, device: str = "cpu", b: int = 1024) -> float:
    """GFLOP/s of batched ``dtype`` matmul on the Gram product's shape ``(S, b, K)^T (S, b, K)``:
    one thread on the CPU, the whole GPU on ``cuda``."""
    a = torch.rand(S, b, K, dtype=dtype, device=device)
    out = torch.empty(S, K, K, dtype=dtype, device=device)
    flops = 2 * S * b * K * K
    threads = torch.get_num_threads()
    with torch.inference_mode():
        torch.set_num_threads(1)
        try:
            torch.bmm(a.transpose(1, 2), a, out=out)
            best = float("inf")
            for _ in range(repeats):
                _sync(device)
                t = time.perf_counter()
                for _ in range(20):
                    torch.bmm(a.transpose(1, 2), a, out=out)
                _sync(device)
                best = min(best, (time.perf_counter() - t) / 20)
        finally:
            torch.set_num_threads(threads)
    return flops / best / 1e9


def ratio_bound(rows, limits, floors, goal: float = 8.0) -> str:
    """What bounds batched / loop: each row's time split into the kernel's work per system and epoch
    ``k`` and the per-fit, per-epoch overhead ``o`` (the solve, the premise step, Python: paid once
    per epoch by the batched bank, once per system and epoch by the loop, taken as equal), the
    ratio the row could reach with ``k`` at the matmul limit of its dtype (the full Gram product,
    ``limits``), and with ``k`` at the kernels' own floor (``floors``: the distinct pair sums they
    form instead, ``2 N U (P (P + 1) / 2 + P)`` per system and epoch at the same matmul rate, every
    elementwise pass free), and the ``k`` the ``goal`` ratio needs at this ``o``.

    ``loop = S E (k + o)`` and ``batched = S E k + E o`` give ``o = (loop - batched) / (E (S - 1))``
    and ``k = batched / (S E) - o / S``; with ``k_lim = limit / (S E)`` the ratio is at most
    ``(k_lim + o) / (k_lim + o / S)``: a faster kernel speeds the loop's systems up too.  The goal
    needs ``k <= o (S - goal) / (S (goal - 1))``.
    """
    out = ["batched / loop on 1 thread, what bounds it (k: kernel per system and epoch, o: overhead per fit and "
           "epoch; at most: the ratio with k at the one-thread matmul limit of the dtype, for the full Gram product "
           "and for the pair sums the kernels form)"]
    def best(k_min: float, o: float) -> float:  # the ratio with the kernel at k_min
        return (k_min + o) / (k_min + o / S)

    for _, dtype, on, tb, tl in rows:
        o = (tl - tb) / (EPOCHS * (S - 1))
        k = tb / (S * EPOCHS) - o / S
        k_lim = limits[dtype] / (S * EPOCHS)
        k_floor = floors[dtype] / (S * EPOCHS)
        k_goal = o * (S - goal) / (S * (goal - 1))
        name = str(dtype).replace("torch.", "")
        out.append(f"  {name:<8}{'native' if on else 'torch':<7} "
                   f"k {k * 1e3:.3f} ms, o {o * 1e3:.3f} ms, k at the limit {k_lim * 1e3:.3f} ms: "
                   f"ratio {tl / tb:.1f}x now, at most {best(k_lim, o):.1f}x; "
                   f"k at the pair sums' floor {k_floor * 1e3:.3f} ms: at most "
                   f"{best(k_floor, o):.1f}x; {goal:g}x needs k <= {k_goal * 1e3:.3f} ms")
    return "\n".join(out)


def native_build_times() -> str:
    """Seconds to build the native library into an empty cache, then to load it from there,
    each in a fresh process (what the first and every later process pay)."""
    import tempfile

    code = ("import time, anfis_torch.native as n; t = time.perf_counter(); lib = n.load(); "
            "print('none' if lib is None else f'{time.perf_counter() - t:.3f} {lib.built} {lib.variant}', "
            "n.unavailable_reason())")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, ANFIS_CACHE=cache, ANFIS_NATIVE="1")
        out = []
        for _ in range(2):
            res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
            out.append(res.stdout.split())
    if out[0][0] == "none":
        return "native kernel unavailable: " + " ".join(out[0][1:])
    (t1, b1, var), (t2, b2, _) = out[0][:3], out[1][:3]
    return (f"native library ({var}): first build {float(t1):.2f} s (built={b1}), cached load "
            f"{float(t2) * 1e3:.1f} ms (built={b2}), each in a fresh process (load() alone, after the imports)")


class kernel_switch:
    """``ANFIS_NATIVE`` set for the block: ``True`` the native kernel (where it loads), ``False`` the
    torch kernel."""

    def __init__(self, on: bool) -> None:
        self.on = on

    def __enter__(self):
        self.old = os.environ.get("ANFIS_NATIVE")
        os.environ["ANFIS_NATIVE"] = "1" if self.on else "0"

    def __exit__(self, *exc):
        if self.old is None:
            os.environ.pop("ANFIS_NATIVE", None)
        else:
            os.environ["ANFIS_NATIVE"] = self.old


def child_fit(threads: str, dtype: str, calls: int) -> None:
    """One fresh process: ``calls`` batched fits (``threads`` a number or ``default``, the
    library's choice); prints their wall seconds and the threads used as JSON."""
    from anfis_torch.threads import training_threads

    dt = getattr(torch, dtype)
    x, y = workload(dt)
    n = None if threads == "default" else int(threads)
    out = []
    for _ in range(calls):
        used = training_threads(n)
        t = time.perf_counter()
        batched(x, y, dt, used)
        out.append((time.perf_counter() - t, used))
    print(json.dumps(out))


def busy_check(calls: int, timeout: float) -> None:
    """1 against 2 threads in fresh processes, alone and beside a busy process."""
    print(f"\nthread check: float32 batched fit, each row a fresh process ({calls} calls: seconds, threads used)")
    print(f"{'neighbour':<11}{'wait policy':<13}{'threads':<9}{'load':>5}  calls")
    for neighbour in (False, True):
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if neighbour else None
        try:
            time.sleep(0.5)
            for policy, threads in (("PASSIVE", "1"), ("PASSIVE", "2"), ("PASSIVE", "default"), ("ACTIVE", "2")):
                env = dict(os.environ, OMP_WAIT_POLICY=policy)
                cmd = [sys.executable, __file__, "--child-fit", threads, "float32", str(calls)]
                load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
                try:
                    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, check=True)
                    walls = "  ".join(f"{t:.2f} s ({n})" for t, n in json.loads(res.stdout.strip().splitlines()[-1]))
                except subprocess.TimeoutExpired:
                    walls = f"> {timeout:.0f} s in all (killed)"
                print(f"{'busy' if neighbour else 'none':<11}{policy:<13}{threads:<9}{load:>5.1f}  {walls}", flush=True)
        finally:
            if busy is not None:
                busy.kill()
                busy.wait()


def profile_table(device: str = "cpu") -> None:
    from torch.profiler import ProfilerActivity, profile

    x, y = workload(torch.float32, device)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if torch.device(device).type == "cuda" else [])
    for kernel, name in ((False, "autograd (before)"), (None, "training kernel (after)")):
        batched(x, y, torch.float32, 1, kernel=kernel)
        with profile(activities=activities) as prof:
            batched(x, y, torch.float32, 1, kernel=kernel)
        print(f"\nprofile of one batched float32 fit, 1 thread, {name} (profiler overhead included):")
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12, max_name_column_width=28))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, os.cpu_count() or 1])
    ap.add_argument("--busy", action="store_true", help="also the 1-vs-2-thread check beside a busy process")
    ap.add_argument("--busy-calls", type=int, default=2)
    ap.add_argument("--busy-timeout", type=float, default=120.0)
    ap.add_argument("--profile", action="store_true", help="also print a profile of one batched fit")
    ap.add_argument("--device", default="cpu", help="cpu or cuda (the batched workload on a GPU)")
    ap.add_argument("--child-fit", nargs=3, metavar=("THREADS", "DTYPE", "CALLS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_fit:
        child_fit(args.child_fit[0], args.child_fit[1], int(args.child_fit[2]))
        return

    dev = args.device
    if torch.device(dev).type == "cuda":
        if not torch.cuda.is_available():
            sys.exit(f"--device {dev}: expected a CUDA GPU, got none (torch {torch.__version__}, "
                     f"torch.cuda.is_available() is False)")
        args.threads = [1]  # host threads do not drive the GPU's kernels
        if args.busy:
            sys.exit("--busy measures CPU threads: run it without --device cuda")
    gflop = 2 * N * S * K * K * EPOCHS / 1e9
    pair_gflop = 2 * N * S * U * NP * EPOCHS / 1e9  # what the kernels form: the distinct pair sums
    rate = matmul_rate(device=dev)
    rate64_start = matmul_rate(dtype=torch.float64) if torch.device(dev).type == "cpu" else float("nan")
    limit = gflop / rate
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"workload: S={S} systems, D={D} inputs, M={M} gbell MFs (R={M ** D} rules), N={N} samples, "
          f"{EPOCHS} hybrid epochs, torch {torch.__version__}")
    print(f"machine: {os.cpu_count()} CPUs, load average {load:.1f} when started "
          f"(OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')})"
          + (f"; device {torch.cuda.get_device_name(dev)}" if torch.device(dev).type == "cuda" else ""))
    where = "on 1 thread" if torch.device(dev).type == "cpu" else f"on {dev}"
    print(f"matmul limit: batched float32 matmul {rate:.0f} GFLOP/s {where}; the {EPOCHS} epochs' Gram "
          f"sums (2 N S (RP)^2 = {gflop:.1f} GFLOP) take {limit:.3f} s at that rate; the distinct pair sums the "
          f"kernels form instead (2 N S U (P(P+1)/2 + P), U={U}, {NP} columns: {pair_gflop:.1f} GFLOP) "
          f"{pair_gflop / rate:.3f} s")
    if torch.device(dev).type == "cpu":
        print(native_build_times())
        from anfis_torch import native

        kernels = [True, False] if native.load() is not None else [False]
    else:
        kernels = [False]
    print(f"{'threads':<8}{'dtype':<9}{'kernel':<8}{'batched s':>10}{'cpu s':>8}{'x limit':>9}{'loop s':>8}"
          f"{'loop cpu':>9}{'ratio':>8}{'max |dRMSE|':>13}{'load':>6}")
    rmse = {}
    rows = []
    for threads, dtype in [(t, d) for t in dict.fromkeys(args.threads) for d in (torch.float32, torch.float64)]:
        x, y = workload(dtype, dev)
        for on in kernels:
            with kernel_switch(on):
                batched(x, y, dtype, threads)  # warm-up
                tb, cb, hb = timed(lambda: batched(x, y, dtype, threads), args.repeats, dev)
                tl, cl, hl = timed(lambda: looped(x, y, dtype, threads), args.repeats, dev)
            rmse[dtype, on] = hb.train_rmse
            loop_rmse = torch.stack([h.train_rmse[:, 0] for h in hl], 1)
            diff = float((hb.train_rmse - loop_rmse).abs().max())
            name = str(dtype).replace("torch.", "")
            load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            print(f"{threads:<8}{name:<9}{'native' if on else 'torch':<8}{tb:>10.3f}{cb:>8.3f}{tb / limit:>8.1f}x"
                  f"{tl:>8.3f}{cl:>9.3f}{tl / tb:>7.1f}x{diff:>13.2e}{load:>6.1f}", flush=True)
            rows.append((threads, dtype, on, tb, tl))
    if torch.device(dev).type == "cpu":
        one = [r for r in rows if r[0] == 1]  # the limits are one thread's
        if one:
            # the machine's speed drifts by up to 1.5x over minutes here: the bound takes the faster of
            # the rates measured before and after the rows (a bound, not a typical figure)
            rate32 = max(rate, matmul_rate())
            rate64 = max(rate64_start, matmul_rate(dtype=torch.float64))
            print(f"matmul rate for the bound, 1 thread: float32 {rate32:.0f} GFLOP/s (the faster of the start and "
                  f"now), float64 {rate64:.0f} GFLOP/s")
            print(ratio_bound(one, {torch.float32: gflop / rate32, torch.float64: gflop / rate64},
                              {torch.float32: pair_gflop / rate32, torch.float64: pair_gflop / rate64}))
    on = kernels[0]
    drift = float((rmse[torch.float32, on].double() - rmse[torch.float64, on]).abs().max())
    print(f"float32 against float64 training RMSE ({'native' if on else 'torch'} kernel), all epochs and systems: "
          f"max |d| = {drift:.2e} (RMSE about {float(rmse[torch.float64, on][-1].mean()):.3f})")
    if len(kernels) == 2:
        for dtype in (torch.float32, torch.float64):
            d = float((rmse[dtype, True].double() - rmse[dtype, False].double()).abs().max())
            print(f"native against torch kernel, {str(dtype).replace('torch.', '')} training RMSE: max |d| = {d:.2e}")

    print(f"\nbefore the training kernel (autograd, kernel=False), batched, {where}:")
    for dtype in (torch.float32, torch.float64):
        x, y = workload(dtype, dev)
        ta, ca, ha = timed(lambda: batched(x, y, dtype, 1, kernel=False), args.repeats, dev)
        tk, ck, hk = timed(lambda: batched(x, y, dtype, 1), args.repeats, dev)
        diff = float((ha.train_rmse - hk.train_rmse).abs().max())
        print(f"  {str(dtype).replace('torch.', ''):<8} autograd {ta:.3f} s (cpu {ca:.3f}), default kernel {tk:.3f} s "
              f"(cpu {ck:.3f}): {ta / tk:.1f}x faster; max |dRMSE| {diff:.2e}", flush=True)

    if args.profile:
        profile_table(dev)
    if args.busy:
        busy_check(args.busy_calls, args.busy_timeout)


if __name__ == "__main__":
    main()
