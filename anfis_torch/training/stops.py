"""Where the learned planner stops, chosen on the validation sequences of the training objects.

The learned planner stops where the analytical planner's checks, run on its own
predictions (:class:`~anfis_torch.planning.Feasibility`), refuse the next step. Two
of its thresholds have no counterpart the analytical planner could lend:

* the IK residual: the analytical planner refuses a target its IK cannot reach
  within 0.1 mm; the learned planner can only compare its predicted fingertip with
  the fingertip of its predicted joints, a distance that also holds the learned
  IK's own error (0.1-1 mm inside the workspace, more on an unseen object);
* the fingertip cap: the contact must stay within ``cap_deg`` of the pad axis, and
  the learned planner judges it about its *learned* contact normals, whose error
  (5-15 deg) shifts the step where the cap is crossed.

So both are chosen like any other model setting: on the validation sequences of the
training objects (never the held-out object), whose analytical stops the data set
records (``seq_steps``). Each candidate pair is scored by how many validation runs
stop within ``stop_tol_deg`` of the analytical stop (then by the mean distance of
the stops); the first best in the candidates' order wins.

The predictions do not depend on the checks, so each validation run is rolled out
once without them, and every candidate's checks run batched on all of its states:
the stop of a run is its first refused state (:func:`first_refusal`), exactly where
:func:`~.evaluation.rollout_learned` with the same checks stops (tested).

Shapes: B runs, T steps, F fingers, J joints.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch
from torch import Tensor

from ..data.dataset import Dataset
from ..hand import AllegroHand
from ..planning import ANFISPlanner, AnalyticalSettings, Feasibility
from .evaluation import rollout_learned

__all__ = ["calibrate_stops", "feasibility_of", "first_refusal", "free_rollout", "stop_distances", "validation_runs",
           "validation_states"]


@torch.no_grad()
def free_rollout(planner: ANFISPlanner, hand: AllegroHand, p0: Tensor, axis: int, sense: int,
                 n: int) -> tuple[Tensor, Tensor, Tensor]:
    """``n`` steps of the learned planner from ``p0 (B, F, 3)`` without its checks
    (:func:`~.evaluation.rollout_learned` with the checks switched off).

    Returns:
        the predicted states of every step: fingertips ``(B, n, F, 3)``, joints ``(B, n, F, J)``
        and contact normals ``(B, n, F, 3)`` (step ``k`` is what :meth:`ANFISPlanner.plan`
        returns for the fingertips after ``k`` steps).
    """
    checks = planner.feasibility
    planner.feasibility = Feasibility(None, dtype=planner.input_lower.dtype)
    try:
        run = rollout_learned(planner, hand, p0, axis, sense, n)
    finally:
        planner.feasibility = checks
    dt = planner.input_lower.dtype
    return run.fed_back[:, 1:].to(dt), run.joints[:, 1:].to(dt), run.normals[:, 1:].to(dt)


def first_refusal(feasibility: Feasibility, tips: Tensor, joints: Tensor, normals: Tensor) -> Tensor:
    """Steps taken before the first state ``feasibility`` refuses: ``(B, T, ...) -> (B,)`` int64
    (``T`` where it refuses none)."""
    b, t = tips.shape[:2]
    codes = feasibility(tips.reshape(b * t, 3, 3), joints.reshape(b * t, 3, -1),
                        normals.reshape(b * t, 3, 3)).reshape(b, t)
    refused = codes != 0
    first = torch.argmax(refused.to(torch.int64), dim=1)
    return torch.where(refused.any(1), first, torch.full_like(first, t))


def validation_runs(val: Dataset, max_angle_deg: Sequence[float], step_deg: float) -> List[dict]:
    """The validation sequences grouped by axis: ``[{"axis", "n" (steps to roll out), "p0" (B, F, 3),
    "ref" (B, 2) the analytical stop in steps for sense +1 and -1}, ...]``."""
    seqs = np.unique(val.sequence)
    data_max = val.metadata.get("settings", {}).get("planner", {}).get("max_angle_deg", max_angle_deg)
    out = []
    for axis in range(3):
        sel = seqs[val.seq_axis[seqs] == axis]
        if not len(sel):
            continue
        # a stop beyond the data set's own largest rotation is unknown: compare up to the smaller one
        n = int(math.floor(min(float(max_angle_deg[axis]), float(data_max[axis])) / step_deg + 1e-9))
        out.append({"axis": axis, "n": n, "p0": torch.as_tensor(val.seq_p0[sel]),
                    "ref": torch.as_tensor(np.minimum(val.seq_steps[sel], n))})  # (B, 2): sense +1, -1
    return out


def validation_states(planner: ANFISPlanner, hand: AllegroHand, groups: Sequence[dict]) -> List[tuple]:
    """Every run of :func:`validation_runs`'s ``groups``, rolled out once without the checks:
    ``[((tips, joints, normals) of :func:`free_rollout`, ref (B,) the analytical stop in steps), ...]``,
    per group sense +1 then -1."""
    return [(free_rollout(planner, hand, g["p0"], g["axis"], sense, g["n"]), g["ref"][:, i])
            for g in groups for i, sense in enumerate((1, -1))]


def stop_distances(feasibility: Feasibility, states: Sequence[tuple]) -> List[int]:
    """Steps between where ``feasibility`` stops each run of ``states`` (:func:`validation_states`'s
    shape) and its analytical stop, all runs in order."""
    out: List[int] = []
    for (tips, joints, normals), ref in states:
        out += (first_refusal(feasibility, tips, joints, normals) - ref).abs().tolist()
    return out


def calibrate_stops(planner: ANFISPlanner, hand: AllegroHand, val: Optional[Dataset],
                    settings: AnalyticalSettings, residual_tol_mm: Sequence[float], cap_deg: Sequence[float],
                    max_angle_deg: Sequence[float], stop_tol_deg: float = 1.0) -> dict:
    """Choose the learned planner's IK-residual tolerance and fingertip cap on validation runs.

    Args:
        planner: the trained planner (only its predictions are used; the caller installs the
            chosen checks, :func:`feasibility_of`).
        val: validation samples of the training objects (their sequences' start grasps and the
            analytical stops are in the sequence table); ``None`` or empty: nothing to choose on.
        settings: the analytical planner's settings (every other threshold).
        residual_tol_mm, cap_deg: the candidates (each combination is tried, in this order).
        max_angle_deg: (3,) largest rotation per axis; stop_tol_deg: a stop agrees within this.

    Returns:
        ``{"residual_tol_mm", "cap_deg", "agreement", "runs", "candidates": [...], "data"}``; without
        validation runs, the first candidates and ``"data": "none"``.
    """
    step = float(settings.step_deg)
    tol_steps = stop_tol_deg / step + 1e-9
    groups = validation_runs(val, max_angle_deg, step) if val is not None and len(val) else []
    if not groups:
        return {"residual_tol_mm": float(residual_tol_mm[0]), "cap_deg": float(cap_deg[0]), "agreement": None,
                "runs": 0, "candidates": [], "data": "none"}
    states = validation_states(planner, hand, groups)
    dtype = planner.input_lower.dtype
    rows = []
    for tol in residual_tol_mm:
        for cap in cap_deg:
            feas = Feasibility(hand, dataclasses.replace(settings, cap_deg=float(cap)), residual_tol=float(tol) / 1000.0,
                               dtype=dtype)
            d = stop_distances(feas, states)
            agree, err = [x <= tol_steps for x in d], [float(x) * step for x in d]
            rows.append({"residual_tol_mm": float(tol), "cap_deg": float(cap),
                         "agreement": sum(agree) / len(agree), "mean_stop_error_deg": sum(err) / len(err)})
    best = max(rows, key=lambda r: (r["agreement"], -r["mean_stop_error_deg"]))  # first of the best on ties
    return {"residual_tol_mm": best["residual_tol_mm"], "cap_deg": best["cap_deg"], "agreement": best["agreement"],
            "mean_stop_error_deg": best["mean_stop_error_deg"], "runs": len(agree), "candidates": rows,
            "data": "validation sequences of the training objects"}


def feasibility_of(choice: Dict[str, object], hand: AllegroHand, settings: AnalyticalSettings,
                   dtype: torch.dtype) -> Feasibility:
    """The checks of a :func:`calibrate_stops` choice."""
    return Feasibility(hand, dataclasses.replace(settings, cap_deg=float(choice["cap_deg"])),
                       residual_tol=float(choice["residual_tol_mm"]) / 1000.0, dtype=dtype)

