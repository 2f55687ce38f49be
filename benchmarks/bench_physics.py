"""MuJoCo physics speed: the hand holding each object, and the report's physics evaluation (issue 9).

    python benchmarks/bench_physics.py                         # trains the default run first (physics off)
    python benchmarks/bench_physics.py --run outputs/<date>/<time>   # a run directory's planner.pt

Reports, on one core (MuJoCo is single threaded; one torch thread):

* simulated seconds per wall second of the hand (project URDF, 16 servos) and a
  held object (condim 4, elliptic cones, 1 ms steps), per object: holding the
  grasp (``mj_step`` in C), and executing a rotation with the rollout's per-step
  targets and slip measurement;
* the time of the report's physics evaluation (both planners, all three axes, the
  default ``configs/physics``): planning, physics, simulated seconds.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from anfis_torch.data.generator import generate_dataset  # noqa: E402
from anfis_torch.data.objects import DEFAULT_OBJECTS  # noqa: E402
from anfis_torch.hand import AllegroHand  # noqa: E402
from anfis_torch.planning import AnalyticalPlanner  # noqa: E402
from anfis_torch.sim import PhysicsRollout, StartGrasp  # noqa: E402


def _best(f, repeats: int = 3) -> float:
    f()  # warm-up
    return min(_timed(f) for _ in range(repeats))


def _timed(f) -> float:
    t = time.perf_counter()
    f()
    return time.perf_counter() - t


def speed(dataset, hand) -> list[tuple[str, float, float]]:
    """(object, x real time holding, x real time rotating) per object."""
    out = []
    analytical = AnalyticalPlanner(hand)
    for oid, spec in enumerate(DEFAULT_OBJECTS):
        sim = PhysicsRollout(spec, hand=hand)
        seq = int(np.nonzero((dataset.seq_object == oid) & (dataset.seq_axis == 0))[0][1])
        settled = sim.settle(StartGrasp.from_dataset(dataset, seq))
        m, d = sim.scene.model, sim.scene.data
        hold_s = 2.0
        n = int(hold_s / m.opt.timestep)

        def hold():
            settled.restore(sim.scene)
            mujoco.mj_step(m, d, nstep=n)

        t_hold = _best(hold)
        g = dataset.initial_grasps(oid)
        i = int(np.nonzero(g.sequence == seq)[0][0])
        roll = analytical.rollout(torch.as_tensor(g.p0[i : i + 1]), torch.as_tensor(g.q0[i : i + 1]), 0, 1, max_steps=40,
                                  objects=g.objects(slice(i, i + 1)))  # fmt: skip
        k = int(roll.n_steps[0])
        joints, commanded = roll.q[0, : k + 1].numpy(), 0.5 * np.arange(k + 1)
        t_rot = _best(lambda: sim.rotate(settled, joints, commanded, 0))
        out.append((spec.name, hold_s / t_hold, k * sim.settings.step_s / t_rot))
    return out


def report_evaluation(run_dir: Path | None) -> dict:
    """Time the report's physics check as ``python train.py`` runs it (the default configs): both
    planners' closed loops from the held-out grasps, then their plans in MuJoCo."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from anfis_torch.training import load_run, run
    from anfis_torch.training.physics import physics_check
    from anfis_torch.training.pipeline import held_out_runs

    configs = REPO / "configs"
    tmp = Path(tempfile.mkdtemp(prefix="bench_physics_"))
    with initialize_config_dir(config_dir=str(configs), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"run_dir={tmp / 'run'}", f"data.cache_dir={tmp / 'cache'}",
                                                      "logger=none", "trainer.enable_progress_bar=false",
                                                      "physics.enabled=false"])  # fmt: skip
    if run_dir is None:
        t = time.perf_counter()
        run(cfg)
        print(f"trained the default run (physics off) in {time.perf_counter() - t:.1f} s -> {tmp / 'run'}")
        run_dir = tmp / "run"
    loaded = load_run(run_dir, cfg=cfg)
    hand = AllegroHand(dtype=torch.float64)
    t = time.perf_counter()
    with torch.no_grad():
        _, runs, sequences = held_out_runs(loaded.planner, hand, AnalyticalPlanner(hand), loaded.data, cfg.evaluation)
    t_loop = time.perf_counter() - t
    pcfg = OmegaConf.to_container(cfg.physics, resolve=True)
    t = time.perf_counter()
    block, _, _ = physics_check(pcfg, runs, sequences, hand, loaded.data.dataset, loaded.data.test_object)
    block["wall_s"] = time.perf_counter() - t
    block["closed_loop_s"] = t_loop
    return block


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=None, help="a run directory with planner.pt (default: train one)")
    ap.add_argument("--skip-report", action="store_true", help="only the simulation speed")
    args = ap.parse_args()
    torch.set_num_threads(1)
    hand = AllegroHand(dtype=torch.float64)
    dataset = generate_dataset(seed=0)
    print(f"MuJoCo {mujoco.__version__}, one core; simulated seconds per wall second (x real time)")
    print("| object | holding (mj_step) | rotating (rollout, slip per step) |")
    print("|---|---|---|")
    for name, hold, rot in speed(dataset, hand):
        print(f"| {name} | {hold:.1f}x | {rot:.1f}x |")
    if not args.skip_report:
        b = report_evaluation(args.run)
        s = b["seconds"]
        grasps = sum(b[a][p]["grasps"] for a in "XYZ" for p in b[a])
        print(f"report physics evaluation ({b['object']}, {grasps} rotations): planning {s['planning']:.2f} s, "
              f"physics {s['physics']:.2f} s for {s['simulated']:.1f} s simulated "
              f"({s['simulated'] / max(s['physics'], 1e-9):.1f}x real time); total {b['wall_s']:.2f} s "
              f"(the closed loops before it {b['closed_loop_s']:.2f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
