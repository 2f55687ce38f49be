"""``report.md``: the run's numbers beside the paper's."""

from __future__ import annotations

from pathlib import Path

from .evaluation import IK_NAMES, PP_NAMES
from ..io import write_text

__all__ = ["PAPER_TABLE3", "write_report_md"]

#: Sheikhsamad et al. 2024, Table 3 as given in our brief: mean MSE of ANFIS-PP (mm^2)
#: and ANFIS-IK (rad^2) on the held-out object.  Per-output values were not available
#: to us; only the IK mean (1.8e-4 rad^2) is quoted in the brief.
PAPER_TABLE3 = {"ik_mean_mse_rad2": 1.8e-4}


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def write_report_md(report: dict, path: Path) -> None:
    sp = report["split"]
    lines = [
        "# anfis-torch run report",
        "",
        f"Held-out object: **{sp['test_object']}** ({sp['n_test']} samples); training objects: "
        f"{sp['n_train']} samples ({sp['n_fit']} fitted; validation data: {sp['validation']}). "
        f"Training time {report['train_seconds']:.1f} s.",
        "",
        "Model: {n_mfs} {mf} MFs per input, {rules} rules, order {order}, premises by {optimizer}, {epochs} "
        "epochs; PP inputs in the {pp_frame} frame{res}.".format(
            **report["model"], res=", displacement targets" if report["model"]["pp_residual"] else ""),
        "",
        "## One-step errors on the held-out object (paper Table 3 form)",
        "",
        "| ANFIS-PP output | MSE (mm²) |",
        "|---|---|",
    ]
    lines += [f"| {n} | {_fmt(report['pp']['mse_mm2'][n])} |" for n in PP_NAMES]
    lines += [f"| **mean** | **{_fmt(report['pp']['mean_mse_mm2'])}** |", "",
              "| ANFIS-IK output | MSE (rad²) |", "|---|---|"]
    lines += [f"| {n} | {_fmt(report['ik']['mse_rad2'][n])} |" for n in IK_NAMES]
    lines += [f"| **mean** | **{_fmt(report['ik']['mean_mse_rad2'])}** (paper: "
              f"{PAPER_TABLE3['ik_mean_mse_rad2']:.1e}) |", ""]
    lines += ["## Closed loop on the held-out object's initial grasps", "",
              "| axis | planner | commanded ° | achieved ° | max rotation error ° | grasp distortion mm | "
              "limit violations | rollouts completed |", "|---|---|---|---|---|---|---|---|"]
    for axis, pair in report["closed_loop"].items():
        for name, m in pair.items():
            lines.append(f"| {axis} | {name} | {m['commanded_deg']:.1f} | {m['achieved_deg']:.2f} | "
                         f"{m['rotation_error_deg']:.3f} | {m['grasp_distortion_mm']:.3f} | "
                         f"{m['limit_violations']} | {m['completed_rollouts']}/{m['rollouts']} |")
    lines += ["", "Achieved rotation: Kabsch fit of the fingertip triangle (ANFIS: FK of its joints) "
              "from the initial grasp, about the commanded axis; errors are the largest over all "
              "forward/backward cycles while the planner was running (the analytical planner stops "
              "at its first infeasible step).", "",
              "Figures: `figures/`. Planner: `planner.pt` (TorchScript).", ""]
    write_text(path, "\n".join(lines))
