"""The run directory of a deploy session; every file is written atomically.

* ``summary.json``: the contract ``{"stop_reason", "cycles", "planner_steps",
  "loop_ms": {"p50", "p99", "max"}, "missed_cycles", "max_tracking_error_rad",
  "unknown_frames", "object_rotation_deg", "object_dropped"}`` and nothing else
  (definitions: :class:`deploy.loop.RunResult`; ``loop_ms`` are 0.0 when no cycle
  ran; the object keys are null without a held object, else the object's rotation
  about the run's axis ``{"commanded_peak", "peak", "final"}`` and whether it dropped,
  :func:`deploy.mujoco_hand.object_motion`);
* ``run_info.json``: the rest (stop message, hand information, timing detail,
  rotation reached, unknown-frame samples, configuration);
* ``joints.csv``: time, measured and commanded joints (rad), torques (N·m nominal);
* ``can.asc``: the CAN traffic seen and sent by the PC (python-can ASC writer);
* ``joints_<finger>.png``: commanded against measured joints of one finger.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from anfis_torch.io import write_bytes, write_json, write_text

from deploy.loop import LoopConfig, RunResult
from deploy.transport import write_asc

__all__ = ["SUMMARY_KEYS", "summary_dict", "write_run_dir"]

SUMMARY_KEYS: tuple[str, ...] = (
    "stop_reason",
    "cycles",
    "planner_steps",
    "loop_ms",
    "missed_cycles",
    "max_tracking_error_rad",
    "unknown_frames",
    "object_rotation_deg",
    "object_dropped",
)

_FINGER_NAMES = {0: "f1_index", 1: "f3_middle", 2: "ring", 3: "f2_thumb"}


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else 0.0


def _stats(ms: np.ndarray) -> dict[str, float]:
    return {"n": int(ms.size), "p50": _pct(ms, 50), "p99": _pct(ms, 99), "max": float(ms.max()) if ms.size else 0.0}


def summary_dict(res: RunResult, motion: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``summary.json`` contract (loop times in ms; 0.0 when no cycle ran; ``motion`` of a held object)."""
    ms = res.loop_s * 1e3
    return {
        "stop_reason": res.stop_reason,
        "cycles": int(res.cycles),
        "planner_steps": int(res.planner_steps),
        "loop_ms": {"p50": _pct(ms, 50), "p99": _pct(ms, 99), "max": float(ms.max()) if ms.size else 0.0},
        "missed_cycles": int(res.missed_cycles),
        "max_tracking_error_rad": float(res.max_tracking_error),
        "unknown_frames": int(res.unknown_frames),
        "object_rotation_deg": None if motion is None else motion["rotation_deg"],
        "object_dropped": None if motion is None else motion["dropped"],
    }


def _info_dict(res: RunResult, cfg: LoopConfig, extra: dict[str, Any]) -> dict[str, Any]:
    ms = res.loop_s * 1e3
    pl = np.asarray(res.planner_s) * 1e3
    rot = res.rotation_deg
    hi = res.hand_info
    return {
        "message": res.message,
        "hand": None
        if hi is None
        else {
            "serial": res.serial,
            "hardware_version": f"{hi.hardware_version:#06x}",
            "firmware_version": f"{hi.firmware_version:#06x}",
            "hand_type": "right" if hi.hand_type == 0 else "left",
            "temperature_c": hi.temperature_c,
            "status": hi.status,
        },
        "timing": {
            "loop_ms": {k: _pct(ms, q) for k, q in (("p50", 50), ("p90", 90), ("p99", 99), ("p99.9", 99.9))}
            | {"max": float(ms.max()) if ms.size else 0.0, "mean": float(ms.mean()) if ms.size else 0.0},
            "loop_ms_planner_cycles": _stats(ms[res.stepped]) if res.stepped.size == ms.size else {},
            "loop_ms_other_cycles": _stats(ms[~res.stepped]) if res.stepped.size == ms.size else {},
            "busy_ms": _stats(res.busy_s * 1e3),
            "planner_ms": {"p50": _pct(pl, 50), "p99": _pct(pl, 99), "max": float(pl.max()) if pl.size else 0.0},
            "deadline_misses": res.deadline_misses,
            "superseded_sets": res.superseded_sets,
            "cycles_per_planner_step_mean": float(np.mean(res.step_cycles)) if res.step_cycles else 0.0,
            "duration_s": float(res.time[-1]) if res.time.size else 0.0,
        },
        "rotation_deg": {
            "axis": "xyz"[cfg.axis],
            "commanded_peak": cfg.sense * cfg.angle_deg,
            "reached_peak": float(rot[np.argmax(np.abs(rot))]) if rot.size else 0.0,
            "final": float(rot[-1]) if rot.size else 0.0,
        },
        "final_tracking_error_rad": float(res.final_tracking_error),
        "final_fingertip_error_mm": float(res.final_fingertip_error_m * 1e3),
        "total_planner_steps": cfg.total_steps,
        "unknown_frame_samples": [
            {"t": s.timestamp, "id": f"{s.arbitration_id:#x}", "dlc": s.dlc, "data": s.data.hex(), "reason": s.reason}
            for s in res.unknown_samples[:50]
        ],
        "safe_stop_errors": res.safe_stop_errors,
        **extra,
    }


def _joint_csv(res: RunResult) -> str:
    header = (
        ["time_s"]
        + [f"q_meas_{j}" for j in range(16)]
        + [f"q_cmd_{j}" for j in range(16)]
        + [f"tau_{j}" for j in range(16)]
    )
    data = np.column_stack([res.time, res.measured, res.commanded, res.torque]) if res.cycles else np.zeros((0, 49))
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=",".join(header), comments="", fmt="%.7g")
    return buf.getvalue()


def _plot(res: RunResult, finger: int, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    for j, ax in enumerate(axes):
        k = 4 * finger + j
        if res.cycles:
            ax.plot(res.time, np.degrees(res.commanded[:, k]), label="commanded", lw=1.2)
            ax.plot(res.time, np.degrees(res.measured[:, k]), "--", label="measured", lw=1.2)
        ax.set_ylabel(f"joint {k} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[0].set_title(f"{_FINGER_NAMES[finger]}: commanded vs measured ({res.stop_reason}, {res.planner_steps} planner steps)")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return write_bytes(path, buf.getvalue())


def write_run_dir(
    res: RunResult,
    out_dir: str | Path,
    cfg: LoopConfig,
    traffic: list | None = None,
    plot_finger: int = 0,
    extra: dict[str, Any] | None = None,
    motion: dict[str, Any] | None = None,
) -> dict[str, Path]:
    """Write all run files into ``out_dir``; returns their paths by kind."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "summary": write_json(out / "summary.json", summary_dict(res, motion)),
        "info": write_json(out / "run_info.json", _info_dict(res, cfg, extra or {}), default=str),
        "joints": write_text(out / "joints.csv", _joint_csv(res)),
        "plot": _plot(res, plot_finger, out / f"joints_{_FINGER_NAMES[plot_finger]}.png"),
    }
    if traffic is not None:
        paths["can"] = write_asc(traffic, out / "can.asc")
    return paths
