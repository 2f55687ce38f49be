"""Hand model, analytical planner and data-set generation timings (issue 3).

    python benchmarks/bench_data.py [--repeats 2000] [--skip-dataset]

Measures, with ``torch.set_num_threads(1)`` and a warm-up before every timing:

* fingertip FK of the 3 planner fingers at batch 1: our torch path, our numpy
  path, and pytorch-kinematics (the reference);
* one analytical planner iteration (3 fingers, batch 1: rigid rotation, warm-started
  DLS IK, feasibility checks) against the paper's 1.0 ms;
* IK convergence on 1000 random reachable targets (cold start);
* generating the whole data set (4 objects x 15 sequences x 2 runs, batched)
  against the 60 s goal.

Prints a markdown table; times are medians of ``--repeats`` calls.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch


def _median_us(fn, repeats: int, warmup: int = 100) -> float:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
    return statistics.median(samples) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=2000)
    ap.add_argument("--skip-dataset", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)

    from anfis_torch.data import generate_dataset
    from anfis_torch.robot import AllegroHand, AnalyticalPlanner

    hand = AllegroHand()
    planner = AnalyticalPlanner(hand)
    q16 = hand.merge(hand.q_rest_f[None])  # (1, 16)
    q16_np = q16[0].numpy()
    rows: list[tuple[str, str, str]] = []

    t_torch = _median_us(lambda: hand.fingertips(q16), args.repeats)
    t_numpy = _median_us(lambda: hand.fingertips_numpy(q16_np), args.repeats)
    t_pk = _median_us(lambda: hand.fingertips_pk(q16), max(args.repeats // 10, 50), warmup=20)
    rows += [
        ("fingertip FK, 3 fingers, B=1, torch (`fingertips`)", f"{t_torch:.1f} us", f"{t_pk / t_torch:.1f}x faster than pk"),
        ("fingertip FK, 3 fingers, B=1, numpy (`fingertips_numpy`)", f"{t_numpy:.1f} us", f"{t_pk / t_numpy:.1f}x faster than pk"),
        ("fingertip FK, 3 fingers, B=1, pytorch-kinematics", f"{t_pk:.1f} us", "reference"),
    ]

    # a real initial grasp of the data set generator
    from anfis_torch.data.objects import DEFAULT_OBJECTS, sample_grasps

    g = sample_grasps(hand, planner, DEFAULT_OBJECTS[0], 1, torch.Generator().manual_seed(0))
    p0, q0 = g.p, g.q
    res = planner.step(p0, q0, 2, 1)
    assert bool(res.ok[0]), "the benchmark grasp should allow a first step"
    t_step = _median_us(lambda: planner.step(p0, q0, 2, 1), args.repeats)
    rows.append(("planner iteration, 3 fingers, B=1, torch (`step`: rotate + IK + checks)", f"{t_step / 1000:.3f} ms",
                 f"paper 1.0 ms: {1000.0 / t_step:.2f}x"))
    p_np, q_np = p0[0].numpy(), q0[0].numpy()
    t_np = _median_us(lambda: planner.step_numpy(p_np, q_np, 2, 1), args.repeats)
    rows.append(("planner iteration, 3 fingers, B=1, numpy path (`step_numpy`)", f"{t_np / 1000:.3f} ms",
                 f"paper 1.0 ms: {1000.0 / t_np:.2f}x"))
    p8, q8 = p0.expand(120, 3, 3).contiguous(), q0.expand(120, 3, 4).contiguous()
    t_step120 = _median_us(lambda: planner.step(p8, q8, 2, 1), max(args.repeats // 10, 50), warmup=20)
    rows.append(("planner iteration, B=120 (all runs of the data set)", f"{t_step120 / 1000:.3f} ms",
                 f"{t_step120 / 120:.1f} us per run"))

    gen = torch.Generator().manual_seed(0)
    u = torch.rand(1000, 3, 4, generator=gen, dtype=torch.float64)
    target = hand.fingertips_f(hand.lower_f + (hand.upper_f - hand.lower_f) * u)
    t = time.perf_counter()
    sol = hand.ik(target)
    t_ik = time.perf_counter() - t
    rate = sol.converged.double().mean(0).tolist()
    inside = bool((sol.q >= hand.lower_f).all() and (sol.q <= hand.upper_f).all())
    rows.append(("IK, 1000 random reachable targets x 3 fingers, cold start", f"{t_ik:.2f} s",
                 "converged to 0.1 mm: " + ", ".join(f"{r * 100:.1f} %" for r in rate) + f"; inside limits: {inside}"))

    if not args.skip_dataset:
        generate_dataset(hand=hand)  # warm-up
        t = time.perf_counter()
        ds = generate_dataset(seed=0, hand=hand)
        t_ds = time.perf_counter() - t
        iters = ds.metadata["planner_iterations"]
        rows.append(("whole data set (120 runs batched)", f"{t_ds:.2f} s",
                     f"goal 60 s; {len(ds)} samples, {iters} planner iterations, "
                     f"{t_ds / iters * 1e3:.3f} ms per iteration amortised"))

    print(f"torch {torch.__version__}, 1 thread, {platform.processor() or platform.machine()}\n")
    print("| measurement | time | comparison |\n|---|---|---|")
    for name, val, cmp in rows:
        print(f"| {name} | {val} | {cmp} |")


if __name__ == "__main__":
    main()
