"""``report.md``: the run's numbers beside the paper's."""

from __future__ import annotations

from pathlib import Path

from .evaluation import IK_NAMES, PP_NAMES
from ..io import write_text
from ..data.objects import is_extra_object

__all__ = ["PAPER_TABLE3", "physics_md", "write_report_md"]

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
        "Model: {n_mfs} {mf} MFs per input ({ik}), {rules} rules at most, order {order}, premises by {optimizer}, "
        "{epochs} epochs; PP inputs in the {pp_frame} frame{res}.".format(
            **report["model"], res=", displacement targets" if report["model"]["pp_residual"] else "",
            ik=(f"IK and normal banks {report['model']['ik_n_mfs']}" if "ik_n_mfs" in report["model"]
                and report["model"]["ik_n_mfs"] != report["model"]["n_mfs"] else "every bank")),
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
    if "normal" in report:
        nm = report["normal"]
        lines += ["| ANFIS-N contact normal | mean angle error (deg) |", "|---|---|"]
        lines += [f"| {f} | {v:.2f} |" for f, v in nm["mean_deg"].items()]
        lines += [f"| **90th percentile** | **{nm['p90_deg']:.2f}** |", ""]
    lines += ["## Closed loop on the held-out object's initial grasps, full range", "",
              "| axis | largest ° | analytical reaches ° | learned reaches ° | stop agreement | "
              "max rotation error ° | grasp distortion mm | fingertip error mm | limit violations |",
              "|---|---|---|---|---|---|---|---|---|"]
    for axis, m in report["closed_loop"].items():
        a = m["anfis"]
        lines.append(f"| {axis} | {m['max_angle_deg']:.0f} | {m['analytical']['reached_deg']:.1f} | "
                     f"{a['reached_deg']:.1f} | {a['stop_agreement'] * 100:.0f} % of {a['runs']} | "
                     f"{a['rotation_error_deg']:.3f} | {a['grasp_distortion_mm']:.3f} | "
                     f"{a['fingertip_error_mm']:.3f} | {a['limit_violations']} |")
    lines += ["", "Both planners run from each grasp in both senses until they stop (the analytical planner "
              "at its first infeasible step, the learned planner where its feasibility checks on its own "
              "predictions say stop) or reach the largest rotation. Errors compare the learned planner's "
              "fingertips (FK of its joints) with the analytical planner's at the same step, while both run; "
              "a stop agrees within 1 deg.", "",
              "Figures: `figures/` (`stop_agreement.png`). Planner: `planner.pt` (TorchScript).", ""]
    drift = {axis: m["anfis"].get("cycle_drift_mm") for axis, m in report["closed_loop"].items()}
    if any(v is not None for v in drift.values()):
        lines += ["Five 10° out-and-back cycles from each grasp walk the learned planner's fingertips this far "
                  "from where they started (largest fingertip, mm; `pp_backward`: "
                  f"{report.get('model', {}).get('pp_backward', 'inverse')}): " + "; ".join(
                      f"{axis} {_cell(v, '{:.4f}')}" for axis, v in drift.items()) + ".", ""]
    spins = {axis: (m["analytical"].get("contact_spin_share"), m["anfis"].get("contact_spin_share"))
             for axis, m in report["closed_loop"].items()}
    if any(v is not None for pair in spins.values() for v in pair):
        lines += ["How far the fingertips spin about their contact normals relative to the object, per step, "
                  "as a share of the 0.5° step (mean over fingertips and steps; analytical / learned). A "
                  "spinning contact slides in torsion and keeps less tangential friction (docs/physics.md, "
                  "\"Why the object lags about Z\"): " + "; ".join(
                      f"{axis} {_cell(a)} / {_cell(b)}" for axis, (a, b) in spins.items()) + ".", ""]
    cal = report.get("stop_calibration")
    if cal and cal.get("runs"):
        lines += [f"The learned planner's stop thresholds were chosen on {cal['runs']} runs of the validation "
                  f"sequences of the training objects (never the held-out one): IK-residual tolerance "
                  f"{cal['residual_tol_mm']:g} mm, fingertip cap {cal['cap_deg']:g}°; there "
                  f"{cal['agreement'] * 100:.0f} % of the stops agreed (mean stop error "
                  f"{cal['mean_stop_error_deg']:.1f}°) of {len(cal['candidates'])} candidate pairs "
                  "(`report.json` `stop_calibration`).", ""]
    rates = report.get("tip_turn")
    if rates:
        every = list(next(iter(rates.values()))["data"])
        names = [n for n in every if not is_extra_object(n)]
        trained = report["split"].get("train_objects")  # data.extra_shapes=unlike_test leaves some out
        extras = [n for n in every if is_extra_object(n) and (trained is None or n in trained)]
        test = report["split"]["test_object"]
        lines += ["### How far the fingertips turn for a 0.5° turn of the object", "",
                  "The fingertip triangle's turn about the commanded axis per 0.5° step of the object, "
                  "in the data (the analytical planner, which knows the object), mean over samples; the last "
                  "column is the learned planner's one-step prediction on the held-out object. With rolling "
                  "contacts the ratio depends on the object's normals where the tips touch it; a planner "
                  "that sees only fingertips must infer it from where the fingertips are, so on an unseen "
                  "object it is off by about the spread of the training objects' ratios.", "",
                  "| axis | " + " | ".join(f"{n}{' (held out)' if n == test else ''} °" for n in names)
                  + (f" | {len(extras)} extra objects ° |" if extras else " |") + " learned on the held-out object ° |",
                  "|---|" + "---|" * (len(names) + 1 + bool(extras))]
        for axis, r in rates.items():
            ext = [r["data"][n] for n in extras if r["data"][n] is not None]
            span = (f" {min(ext):.3f}–{max(ext):.3f} |" if ext else " - |") if extras else ""
            lines.append(f"| {axis} | " + " | ".join(_cell(r["data"][n], "{:.3f}") for n in names)
                         + f" |{span} {_cell(r['learned_test'], '{:.3f}')} |")
        lines.append("")
    if "physics" in report:
        lines += physics_md(report["physics"])
    write_text(path, "\n".join(lines))


def _cell(v, fmt: str = "{:.2f}") -> str:
    return "-" if v is None else fmt.format(v)


def physics_md(ph: dict) -> list[str]:
    """The ``physics`` block as markdown: one row per axis and planner, then one per grasp."""
    st = ph["settings"]
    c = st["contact"]
    head = ("| commanded ° | object ° | ratio | off-axis ° | translation mm | slip mm | contact lost steps | "
            "link contact steps | dropped |",
            "|---|---|---|---|---|---|---|---|---|")
    lines = [
        f"## Physics: the held-out {ph['object']} in MuJoCo",
        "",
        f"Hand from the project URDF, palm orientation {st['gravity']} (gravity in the palm frame), "
        f"object {st['object_mass_kg'] * 1000:.0f} g; contact condim {c['condim']}, sliding μ {c['sliding']}, "
        f"torsional {c['torsional']} m, rolling {c['rolling']} m, {c['cone']} cones; squeeze "
        f"{st['grasp']['squeeze_m'] * 1000:.1f} mm; {st['step_s'] * 1000:.0f} ms per 0.5° step, "
        f"timestep {st['timestep'] * 1000:.1f} ms, the last step held {st['hold_s'] * 1000:.0f} ms. The closed "
        "loop's rotations from each start grasp, up to 35° X, 18° Y, 60° Z or where the planner stopped (the "
        "analytical planner at its first infeasible step, the learned planner where its feasibility checks "
        "said stop), squeezing along each planner's own contact normals (the object's for the analytical "
        f"planner, the learned ones for ANFIS). Physics time {ph['seconds']['physics']:.1f} s for "
        f"{ph['seconds']['simulated']:.1f} s simulated.",
        "",
        "| axis | planner " + head[0],
        "|---|---" + head[1],
    ]
    for axis in ("X", "Y", "Z"):
        for name, m in ph.get(axis, {}).items():
            lines.append(
                f"| {axis} | {name} | {_cell(m['commanded_deg'], '{:.1f}')} | {_cell(m['object_deg'])} | "
                f"{_cell(m['ratio'])} | {_cell(m['off_axis_deg'])} | {_cell(m['translation_mm'])} | "
                f"{_cell(m['slip_mm'])} | {_cell(m['contact_lost_steps'], '{:.1f}')} | "
                f"{_cell(m.get('link_contact_steps'), '{:.1f}')} ({m.get('link_contact_grasps', 0)}) | "
                f"{m['dropped']}/{m['grasps']} |"
            )
    lines += ["", "Means over the start grasps (dropped: how many of them); the ratio is the summed object "
              "rotation over the summed commanded one. Object rotation: the twist about "
              "the commanded axis of the object's quaternion relative to its pose after the grasp settled; "
              "off-axis: the rest of that rotation; translation: distance of the object centre from where "
              "the commanded rotation about the settled fingertip centroid puts it; slip: the largest "
              "finger's integrated tangential relative velocity at its contacts (rolling is not slip); "
              "contact lost steps: 0.5° steps that ended with a fingertip off the object; link contact steps: "
              "0.5° steps in which a finger's other link (a phalanx) touched the object, a contact neither "
              "planner models (in brackets: how many grasps had one).", "",
              "Per grasp:", "", "| axis | planner | sequence " + head[0], "|---|---|---" + head[1]]
    for axis in ("X", "Y", "Z"):
        for name, m in ph.get(axis, {}).items():
            for g in m["per_grasp"]:
                lines.append(
                    f"| {axis} | {name} | {g['sequence']} | {_cell(g['commanded_deg'], '{:.1f}')} | "
                    f"{_cell(g['object_deg'])} | {_cell(g['ratio'])} | {_cell(g['off_axis_deg'])} | "
                    f"{_cell(g['translation_mm'])} | {_cell(g['slip_mm'])} | {g['contact_lost_steps']} | "
                    f"{g.get('link_contact_steps', 0)} | {'yes' if g['dropped'] else 'no'} |"
                )
    lines += ["", "Figure: `figures/physics_rotation.png`.", ""]
    return lines
