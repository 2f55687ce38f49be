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
* what bounds batched / loop, measured: each native row's time split into the C passes (the
  kernel: the seconds inside its calls, clocked in the same runs) and the rest (the solve,
  the premise step, the gathers, Python), for the batched bank and for the loop, and from
  those the ratio with the kernel free, with the kernel at the pair sums' floor (27 x 14 per
  sample at the matmul rate: every elementwise pass free) and what the 8x goal needs of the
  rest and of the kernel (:func:`measured_bound`; the matmul rate there is the faster of the
  start's and the end's);
* CPU seconds beside wall seconds: the machine may be shared, and a process
  that is descheduled loses wall time, not CPU time.

``--device cuda`` runs the same workload on the GPU (the batched bank, the loop,
float32 and float64, the autograd path; the matmul limit is the GPU's batched
matmul on the same shape; wall times after ``torch.cuda.synchronize``).

``--against DIR`` runs only this: this tree's C passes against another tree's, side by side in one process
(DIR: the folder of that tree's ``native_epoch.c``, e.g. a worktree of main's ``anfis_torch``): both
built with this tree's flags, then batched fits alternating between the two libraries, the same
Python around them, medians and their ratio per dtype and the largest RMSE difference (the
host's speed drifts between minutes: only such side-by-side figures judge a change).

``--busy`` adds the thread check: each configuration in a fresh process, once
alone and once beside a busy process (``while True: pass``): 1 thread, 2
threads and the library's default choice with its wait policy
(``OMP_WAIT_POLICY=PASSIVE``), and 2 threads with OpenMP's spin-waiting
(``OMP_WAIT_POLICY=ACTIVE``).  ``--profile`` prints the
torch.profiler table of one batched fit.

    python benchmarks/bench_train.py [--repeats 3] [--threads 1 2] [--busy] [--profile] [--device cuda]
                                     [--against DIR [--fits 12]]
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


class kernel_clock:
    """Seconds spent inside the native kernel's calls (``anfis_torch.fused._native_call``, pass 1
    and pass 2) while the block runs: ``seconds`` since the last :meth:`reset`."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def reset(self) -> None:
        self.seconds = 0.0

    def __enter__(self):
        import anfis_torch.fused as fused

        self._fused, self._orig = fused, fused._native_call

        def clocked(*args, **kwargs):
            t = time.perf_counter()
            try:
                return self._orig(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t

        fused._native_call = clocked
        return self

    def __exit__(self, *exc):
        self._fused._native_call = self._orig


def timed(fn, repeats, device="cpu", clock: "kernel_clock | None" = None):
    """Best wall and CPU seconds over ``repeats`` calls, the last result (GPU work waited for),
    and the kernel seconds (``clock``) of the call with the best wall time (``nan`` without)."""
    walls, cpus, kernel = [], [], []
    for _ in range(repeats):
        if clock is not None:
            clock.reset()
        _sync(device)
        w, c = time.perf_counter(), time.process_time()
        res = fn()
        _sync(device)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
        kernel.append(clock.seconds if clock is not None else float("nan"))
    best = min(range(repeats), key=walls.__getitem__)
    return walls[best], min(cpus), res, kernel[best]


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


def measured_bound(rows, floors, goal: float = 8.0) -> str:
    """What bounds batched / loop, from the measured split of each native row: ``rows`` of
    ``(dtype, batched s, its kernel s, loop s, its kernel s)``, the kernel being the seconds inside
    the C passes; ``floors``: per dtype, the seconds of the 30 epochs' distinct pair sums at the
    matmul rate (the kernels' arithmetic floor, every elementwise pass free).

    With ``K`` the kernel's seconds and ``O`` the rest (the solve, the premise step, the gathers,
    Python), ``batched = K_b + O_b`` and ``loop = K_l + O_l``; the loop's kernel does the same
    arithmetic, ``K_l = c K_b`` (``c`` measured: the single systems' data stay in the caches).  A
    faster kernel speeds both up, so the ratio ``(c K_b + O_l) / (K_b + O_b)`` is at most
    ``O_l / O_b`` with the kernel free; the goal needs ``O_b <= O_l / goal`` even then, and at
    today's rest ``K_b <= (O_l - goal O_b) / (goal - c)`` (none where that is negative).  The
    batched rest cannot fall below one single fit's, ``O_l / S`` (the same Python, once): with
    ``O_b`` there the ratio is at most ``(c K_b + O_l) / (K_b + O_l / S)`` at today's kernel, and the
    goal needs ``K_b <= (O_l - goal O_l / S) / (goal - c)``, printed beside the floor.
    """
    out = [f"batched / loop on 1 thread, measured (K: the kernel's seconds, inside the C passes; O: the rest, "
           f"the solve, the premise step, the gathers, Python; {EPOCHS} epochs, {S} systems)"]
    for dtype, tb, kb, tl, kl in rows:
        ob, ol = tb - kb, tl - kl
        c = kl / kb
        free = ol / ob
        f = floors[dtype]
        at_floor = (c * f + ol) / (f + ob)
        k_goal = (ol - goal * ob) / (goal - c)
        name = str(dtype).replace("torch.", "")
        need = (f"K_b <= {k_goal:.3f} s at today's O" if k_goal > 0 else
                f"no kernel speed at today's O (O_b would have to fall to {ol / goal:.3f} s even with K free)")
        o1 = ol / S  # one single fit's rest: the least the batched bank's can be
        k_goal1 = (ol - goal * o1) / (goal - c)
        out.append(f"  {name:<8}batched {tb:.3f} s = K {kb:.3f} + O {ob:.3f} ({ob / EPOCHS * 1e3:.2f} ms an epoch); "
                   f"loop {tl:.3f} s = K {kl:.3f} (c {c:.2f}) + O {ol:.3f} ({ol / (S * EPOCHS) * 1e3:.2f} ms a fit "
                   f"and epoch): ratio {tl / tb:.1f}x now, at most {free:.1f}x with K free, {at_floor:.1f}x with K "
                   f"at the pair sums' floor ({f:.3f} s); {goal:g}x needs {need}")
        out.append(f"  {'':<8}with O_b cut to one single fit's ({o1:.3f} s): at most {(c * kb + ol) / (kb + o1):.1f}x "
                   f"at today's K; {goal:g}x then needs K_b <= {k_goal1:.3f} s, {k_goal1 / f:.2f}x the pair sums' "
                   f"floor (every elementwise pass free)")
    return "\n".join(out)


def native_build_times() -> str:
    """Seconds to build the native library into an empty cache, then to load it from there,
    each in a fresh process (what the first and every later process pay)."""
    import tempfile

    code = ("import time, anfis_torch.native as n; t = time.perf_counter(); lib = n.load(); "
            "print('none' if lib is None else f'{time.perf_counter() - t:.3f} {lib.built}', "
            "n.unavailable_reason())")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, ANFIS_CACHE=cache, ANFIS_NATIVE="1")
        out = []
        for _ in range(2):
            res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
            out.append(res.stdout.split())
    if out[0][0] == "none":
        return "native kernel unavailable: " + " ".join(out[0][1:])
    (t1, b1), (t2, b2) = out[0][:2], out[1][:2]
    return (f"native library: first build {float(t1):.2f} s (built={b1}), cached load "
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


def _build_kernel(folder: str, out: str):
    """The native library built from ``folder/native_epoch.c`` with this tree's flags (older trees'
    libmvec build where their source asks for it) into the file ``out``, its passes bound without
    the interface check (:func:`anfis_torch.native.bind_passes`)."""
    import ctypes
    from pathlib import Path

    from anfis_torch import native

    src = Path(folder) / "native_epoch.c"
    if not src.is_file():
        sys.exit(f"--against: expected {src} (the folder of a tree's native_epoch.c), got no such file")
    cc = native.compiler()
    if cc is None:
        sys.exit("--against: expected a C compiler, got none")
    old_mvec = "ANFIS_MVEC" in src.read_text()
    cmd = [cc, *native.FLAGS, *(["-DANFIS_MVEC", "-fopenmp-simd"] if old_mvec else []), str(src), "-o", out,
           *(["-lmvec", "-lm"] if old_mvec else native.LIBS)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        sys.exit(f"--against: building {src} failed: {res.stderr.strip()[-500:]}")
    return native.NativeLibrary(native.bind_passes(ctypes.CDLL(out)), Path(out), 0.0, True)


def against(folder: str, fits: int) -> None:
    """This tree's C passes against ``folder``'s, side by side in one process (one thread)."""
    import statistics
    import tempfile
    from pathlib import Path

    from anfis_torch import native

    here = Path(native.__file__).resolve().parent
    with tempfile.TemporaryDirectory() as tmp:
        libs = {"this tree": _build_kernel(str(here), os.path.join(tmp, "this.so")),
                "against": _build_kernel(folder, os.path.join(tmp, "against.so"))}
        current = [None]
        saved = native.load
        native.load = lambda: current[0]  # what FusedEpoch asks for
        try:
            print(f"\nside by side in one process, 1 thread, {fits} batched fits each, alternating: this tree's "
                  f"C passes against {folder}'s (the same Python around both)")
            for dtype in (torch.float32, torch.float64):
                x, y = workload(dtype)
                times = {k: [] for k in libs}
                rmse = {}
                for name, lib in libs.items():  # warm-up, and the fits' errors
                    current[0] = lib
                    rmse[name] = batched(x, y, dtype, 1).train_rmse
                for i in range(fits):
                    order = list(libs) if i % 2 == 0 else list(libs)[::-1]
                    for name in order:
                        current[0] = libs[name]
                        t = time.perf_counter()
                        batched(x, y, dtype, 1)
                        times[name].append(time.perf_counter() - t)
                med = {k: statistics.median(v) for k, v in times.items()}
                diff = float((rmse["this tree"].double() - rmse["against"].double()).abs().max())
                print(f"  {str(dtype).replace('torch.', ''):<8} this tree {med['this tree']:.3f} s, against "
                      f"{med['against']:.3f} s (medians; min {min(times['this tree']):.3f} / "
                      f"{min(times['against']):.3f}): {med['this tree'] / med['against']:.2f}x; max |dRMSE| {diff:.2e}",
                      flush=True)
        finally:
            native.load = saved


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
    ap.add_argument("--against", metavar="DIR", help="only this: this tree's C passes against DIR's native_epoch.c, "
                    "side by side in one process")
    ap.add_argument("--fits", type=int, default=12, help="batched fits per library for --against")
    ap.add_argument("--child-fit", nargs=3, metavar=("THREADS", "DTYPE", "CALLS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_fit:
        child_fit(args.child_fit[0], args.child_fit[1], int(args.child_fit[2]))
        return

    if args.against:
        against(args.against, args.fits)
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
            with kernel_switch(on), kernel_clock() as clock:
                batched(x, y, dtype, threads)  # warm-up
                tb, cb, hb, kb = timed(lambda: batched(x, y, dtype, threads), args.repeats, dev, clock)
                tl, cl, hl, kl = timed(lambda: looped(x, y, dtype, threads), args.repeats, dev, clock)
            rmse[dtype, on] = hb.train_rmse
            loop_rmse = torch.stack([h.train_rmse[:, 0] for h in hl], 1)
            diff = float((hb.train_rmse - loop_rmse).abs().max())
            name = str(dtype).replace("torch.", "")
            load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            print(f"{threads:<8}{name:<9}{'native' if on else 'torch':<8}{tb:>10.3f}{cb:>8.3f}{tb / limit:>8.1f}x"
                  f"{tl:>8.3f}{cl:>9.3f}{tl / tb:>7.1f}x{diff:>13.2e}{load:>6.1f}", flush=True)
            rows.append((threads, dtype, on, tb, kb, tl, kl))
    if torch.device(dev).type == "cpu":
        one = [r[1:2] + r[3:] for r in rows if r[0] == 1 and r[2]]  # one thread's native rows
        if one:
            # the machine's speed drifts by up to 1.5x over minutes here: the bound takes the faster of
            # the rates measured before and after the rows (a bound, not a typical figure)
            rate32 = max(rate, matmul_rate())
            rate64 = max(rate64_start, matmul_rate(dtype=torch.float64))
            print(f"matmul rate for the bound, 1 thread: float32 {rate32:.0f} GFLOP/s (the faster of the start and "
                  f"now), float64 {rate64:.0f} GFLOP/s")
            print(measured_bound(one, {torch.float32: pair_gflop / rate32, torch.float64: pair_gflop / rate64}))
        else:
            print("batched / loop: no split measured (it clocks the native kernel's calls; the native kernel did "
                  "not load, or no one-thread row ran)")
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
        ta, ca, ha, _ = timed(lambda: batched(x, y, dtype, 1, kernel=False), args.repeats, dev)
        tk, ck, hk, _ = timed(lambda: batched(x, y, dtype, 1), args.repeats, dev)
        diff = float((ha.train_rmse - hk.train_rmse).abs().max())
        print(f"  {str(dtype).replace('torch.', ''):<8} autograd {ta:.3f} s (cpu {ca:.3f}), default kernel {tk:.3f} s "
              f"(cpu {ck:.3f}): {ta / tk:.1f}x faster; max |dRMSE| {diff:.2e}", flush=True)

    if args.profile:
        profile_table(dev)
    if args.busy:
        busy_check(args.busy_calls, args.busy_timeout)


if __name__ == "__main__":
    main()
