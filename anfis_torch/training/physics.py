"""The run's physics check: both planners turn the held-out object in MuJoCo (``report.json`` ``physics``).

For each axis, the first ``grasps_per_axis`` start grasps of the held-out object
rotate forward (sense +1) up to ``max_angle_deg`` of the axis (the paper's 35,
18, 60 deg), or until the planner stops: the analytical planner at its first
infeasible step; the ANFIS planner has no stop and runs to the maximum. Each
planner makes its joint trajectory kinematically (the ANFIS planner feeding back
its own predicted fingertips, as in the closed loop), then
:mod:`anfis_torch.sim` executes it on the hand holding the object.

Shapes: B grasps, T steps, F fingers, J joints.
"""

from __future__ import annotations

import time
from typing import Any, Mapping

import numpy as np
import torch

from ..data.dataset import Dataset
from ..hand import AllegroHand
from ..planning import ANFISPlanner, AnalyticalPlanner
from ..sim import PhysicsRollout, PhysicsSettings, PlannedRotation, RotationResult, dataset_object, run_plans, summarize
from .evaluation import _rollout_anfis

__all__ = ["EVALUATION_KEYS", "physics_check", "plan_rotations"]

#: Keys of the ``physics`` config group that steer this evaluation (the rest are PhysicsSettings).
EVALUATION_KEYS = ("enabled", "grasps_per_axis", "max_angle_deg")


def plan_rotations(planner: ANFISPlanner, analytical: AnalyticalPlanner, hand: AllegroHand, dataset: Dataset,
                   test_object: str | int, grasps_per_axis: int, max_angle_deg: tuple[float, float, float],
                   step_deg: float = 0.5) -> list[PlannedRotation]:  # fmt: skip
    """Both planners' forward rotations from the held-out object's start grasps, per axis.

    Returns:
        PlannedRotation per (axis, grasp, planner): ANFIS to the maximum, analytical to its stop.
    """
    g = dataset.initial_grasps(test_object)
    plans: list[PlannedRotation] = []
    for axis in range(3):
        rows = np.nonzero(g.axis == axis)[0][:grasps_per_axis]
        if rows.size == 0:
            continue
        n = int(round(max_angle_deg[axis] / step_deg))
        p0, q0 = torch.as_tensor(g.p0[rows]), torch.as_tensor(g.q0[rows])  # (B, F, 3), (B, F, J)
        learned = _rollout_anfis(planner, hand, p0, q0, axis, [1] * n)  # joints (B, T+1, F, J)
        ref = analytical.rollout(p0, q0, axis, 1, max_steps=n)  # q (B, T'+1, F, J), n_steps (B,)
        commanded = np.arange(n + 1) * step_deg  # (T+1,)
        for b, row in enumerate(rows):
            seq = int(g.sequence[row])
            plans.append(PlannedRotation("anfis", axis, seq, learned.joints[b].numpy(), commanded))
            k = int(ref.n_steps[b])
            plans.append(PlannedRotation("analytical", axis, seq, ref.q[b, : k + 1].numpy(), commanded[: k + 1]))
    return plans


def physics_check(cfg: Mapping[str, Any], planner: ANFISPlanner, analytical: AnalyticalPlanner, hand: AllegroHand,
                  dataset: Dataset, test_object: str | int,
                  progress: bool = False) -> tuple[dict, list[PlannedRotation], list[RotationResult]]:  # fmt: skip
    """The ``physics`` block of the report: settings, per-axis-and-planner numbers, timing.

    Args:
        cfg: the ``physics`` config group (``configs/physics/default.yaml``).

    Returns:
        (report block, plans, results) -- the last two for the figure.
    """
    settings = PhysicsSettings.from_mapping(cfg, ignore=EVALUATION_KEYS)
    t0 = time.perf_counter()
    obj = dataset_object(dataset, test_object)
    plans = plan_rotations(planner, analytical, hand, dataset, test_object, int(cfg["grasps_per_axis"]),
                           tuple(float(v) for v in cfg["max_angle_deg"]), analytical.settings.step_deg)  # fmt: skip
    t_plan = time.perf_counter() - t0
    sim = PhysicsRollout(obj, settings, hand)
    results = run_plans(sim, dataset, plans, progress=progress)
    settles = len({p.sequence for p in plans})
    simulated = sum(r.steps_run for r in results) * settings.step_s + settles * (settings.grasp.close_s + settings.grasp.settle_s)
    block = {
        **summarize(plans, results),  # "X", "Y", "Z" -> planner -> numbers
        "object": obj.name,
        "settings": settings.to_dict(),
        "seconds": {"planning": t_plan, "physics": time.perf_counter() - t0 - t_plan, "simulated": simulated},
    }
    return block, plans, results
