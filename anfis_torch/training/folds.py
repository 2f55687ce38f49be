"""All four leave-one-object-out folds in one table (``python train.py -m experiment=folds``).

The ``folds`` experiment sweeps ``data.test_object`` over the objects of the data set;
every job writes its own ``report.json``; when the sweep ends, :class:`FoldSummary`
(a Hydra callback) gathers them into ``summary.md`` and ``summary.json`` in the sweep
directory (and ``stop_agreement.png``, every fold's runs, and ``physics_folds.png``, the physics
ratios per friction): per held-out object and axis, the kinematic closed loop (stop agreement,
rotation error, grasp distortion, joint-limit violations) and the physics (object
rotation over commanded, drops, off-axis; at the default friction and at the
``physics.sliding_sweep`` values), then the issue-11 goals counted over the folds.

``python -m anfis_torch.training.folds DIR`` rebuilds the summary of a sweep directory.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any, Sequence

from hydra.experimental.callback import Callback

from ..geometry import AXES
from ..io import write_json, write_text

__all__ = ["FoldSummary", "RATIO_BANDS", "frictions", "main", "merged_stops", "summarize_folds", "write_summary"]

log = logging.getLogger(__name__)

def _reports(sweep_dir: Path) -> list[dict]:
    out = []
    for path in sorted(Path(sweep_dir).rglob("report.json")):
        rep = json.loads(path.read_text())
        rep["_dir"] = str(path.parent)
        out.append(rep)
    return out


#: the physics goals' bands of the object's rotation over the commanded one (issue 11): at the
#: default contact, and at the other frictions (``physics.sliding_sweep``)
RATIO_BANDS = {"default": (0.9, 1.1), "other": (0.8, 1.25)}


def frictions(rows: Sequence[dict]) -> list[str]:
    """The other frictions (``physics.sliding_sweep``) of :func:`summarize_folds`'s rows, as their
    keys' suffixes (``"0.7"``, ``"1.5"``), in increasing friction."""
    return sorted({k.split("_mu")[1] for r in rows for k in r if "_ratio_mu" in k}, key=float)


def _ratio_ok(r: float | None, lo: float, hi: float) -> bool:
    return r is not None and lo <= r <= hi


def summarize_folds(reports: Sequence[dict]) -> tuple[dict, str]:
    """The fold table (JSON-ready dict, markdown) of the folds' reports."""
    rows = []
    for rep in reports:
        obj = rep["split"]["test_object"]
        for axis in AXES:
            cl = rep["closed_loop"][axis]["anfis"]
            ph = rep.get("physics", {})
            row: dict[str, Any] = {
                "object": obj, "axis": axis, "ik_mse_rad2": rep["ik"]["mean_mse_rad2"],
                "stop_agreement": cl["stop_agreement"], "runs": cl["runs"],
                "rotation_error_deg": cl["rotation_error_deg"], "grasp_distortion_mm": cl["grasp_distortion_mm"],
                "limit_violations": cl["limit_violations"],
                "reached_deg": cl["reached_deg"], "reference_reached_deg": rep["closed_loop"][axis]["analytical"]["reached_deg"],
                # the analytical runs the data set's physics stop ended (sim/stop.py): no fingertip check sees them
                "physics_stops": sum(r.get("reference_stop_reason") == "physics"
                                     for r in rep["closed_loop"][axis].get("per_run", [])),
                "analytical_contact_spin": rep["closed_loop"][axis]["analytical"].get("contact_spin_share"),
                "anfis_contact_spin": cl.get("contact_spin_share"),
                "cycle_drift_mm": cl.get("cycle_drift_mm"),
            }
            turn = rep.get("tip_turn", {}).get(axis)
            if turn is not None:  # fingertip turn per 0.5 deg object step: this object's, the others', learned
                trained = rep["split"].get("train_objects")  # (older reports: every other object)
                others = [v for k, v in turn["data"].items() if k != obj and v is not None and (trained is None or k in trained)]
                row.update(tip_turn_data=turn["data"].get(obj), tip_turn_learned=turn["learned_test"],
                           tip_turn_training=[min(others), max(others)] if others else None)
            for planner in ("analytical", "anfis"):
                m = ph.get(axis, {}).get(planner)
                if m is None:
                    continue
                row[f"{planner}_ratio"] = m["ratio"]
                row[f"{planner}_off_axis_deg"] = m["off_axis_deg"]
                row[f"{planner}_dropped"] = m["dropped"]
                row[f"{planner}_link_contact_grasps"] = m.get("link_contact_grasps")
                for mu, block in ph.get("sliding_sweep", {}).items():
                    mm = block.get(axis, {}).get(planner)
                    if mm is not None:
                        row[f"{planner}_ratio_mu{mu}"] = mm["ratio"]
                        row[f"{planner}_dropped_mu{mu}"] = mm["dropped"]
            rows.append(row)
    goals: dict[str, Any] = {}
    if rows:
        mus = frictions(rows)
        for planner in ("analytical", "anfis"):
            ratios = [r.get(f"{planner}_ratio") for r in rows]
            goals[planner] = {
                "ratio_0.9_1.1_pairs": sum(_ratio_ok(x, *RATIO_BANDS["default"]) for x in ratios),
                "ratio_below_0.5_pairs": sum(x is not None and x < 0.5 for x in ratios),
                "dropped": sum(r.get(f"{planner}_dropped", 0) for r in rows),
                "off_axis_max_deg": max((r.get(f"{planner}_off_axis_deg") or 0.0) for r in rows),
                "pairs": len(rows),
                "friction": {mu: {"ratio_0.8_1.25_pairs": sum(_ratio_ok(r.get(f"{planner}_ratio_mu{mu}"), *RATIO_BANDS["other"])
                                                              for r in rows),
                                  "dropped": sum(r.get(f"{planner}_dropped_mu{mu}", 0) for r in rows)} for mu in mus},
            }
        total_runs = sum(r["runs"] for r in rows)
        goals["stop_agreement"] = sum(r["stop_agreement"] * r["runs"] for r in rows) / max(total_runs, 1)
        goals["rotation_error_max_deg"] = max(r["rotation_error_deg"] for r in rows)
        goals["grasp_distortion_max_mm"] = max(r["grasp_distortion_mm"] for r in rows)
        goals["limit_violations"] = sum(r["limit_violations"] for r in rows)
        goals["physics_stops"] = sum(r["physics_stops"] for r in rows)
        goals["ik_mse_max_rad2"] = max(r["ik_mse_rad2"] for r in rows)
    return {"rows": rows, "goals": goals}, _markdown(rows, goals)


def _f(v, fmt="{:.2f}") -> str:
    return "–" if v is None else fmt.format(v)


def _markdown(rows: list[dict], goals: dict) -> str:
    lines = ["# Leave-one-object-out: all folds", "",
             "## Kinematic closed loop (learned planner against the analytical one, full range)", "",
             "Cycle drift: the learned planner's largest fingertip distance from the start after five 10° "
             "out-and-back cycles.", "",
             "Physics stops: analytical runs the data set's physics check ended (MuJoCo at μ 0.7 would lose the "
             "object further on; docs/analytical_planner.md).", "",
             "| held out | axis | IK MSE rad² | analytical reaches ° | physics stops | learned reaches ° | stop agreement | "
             "max rotation error ° | grasp distortion mm | limit violations | cycle drift mm |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['object']} | {r['axis']} | {r['ik_mse_rad2']:.2e} | {r['reference_reached_deg']:.1f} | "
                     f"{r['physics_stops']} | {r['reached_deg']:.1f} | {r['stop_agreement'] * 100:.0f} % of {r['runs']} | "
                     f"{r['rotation_error_deg']:.2f} | {r['grasp_distortion_mm']:.2f} | {r['limit_violations']} | "
                     f"{_f(r.get('cycle_drift_mm'), '{:.4f}')} |")
    turns = [r for r in rows if r.get("tip_turn_data") is not None]
    if turns:
        lines += ["", "## How far the fingertips turn per 0.5° of the object", "",
                  "The fingertip triangle's turn about the commanded axis per 0.5° step of the object, mean over the "
                  "data (the analytical planner, which knows the object), for the held-out object and the range of "
                  "the training objects (the other three and the extra ones), and the learned planner's one-step prediction on the held-out object. "
                  "With rolling contacts it depends on the object's normals where the tips touch it (docs/folds.md, 'What the step needs of the object'); the learned "
                  "planner sees only fingertips, so where the held-out object lies outside the training objects' range "
                  "its fingertips turn the object by the wrong amount, step after step.", "",
                  "| held out | axis | held-out object ° | training objects ° | learned ° | learned / held-out |",
                  "|---|---|---|---|---|---|"]
        for r in turns:
            tr = r.get("tip_turn_training")
            rel = None if r["tip_turn_learned"] is None or not r["tip_turn_data"] else r["tip_turn_learned"] / r["tip_turn_data"]
            lines.append(f"| {r['object']} | {r['axis']} | {r['tip_turn_data']:.3f} | "
                         f"{'–' if tr is None else f'{tr[0]:.3f}–{tr[1]:.3f}'} | {_f(r['tip_turn_learned'], '{:.3f}')} | "
                         f"{_f(rel)} |")
    mus = frictions(rows)
    head = "| held out | axis | analytical ratio | ANFIS ratio | " + "".join(
        f"analytical / ANFIS at μ {mu} | " for mu in mus) + ("dropped (analytical / ANFIS) | off-axis ° (analytical / "
                                                             "ANFIS) | contact spin | link contact grasps |")
    lines += ["", "## Physics: the held-out object's rotation over the commanded one (MuJoCo)", "",
              "Contact spin: how far each fingertip spins about its contact normal relative to the object, as a "
              "share of the step (kinematic closed loop; docs/physics.md \"Why the object lags about Z\"); link "
              "contact grasps: runs in which a phalanx other than a fingertip touched the object (analytical / "
              "ANFIS).", "", head, "|" + "---|" * (8 + len(mus))]
    for r in rows:
        extra = "".join(f"{_f(r.get(f'analytical_ratio_mu{mu}'))} / {_f(r.get(f'anfis_ratio_mu{mu}'))} | " for mu in mus)
        links = "–" if r.get("analytical_link_contact_grasps") is None else (
            f"{r['analytical_link_contact_grasps']} / {r.get('anfis_link_contact_grasps', '–')}")
        lines.append(f"| {r['object']} | {r['axis']} | {_f(r.get('analytical_ratio'))} | {_f(r.get('anfis_ratio'))} | "
                     f"{extra}{r.get('analytical_dropped', '–')} / {r.get('anfis_dropped', '–')} | "
                     f"{_f(r.get('analytical_off_axis_deg'), '{:.1f}')} / {_f(r.get('anfis_off_axis_deg'), '{:.1f}')} | "
                     f"{_f(r.get('analytical_contact_spin'))} / {_f(r.get('anfis_contact_spin'))} | {links} |")
    if goals:
        lines += ["", "## Goals (issue 11) over the folds", ""]
        for planner in ("analytical", "anfis"):
            g = goals[planner]
            fr = "; ".join(f"μ {mu}: ratio 0.8–1.25 on {v['ratio_0.8_1.25_pairs']}/{g['pairs']}, {v['dropped']} dropped"
                           for mu, v in g["friction"].items())
            lines.append(f"* {planner}: ratio 0.9–1.1 on {g['ratio_0.9_1.1_pairs']}/{g['pairs']} object-axis pairs "
                         f"(goal ≥ 10), below 0.5 on {g['ratio_below_0.5_pairs']} (goal 0), {g['dropped']} grasps dropped "
                         f"(goal 0), off-axis up to {g['off_axis_max_deg']:.1f}° (goal ≤ 5)" + (f"; {fr}" if fr else ""))
        lines.append(f"* stop agreement {goals['stop_agreement'] * 100:.0f} % of the held-out runs (goal ≥ 90 %; "
                     f"the physics stop ended {goals['physics_stops']} of the analytical runs); "
                     f"rotation error up to {goals['rotation_error_max_deg']:.2f}° (goal ≤ 1), grasp distortion up to "
                     f"{goals['grasp_distortion_max_mm']:.2f} mm (goal ≤ 1), {goals['limit_violations']} joint-limit "
                     f"violations (goal 0); held-out IK MSE up to {goals['ik_mse_max_rad2']:.2e} rad² (goal ≤ 1.8e-5)")
    return "\n".join(lines) + "\n"


def merged_stops(reports: Sequence[dict]) -> dict:
    """The closed loops' runs of every fold, per axis, in the shape of one report's ``closed_loop``
    (what :func:`~.figures.plot_stop_agreement` draws)."""
    out: dict = {}
    for axis in AXES:
        loops = [r["closed_loop"][axis] for r in reports if axis in r.get("closed_loop", {})]
        runs = [run for loop in loops for run in loop.get("per_run", [])]
        if runs:
            out[axis] = {"max_angle_deg": max(loop["max_angle_deg"] for loop in loops), "per_run": runs,
                         "anfis": {"stop_agreement": sum(r["stop_agree"] for r in runs) / len(runs)}}
    return out


def write_summary(sweep_dir: Path) -> Path | None:
    """Gather the sweep's reports into ``summary.md`` / ``summary.json``; returns the markdown path."""
    reports = _reports(sweep_dir)
    if not reports:
        log.warning("no report.json under %s: no fold summary", sweep_dir)
        return None
    data, md = summarize_folds(reports)
    merged = merged_stops(reports)
    if merged:
        from .figures import plot_stop_agreement

        plot_stop_agreement(merged, Path(sweep_dir) / "stop_agreement.png")
        md += "\n![where each planner stopped, every held-out run of every fold](stop_agreement.png)\n"
    if any("anfis_ratio" in r or "analytical_ratio" in r for r in data["rows"]):
        from .figures import plot_fold_physics

        plot_fold_physics(data["rows"], Path(sweep_dir) / "physics_folds.png", RATIO_BANDS)
        md += ("\n![the held-out object's rotation over the commanded one, every fold, per friction]"
               "(physics_folds.png)\n")
    write_json(Path(sweep_dir) / "summary.json", data)
    path = write_text(Path(sweep_dir) / "summary.md", md)
    log.info("fold summary: %s", path)
    return path


class FoldSummary(Callback):
    """Hydra callback: when a multirun ends, the summary of its jobs' reports."""

    def on_multirun_end(self, config, **kwargs: Any) -> None:
        path = write_summary(Path(config.hydra.sweep.dir))
        if path is not None:
            print(path.read_text())


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m anfis_torch.training.folds", description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep_dir", type=Path, help="a multirun directory (one sub-folder with report.json per fold)")
    args = ap.parse_args(argv)
    path = write_summary(args.sweep_dir)
    if path is None:
        print(f"no report.json under {args.sweep_dir}")
        return 1
    print(path.read_text())
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
