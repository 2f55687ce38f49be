"""The run directory of a deploy session.

Streamed while the run goes (:class:`deploy.recorder.RunRecorder`, flushed every 0.5 s):

* ``joints.csv``: time, measured and commanded joints (rad), torques (N·m nominal);
* ``can.asc`` (or ``can.blf``): the CAN traffic seen and sent by the PC (python-can's writers);
* with ``record.max_file_mb``: ``joints.1.csv``, ``can.1.asc``, ...: the older parts of those
  two, newest first (``record.keep_files`` of them kept);
* ``sim_hand.log``: the simulated hand's process log (``bus=sim``).

Written at the end, each atomically:

* ``summary.json``: the contract ``{"stop_reason", "cycles", "planner_steps",
  "loop_ms": {"p50", "p99", "max"}, "missed_cycles", "max_tracking_error_rad",
  "unknown_frames", "rotation_deg": {"commanded_peak", "reached_peak", "final"},
  "object_rotation_deg", "object_dropped"}`` and nothing else (definitions:
  :class:`deploy.loop.RunResult`; ``loop_ms`` are 0.0 when no cycle ran;
  rotations in degrees about the run's axis, signed: ``rotation_deg`` of the
  fingertip triangle, the object keys null without a held object, else the
  object's rotation ``{"commanded_peak", "peak", "final"}`` and whether it
  dropped, :func:`deploy.mujoco_hand.object_motion`);
* ``run_info.json``: the rest (stop message and times, hand information,
  real-time status, timing detail, memory, unknown-frame samples, configuration);
* ``joints_<finger>.png``: commanded against measured joints of one finger.

:func:`final_line` is the one line a run ends with.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from anfis_torch.io import write_bytes, write_text

from .loop import LoopConfig, RunResult
from .stats import Histogram

__all__ = ["SUMMARY_KEYS", "summary_dict", "info_dict", "final_line", "write_run_dir"]

SUMMARY_KEYS: tuple[str, ...] = (
    "stop_reason",
    "cycles",
    "planner_steps",
    "loop_ms",
    "missed_cycles",
    "max_tracking_error_rad",
    "unknown_frames",
    "rotation_deg",
    "object_rotation_deg",
    "object_dropped",
)

_FINGER_NAMES = {0: "f1_index", 1: "f3_middle", 2: "ring", 3: "f2_thumb"}


def _ms(h: Histogram) -> dict[str, float]:
    return {k: (int(v) if k == "n" else round(float(v), 4)) for k, v in h.summary_ms().items()}


def _rotation(res: RunResult) -> dict[str, float]:
    return {"commanded_peak": float(res.commanded_peak_deg), "reached_peak": round(float(res.rotation_peak_deg), 4),
            "final": round(float(res.rotation_final_deg), 4)}


def summary_dict(res: RunResult, motion: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``summary.json`` contract (loop times in ms; 0.0 when no cycle ran; ``motion`` of a held object)."""
    return {
        "stop_reason": res.stop_reason,
        "cycles": int(res.cycles),
        "planner_steps": int(res.planner_steps),
        "loop_ms": {"p50": res.loop.percentile(50) * 1e3, "p99": res.loop.percentile(99) * 1e3, "max": res.loop.max * 1e3},
        "missed_cycles": int(res.missed_cycles),
        "max_tracking_error_rad": float(res.max_tracking_error),
        "unknown_frames": int(res.unknown_frames),
        "rotation_deg": _rotation(res),
        "object_rotation_deg": None if motion is None else motion["rotation_deg"],
        "object_dropped": None if motion is None else motion["dropped"],
    }


def _memory(res: RunResult) -> dict[str, Any]:
    rows = res.rss_mb.rows
    if not len(rows):
        return {}
    after = rows[rows[:, 0] >= 60.0]
    return {
        "rss_mb_start": round(float(rows[0, 1]), 1),
        "rss_mb_end": round(float(rows[-1, 1]), 1),
        "rss_mb_max": round(float(rows[:, 1].max()), 1),
        "rss_mb_at_60s": round(float(after[0, 1]), 1) if len(after) else None,
        "rss_growth_after_60s_mb": round(float(after[-1, 1] - after[0, 1]), 1) if len(after) else None,
        "samples": [[round(float(t), 1), round(float(m), 1)] for t, m in rows[:: max(1, len(rows) // 200)]],
    }


def info_dict(res: RunResult, cfg: LoopConfig, extra: dict[str, Any]) -> dict[str, Any]:
    """The ``run_info.json`` content."""
    hi, sn = res.hand_info, res.serial
    return {
        "message": res.message,
        "started_wall": res.started_wall,
        "stopped_wall": res.stopped_wall,
        "hand": None
        if hi is None
        else {
            "serial": None if sn is None else sn.full,
            "serial_bytes": None if sn is None else sn.raw.hex(" "),
            "serial_ascii": None if sn is None else sn.is_ascii,
            "hardware_version": f"{hi.hardware_version:#06x}",
            "hardware_major": hi.hardware_major,
            "firmware_version": f"{hi.firmware_version:#06x}",
            "hand_type": "right" if hi.hand_type == 0 else "left",
            "temperature_c": hi.temperature_c,
            "status": hi.status,
        },
        "realtime": res.realtime,
        "timing": {
            "loop_ms": _ms(res.loop),
            "loop_ms_planner_cycles": _ms(res.loop_planner),
            "loop_ms_other_cycles": _ms(res.loop_other),
            "busy_ms": _ms(res.busy),
            "lateness_ms": _ms(res.lateness),
            "set_gap_ms": _ms(res.set_gap),
            "torque_gap_ms": _ms(res.torque_gap),
            "planner_ms": _ms(res.planner),
            "files_ms": _ms(res.files),
            "deadline_misses": res.deadline_misses,
            "superseded_sets": res.superseded_sets,
            "max_set_gap_ms": round(res.max_set_gap_s * 1e3, 3),
            "max_torque_gap_ms": round(res.max_torque_gap_s * 1e3, 3),
            "max_hand_reply_ms": round(res.max_reply_s * 1e3, 3),
            "cycles_per_planner_step_mean": res.step_cycles_total / res.planner_steps if res.planner_steps else 0.0,
            "duration_s": float(res.duration_s),
        },
        "rotation_deg": {"axis": "xyz"[cfg.axis], **_rotation(res)},
        "memory": _memory(res),
        "final_tracking_error_rad": float(res.final_tracking_error),
        "final_fingertip_error_mm": float(res.final_fingertip_error_m * 1e3),
        "total_planner_steps": cfg.total_steps if cfg.run_for_s is None else res.planner_steps,
        "bad_frames": res.bad_frames,
        "unknown_frame_samples": [
            {"t": s.timestamp, "id": f"{s.arbitration_id:#x}", "dlc": s.dlc, "data": s.data.hex(), "reason": s.reason}
            for s in res.unknown_samples[:50]
        ],
        "safe_stop_errors": res.safe_stop_errors,
        **extra,
    }


def final_line(res: RunResult, cfg: LoopConfig, run_dir: str | Path | None = None) -> str:
    """``deploy: <stop reason> ... rotation reached R of C deg commanded ... missed M of N cycles ...``"""
    why = f" ({res.message})" if res.message and res.stop_reason != "completed" else ""
    rot = (f"rotation reached {res.rotation_peak_deg:+.2f} deg of {res.commanded_peak_deg:+.1f} commanded about "
           f"{'xyz'[cfg.axis]} (final {res.rotation_final_deg:+.2f})")
    line = (f"deploy: stop reason {res.stop_reason}{why}; {rot}; {res.planner_steps} planner steps; "
            f"missed {res.missed_cycles} of {res.cycles} cycles; loop p99 {res.loop.percentile(99) * 1e3:.2f} ms; "
            f"{res.realtime}")
    return line + ("" if run_dir is None else f"; run dir {run_dir}")


def _plot(res: RunResult, finger: int, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    t = res.time
    for j, ax in enumerate(axes):
        k = 4 * finger + j
        if len(t):
            ax.plot(t, np.degrees(res.commanded[:, k]), label="commanded", lw=1.2)
            ax.plot(t, np.degrees(res.measured[:, k]), "--", label="measured", lw=1.2)
        ax.set_ylabel(f"joint {k} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[0].set_title(f"{_FINGER_NAMES[finger]}: commanded vs measured ({res.stop_reason}, {res.planner_steps} planner steps)")
    stride = res.trace.stride
    axes[-1].set_xlabel("time (s)" + ("" if stride == 1 else f"; every {stride}th cycle (joints.csv has all)"))
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return write_bytes(path, buf.getvalue())


def write_run_dir(
    res: RunResult,
    out_dir: str | Path,
    cfg: LoopConfig,
    plot_finger: int = 0,
    extra: dict[str, Any] | None = None,
    motion: dict[str, Any] | None = None,
) -> dict[str, Path]:
    """Write the end-of-run files into ``out_dir``; returns their paths by kind."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def dump(path: Path, obj: Any) -> Path:
        return write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")

    return {
        "summary": dump(out / "summary.json", summary_dict(res, motion)),
        "info": dump(out / "run_info.json", info_dict(res, cfg, extra or {})),
        "plot": _plot(res, plot_finger, out / f"joints_{_FINGER_NAMES[plot_finger]}.png"),
    }


def _json_default(v: Any) -> Any:
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return str(v)
