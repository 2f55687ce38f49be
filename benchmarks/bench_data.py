"""Hand model, analytical planner and data-set generation timings (issue 3).

    python benchmarks/bench_data.py [--repeats 2000] [--skip-dataset]

Measures, with ``torch.set_num_threads(1)`` and a warm-up before every timing:

* fingertip FK of the 3 planner fingers and the gravity torques of the hand at
  batch 1: the hand model's kernel on torch tensors and the same kernel on numpy
  arrays (what the deploy loop runs every 3 ms cycle), and pytorch-kinematics (the
  reference for FK);
* one analytical planner iteration (3 fingers, batch 1: rigid rotation, warm-started
  DLS IK, feasibility checks) against the paper's 1.0 ms, eager and with the kernel
  compiled by TorchScript;
* IK convergence on 1000 random reachable targets (cold start);
* generating the whole data set (4 objects x 15 sequences x 2 runs, batched, then each
  run executed in MuJoCo for the physics stop) against the 60 s goal.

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

    import warnings

    import numpy as np
    import pytorch_kinematics as pk

    from anfis_torch.data import generate_dataset
    from anfis_torch.hand import FINGER_JOINTS, FINGERS, TIP_LINKS, URDF_PATH, AllegroHand
    from anfis_torch.hand.chain import fk, fk_numpy, gravity_torques, gravity_torques_numpy, params_numpy
    from anfis_torch.planning import AnalyticalPlanner, planner_step

    hand = AllegroHand()
    planner = AnalyticalPlanner(hand)
    qf = hand.q_rest_f[None].clone()  # (1, F, J)
    qf_np = qf.numpy()
    chain_np = params_numpy(hand.chain)
    q4 = hand.as_q16(hand.merge(qf)).reshape(1, 4, 4)
    q4_np = q4.numpy()
    chain4_np = params_numpy(hand.chain_urdf)
    g = torch.tensor([0.0, 0.0, -9.81], dtype=torch.float64)
    g_np = g.numpy()
    urdf = URDF_PATH.read_bytes()
    pk_chains = [pk.build_serial_chain_from_urdf(urdf, TIP_LINKS[f]).to(dtype=torch.float64) for f in FINGERS]
    q16 = hand.merge(qf)

    def fk_pk():
        return [c.forward_kinematics(q16[:, list(FINGER_JOINTS[f])]).get_matrix() for c, f in zip(pk_chains, FINGERS)]

    rows: list[tuple[str, str, str]] = []
    with torch.inference_mode():
        t_torch = _median_us(lambda: fk(qf, hand.chain), args.repeats)
        t_grav = _median_us(lambda: gravity_torques(q4, hand.chain_urdf, g), args.repeats)
    t_numpy = _median_us(lambda: fk_numpy(qf_np, chain_np), args.repeats)
    t_grav_np = _median_us(lambda: gravity_torques_numpy(q4_np, chain4_np, g_np), args.repeats)
    t_pk = _median_us(fk_pk, max(args.repeats // 10, 50), warmup=20)
    assert np.allclose(fk_numpy(qf_np, chain_np), fk(qf, hand.chain).numpy(), atol=1e-15)
    rows += [
        ("fingertip FK, 3 fingers, B=1, the kernel on torch (`chain.fk`)", f"{t_torch:.1f} us", f"{t_pk / t_torch:.1f}x faster than pk"),
        ("fingertip FK, 3 fingers, B=1, the kernel on numpy (`chain.fk_numpy`)", f"{t_numpy:.1f} us",
         f"{t_pk / t_numpy:.1f}x faster than pk, {t_torch / t_numpy:.1f}x faster than torch"),
        ("fingertip FK, 3 fingers, B=1, pytorch-kinematics", f"{t_pk:.1f} us", "reference"),
        ("gravity torques, 16 joints, B=1, torch / numpy (the deploy loop's every cycle)",
         f"{t_grav:.1f} / {t_grav_np:.1f} us", f"numpy {t_grav / t_grav_np:.1f}x faster"),
    ]

    # a real initial grasp of the data set generator
    from anfis_torch.data.objects import DEFAULT_OBJECTS, sample_grasps

    gr = sample_grasps(hand, planner, DEFAULT_OBJECTS[0], 1, torch.Generator().manual_seed(0))
    p0, q0 = gr.p, gr.q
    held = DEFAULT_OBJECTS[0].objects(gr.centre, gr.rot)  # the rolling model (the data set's) needs the object
    res = planner.step(p0, q0, 2, 1, objects=held)
    assert bool(res.ok[0]), "the benchmark grasp should allow a first step"
    t_step = _median_us(lambda: planner.step(p0, q0, 2, 1, objects=held), args.repeats)
    rows.append(("planner iteration, 3 fingers, B=1, eager (`step`, rolling contacts: roll + IK + checks)",
                 f"{t_step / 1000:.3f} ms", f"paper 1.0 ms: {1000.0 / t_step:.2f}x"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = torch.jit.script(planner_step)
    axis, sense, area0 = torch.tensor([2]), torch.tensor([1]), torch.tensor([0.001], dtype=torch.float64)
    kw = (hand.chain, planner.tensors, planner.options, planner.ik_options)
    with torch.inference_mode():
        ref = planner_step(p0, q0, axis, sense, area0, *kw)
        got = scripted(p0, q0, axis, sense, area0, *kw)
        assert all(torch.equal(a, b) for a, b in zip(ref, got))
        t_script = _median_us(lambda: scripted(p0, q0, axis, sense, area0, *kw), args.repeats)
    rows.append(("planner iteration, 3 fingers, B=1, the rigid model's kernel under TorchScript (`torch.jit.script(planner_step)`)",
                 f"{t_script / 1000:.3f} ms", f"paper 1.0 ms: {1000.0 / t_script:.2f}x"))
    p8, q8 = p0.expand(120, 3, 3).contiguous(), q0.expand(120, 3, 4).contiguous()
    held8 = DEFAULT_OBJECTS[0].objects(gr.centre.expand(120, 3).contiguous(), gr.rot.expand(120, 3, 3).contiguous())
    t_step120 = _median_us(lambda: planner.step(p8, q8, 2, 1, objects=held8), max(args.repeats // 10, 50), warmup=20)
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
        parts = ds.metadata["timing_s"]
        rows.append(("whole data set (120 runs batched, then the physics stop)", f"{t_ds:.2f} s",
                     f"goal 60 s; grasps {parts['grasps']:.1f} s, planner {parts['rollout']:.1f} s, physics stop "
                     f"{parts['physics_stop']:.1f} s; {len(ds)} samples, {iters} planner iterations, "
                     f"{parts['rollout'] / iters * 1e3:.3f} ms per iteration amortised"))
        # the physics stop in worker processes against this one, on the training's default data (the extra objects)
        from anfis_torch.data.generator import GeneratorSettings
        from anfis_torch.data.objects import DEFAULT_EXTRA_OBJECTS, ObjectFamily
        from anfis_torch.threads import free_cores

        wide = GeneratorSettings(family=ObjectFamily(count=DEFAULT_EXTRA_OBJECTS))
        n_auto = max(2, free_cores())
        runs = {}
        for w in (1, n_auto):
            t = time.perf_counter()
            runs[w] = (generate_dataset(wide, seed=0, hand=hand, workers=w), time.perf_counter() - t)
        (d1, s1), (dn, sn) = runs[1], runs[n_auto]
        p1, pn = d1.metadata["timing_s"]["physics_stop"], dn.metadata["timing_s"]["physics_stop"]
        rows.append((f"training's data set ({DEFAULT_EXTRA_OBJECTS} extra objects), physics stop in 1 / {n_auto} processes",
                     f"{p1:.1f} / {pn:.1f} s",
                     f"{p1 / pn:.2f}x; whole data set {s1:.1f} / {sn:.1f} s; the same data: {d1.checksum() == dn.checksum()}"))

    print(f"torch {torch.__version__}, 1 thread, {platform.processor() or platform.machine()}\n")
    print("| measurement | time | comparison |\n|---|---|---|")
    for name, val, cmp in rows:
        print(f"| {name} | {val} | {cmp} |")


if __name__ == "__main__":
    main()
