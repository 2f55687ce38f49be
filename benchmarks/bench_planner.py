"""One planner iteration at batch 1, one thread: ANFIS (eager, TorchScript, torch.export) vs analytical.

The paper (Sheikhsamad et al. 2024, Fig. 13) reports 4.8 ms per ANFIS iteration
and 1.0 ms for the analytical planner.  This script times, in one run:

* the ANFIS planner in eager PyTorch: ``forward`` (PP and IK) and ``plan`` (the
  step, the contact normals and the analytical planner's feasibility checks on
  it, what the deploy loop calls every cycle),
* the same two as the exported TorchScript file (scripted and frozen), for a forward step and a
  backward one (the inverse of the forward bank: three more PP bank calls),
* the same planner as ``planner.pt2`` (``torch.export``), whose one entry point
  is the ``plan`` step (with the range check and the input's normals): the
  exported program as ``torch.export.load(...).module()`` runs it, and (unless
  ``--no-aoti``) compiled into an AOTInductor package (the compile time is printed),
* one analytical-planner iteration (the rolling-contact step: Newton on the
  contacts with warm-started DLS IK of the three fingers, feasibility checks,
  ``AnalyticalPlanner.step``); ratios are taken against it,

with the wall time (median, p90) beside the process CPU time per call and the
machine's load (on a shared machine the wall time is the CPU time plus waiting),
and draws a bar chart like the paper's Figure 13.

    python benchmarks/bench_planner.py [--planner RUN/planner.pt] [--no-aoti] [--out planner_timing.png]

Without ``--planner`` it trains a planner on the default data first (about 30 s).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import torch


class Timing(NamedTuple):
    wall: list  # per-call wall times (us)
    cpu: float  # process CPU time per call (us): the load's share of the wall time shows against it


def timeit(fn, n: int, warmup: int = 200) -> Timing:
    for _ in range(warmup):
        fn()
    out = []
    c0 = time.process_time()
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e6)
    return Timing(out, (time.process_time() - c0) / n * 1e6)


def trained_planner(tmp: Path) -> Path:
    from hydra import compose, initialize_config_dir

    from anfis_torch.training import run

    configs = Path(__file__).resolve().parents[1] / "configs"
    with initialize_config_dir(config_dir=str(configs), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"run_dir={tmp}", "logger=none",
                                                      f"data.cache_dir={configs.parent / 'data_cache'}",
                                                      "trainer.enable_progress_bar=false"])
    run(cfg)
    return tmp / "planner.pt"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--planner", type=Path, default=None, help="a planner.pt (default: train one now)")
    ap.add_argument("--iters", type=int, default=3000)
    ap.add_argument("--no-aoti", action="store_true", help="skip the AOTInductor package (about 40 s to compile)")
    ap.add_argument("--out", type=Path, default=Path("planner_timing.png"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as the deploy loop runs it: subnormals flushed to zero

    from anfis_torch.data.dataset import load_dataset
    from anfis_torch.geometry import grasp_area
    from anfis_torch.hand import AllegroHand
    from anfis_torch.planning import AnalyticalPlanner

    tmp = Path(tempfile.mkdtemp())
    path = args.planner or trained_planner(tmp)
    run_file = torch.jit.load(str(path))
    # an eager copy of the same planner, rebuilt from the run's banks
    from anfis_torch.fis import load_banks_checkpoint
    from anfis_torch.planning import ANFISPlanner
    from anfis_torch.training.datamodule import PP_BANKS
    import json

    run_dir = path.parent
    banks, _ = load_banks_checkpoint(run_dir / "banks.pt")
    report = json.loads((run_dir / "report.json").read_text())
    from anfis_torch.planning import Feasibility

    hand = AllegroHand(dtype=torch.float64)
    analytical = AnalyticalPlanner(hand)
    dtype = run_file.input_lower.dtype
    eager = ANFISPlanner([banks[n] for n in PP_BANKS], banks["ik"], report["model"]["pp_residual"],
                         run_file.input_lower, run_file.input_upper, pp_frame=report["model"]["pp_frame"],
                         normal_bank=banks.get("normal"), feasibility=Feasibility(hand, analytical.settings, dtype=dtype))

    ds = load_dataset(report["dataset"]["path"])
    grasps = ds.initial_grasps(int(ds.seq_object[0]))  # the first start grasp and its object
    p = torch.as_tensor(grasps.p0[:1])  # (1, F, 3)
    q = torch.as_tensor(grasps.q0[:1])  # (1, F, J)
    objects = grasps.objects(slice(0, 1))
    area0 = grasp_area(p)
    axis, sense = int(grasps.axis[0]), 1

    from anfis_torch.planning import pp_key
    from anfis_torch.training.export import export_planner, export_planner_pt2
    from anfis_torch.deploy.planner_file import load_planner

    # the TorchScript file of this code (the run's file may be older), checked against the run's
    scripted = export_planner(eager, tmp / "planner.pt")
    with torch.no_grad():
        a, b = run_file.plan(p, axis, sense), scripted.plan(p, axis, sense)
    print(f"TorchScript file of this code: max |difference| to the run's file {path} "
          f"{max(float((x - y).abs().max()) for x, y in zip(a[:3], b[:3])):.1e}, same reason: {bool(torch.equal(a[3], b[3]))}")

    bank, back = torch.tensor(pp_key(axis, sense)), torch.tensor(pp_key(axis, -sense))
    pt2 = {}
    export_planner_pt2(eager, tmp / "planner.pt2")
    pt2["ANFIS .pt2 program"] = load_planner(tmp / "planner.pt2").module
    if not args.no_aoti:
        t = time.perf_counter()
        export_planner_pt2(eager, tmp / "planner_aoti.pt2", aoti=True)
        print(f"AOTInductor package compiled in {time.perf_counter() - t:.1f} s")
        pt2["ANFIS .pt2 AOTInductor"] = load_planner(tmp / "planner_aoti.pt2").module
    with torch.no_grad():
        want = scripted.plan(p, axis, sense)
        for name, mod in pt2.items():
            got = mod(p, bank)
            diff = max(float((a - b).abs().max()) for a, b in zip(got[:3], want[:3]))
            same = bool(torch.equal(got[3], want[3]))
            print(f"{name}: max |difference| to the TorchScript file's plan {diff:.1e}, same reason: {same}")
        # (name, forward or None, plan): plan is what the deploy loop calls every cycle (the step, its
        # checks and normals); a .pt2 file has one entry point, which is that step (with the range
        # check and the input's normals)
        rows = [
            ("ANFIS eager", timeit(lambda: eager(p, axis, sense), args.iters),
             timeit(lambda: eager.plan(p, axis, sense), args.iters)),
            ("ANFIS TorchScript", timeit(lambda: scripted(p, axis, sense), args.iters),
             timeit(lambda: scripted.plan(p, axis, sense), args.iters)),
            *[(name, None, timeit(lambda mod=mod: mod(p, bank), args.iters)) for name, mod in pt2.items()],
            # a backward step inverts the forward bank (ANFISPlanner backward="inverse"): three more PP calls
            ("TorchScript, backward", timeit(lambda: scripted(p, axis, -sense), args.iters),
             timeit(lambda: scripted.plan(p, axis, -sense), args.iters)),
            *[(f"{name}, backward", None, timeit(lambda mod=mod: mod(p, back), args.iters)) for name, mod in pt2.items()],
        ]
        ana = timeit(lambda: analytical.step(p, q, axis, sense, area0=area0, objects=objects), args.iters // 3)
    load = os.getloadavg()
    print(f"one planner iteration, batch 1, 1 thread, subnormals flushed to zero, torch {torch.__version__}, load {load[0]:.1f} / {load[1]:.1f} "
          f"(1 / 5 min) on {os.cpu_count()} cores (paper: ANFIS 4.8 ms, analytical 1.0 ms)")
    print(f"{'planner':<34}{'forward us':>11}{'plan us':>9}{'p90 us':>8}{'mean us':>9}{'CPU us':>8}{'vs analytical':>15}")
    med_ana = statistics.median(ana.wall)
    for name, fwd, plan in rows:
        f_txt = f"{statistics.median(fwd.wall):>11.1f}" if fwd is not None else f"{'-':>11}"
        med = statistics.median(plan.wall)
        p90 = sorted(plan.wall)[int(0.9 * len(plan.wall))]
        print(f"{name:<34}{f_txt}{med:>9.1f}{p90:>8.1f}{statistics.mean(plan.wall):>9.1f}{plan.cpu:>8.1f}"
              f"{med / med_ana:>14.2f}x")
    print(f"{'analytical torch step':<34}{'-':>11}{med_ana:>9.1f}{sorted(ana.wall)[int(0.9 * len(ana.wall))]:>8.1f}"
          f"{statistics.mean(ana.wall):>9.1f}{ana.cpu:>8.1f}{1.0:>14.2f}x")
    print("plan: the step and the analytical planner's checks on it (what deploy calls); forward, plan, p90: wall "
          "time per call (median; forward: PP and IK only); mean: mean wall time; CPU: process time per call (mean)")

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    names = [f"{r[0]} plan" for r in rows] + ["analytical torch", "paper ANFIS", "paper analytical"]
    vals = [statistics.median(r[2].wall) / 1000 for r in rows] + [med_ana / 1000, 4.8, 1.0]
    ax.bar(names, vals, color=["C1" if n.startswith("analytical") else "C7" if n.startswith("paper") else "C0"
                               for n in names])
    ax.set_ylabel("ms per iteration")
    ax.set_yscale("log")
    ax.tick_params(axis="x", labelsize=7)
    ax.set_title("planner iteration time (batch 1, one thread)")
    fig.savefig(args.out, dpi=110)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
