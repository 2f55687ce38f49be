"""Deploy loop timing against the simulated hand (the closing-note figures of issue 5).

    python benchmarks/bench_deploy.py                      # stand-in planner, 30° about x, 2 cycles
    python benchmarks/bench_deploy.py --planner runs/.../planner.pt --start planner_centre
    python benchmarks/bench_deploy.py --udp                # also with the hand in another process

Reports, per setting: loop compute per cycle (set of 4 position frames complete
-> 4 torque frames sent) p50/p99/max, the whole cycle's work (with the planner
look-ahead) p99, missed cycles, planner call times, final tracking error and
the rotation reached; plus hot micro-timings of the per-cycle pieces.  One
torch thread.  The in-process simulated hand shares the GIL with the loop, so
``--udp`` runs the same session with the hand in its own process for
comparison.  Run directories go to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from deploy import protocol  # noqa: E402
from deploy.kinematics import load_hand_model  # noqa: E402
from deploy.planner_file import load_planner  # noqa: E402
from deploy.run import run_deploy  # noqa: E402
from deploy.standin_planner import save_standin_planner  # noqa: E402


def micro(planner_path: str, model) -> dict[str, float]:
    """Hot per-call times (µs, best of 5 blocks) of the pieces of one cycle."""
    torch.set_num_threads(1)
    planner = load_planner(planner_path)
    planner.warm_up(0)
    q = (model.lower + model.upper) / 2
    g = np.array([0.0, 0.0, -9.81])
    tips = (planner.input_lower + planner.input_upper) / 2
    tau = np.full(16, 0.05)

    def best(f, n=2000):
        f()
        out = []
        for _ in range(5):
            t = time.perf_counter()
            for _ in range(n // 5):
                f()
            out.append((time.perf_counter() - t) / (n // 5) * 1e6)
        return min(out)

    return {
        "gravity_torques_us": best(lambda: model.gravity_torques(q, g)),
        "fingertips_fk_us": best(lambda: model.fingertips(q)),
        "encode_4_torque_frames_us": best(lambda: [protocol.encode_torque(f, tau[4 * f : 4 * f + 4]) for f in range(4)]),
        "planner_call_us": best(lambda: planner(tips, 0, 1), 500),
    }


def session(cfg: dict, out: Path) -> dict:
    summary = run_deploy(cfg, out, install_sigint=False)
    info = json.loads((out / "run_info.json").read_text())
    t = info["timing"]
    return {
        "stop_reason": summary["stop_reason"],
        "duration_s": round(t["duration_s"], 2),
        "cycles": summary["cycles"],
        "planner_steps": summary["planner_steps"],
        "loop_ms": {k: round(v, 3) for k, v in summary["loop_ms"].items()},
        "busy_ms_p99": round(t["busy_ms"]["p99"], 3),
        "planner_ms": {k: round(v, 3) for k, v in t["planner_ms"].items()},
        "missed_cycles": summary["missed_cycles"],
        "deadline_misses": t["deadline_misses"],
        "superseded_sets": t["superseded_sets"],
        "max_tracking_error_rad": round(summary["max_tracking_error_rad"], 4),
        "final_tracking_error_rad": round(info["final_tracking_error_rad"], 4),
        "final_fingertip_error_mm": round(info["final_fingertip_error_mm"], 3),
        "rotation_deg": info["rotation_deg"],
        "run_dir": str(out),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planner", default=None, help="planner.pt (default: build the stand-in)")
    ap.add_argument("--start", default="default", choices=["default", "planner_centre"])
    ap.add_argument("--axis", default="x")
    ap.add_argument("--angle", type=float, default=30.0)
    ap.add_argument("--cycles", type=int, default=2)
    ap.add_argument("--udp", action="store_true", help="also run with the hand in another process (udp_multicast)")
    ap.add_argument("--rt", type=int, default=None, help="also run with SCHED_FIFO at this priority (loop and hand threads)")
    ap.add_argument("--urdf", default=None, help="another URDF (e.g. one with link inertials) for the hand and the sim")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_deploy"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model = load_hand_model(args.urdf)
    planner = args.planner or str(save_standin_planner(out / "planner_standin.pt", model=model, max_deg=max(args.angle, 10.0)))
    base = {
        "planner": planner, "axis": args.axis, "sense": 1, "angle": args.angle, "step": 0.5, "cycles": args.cycles,
        "bus": "sim", "channel": None, "bitrate": 1_000_000, "device_id": 0,
        "buses": {"sim": {"interface": "virtual", "channel": "bench-sim"},
                  "udp_multicast": {"interface": "udp_multicast", "channel": "239.74.163.2", "port": 43911}},
        "urdf": args.urdf, "control": {}, "safety": {}, "sim": {"start": args.start}, "plot_finger": "f1",
    }
    load = os.getloadavg()
    report = {"machine": {"cpus": os.cpu_count(), "loadavg_before": [round(v, 2) for v in load], "torch": torch.__version__},
              "finger_mass_kg": round(float(model.masses.sum()), 4),
              "micro_us": {k: round(v, 1) for k, v in micro(planner, model).items()},
              "in_process_sim": session(base, out / "in_process")}
    if args.rt is not None:
        rt = dict(base, control={"rt_priority": args.rt}, sim={"start": args.start, "rt_priority": args.rt})
        report["in_process_sim_sched_fifo"] = session(rt, out / "in_process_rt")
    if args.udp:
        if args.start != "default":
            raise SystemExit("--udp runs the hand process at its default start pose; use --start default")
        env = dict(os.environ, PYTHONPATH=str(REPO))
        hand = subprocess.Popen([sys.executable, "-m", "deploy.sim_hand", "--interface", "udp_multicast",
                                 "--channel", "239.74.163.2", "--port", "43911"], cwd=REPO, env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            hand.stdout.readline()
            report["hand_in_other_process"] = session(dict(base, bus="udp_multicast"), out / "udp")
        finally:
            hand.send_signal(signal.SIGINT)
            hand.wait(timeout=10)
    report["machine"]["loadavg_after"] = [round(v, 2) for v in os.getloadavg()]
    (out / "bench_deploy.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
