"""Physics evaluation of planners: many planned rotations from data-set start grasps, summarised.

A planner hands over :class:`PlannedRotation` s (its joint trajectory from one
start grasp about one axis, made kinematically); :func:`run_plans` settles
each start grasp once and executes every planner's rotation from that same
settled state; :func:`summarize` gives the report's numbers per axis and
planner (means over the grasps, and every grasp's own values).

Shapes: T commanded steps, F fingers, J joints.
"""

from __future__ import annotations

import math
import sys
from collections import defaultdict
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from ..data.dataset import Dataset
from ..data.objects import ObjectSpec
from .grasp import StartGrasp
from .rollout import PhysicsRollout, RotationResult
from .settings import ContactSettings

__all__ = ["AXIS_NAMES", "PlannedRotation", "dataset_object", "run_plans", "summarize"]

AXIS_NAMES: tuple[str, ...] = ("X", "Y", "Z")
_MEAN_KEYS = ("commanded_deg", "object_deg", "off_axis_deg", "translation_mm", "slip_mm", "contact_lost_steps",
              "link_contact_steps")


@dataclass(frozen=True)
class PlannedRotation:
    """One planner's rotation from one data-set start grasp.

    Attributes:
        planner: its name (e.g. ``anfis``, ``analytical``); axis: 0, 1, 2; sequence: data-set sequence
        of the start grasp; joints: (T+1, F, J), row 0 the start grasp; commanded_deg: (T+1,);
        normals: (T+1, F, 3) the planner's contact normals, the squeeze's direction (``None``: the
        settled grasp's, turned by the commanded angle).
    """

    planner: str
    axis: int
    sequence: int
    joints: np.ndarray
    commanded_deg: np.ndarray
    normals: np.ndarray | None = None


def dataset_object(dataset: Dataset, obj: str | int) -> ObjectSpec:
    """The object a data set used (:meth:`Dataset.object_spec`: its metadata, else the default of that name)."""
    return dataset.object_spec(obj)


def run_plans(
    sim: PhysicsRollout,
    dataset: Dataset,
    plans: Sequence[PlannedRotation],
    contact: ContactSettings | None = None,
    progress: bool = False,
) -> list[RotationResult]:
    """Execute every plan (in order); plans sharing a start grasp start from one settled state.

    Args:
        sim: the physics of the plans' object; dataset: supplies the start grasps; plans: the rotations;
        contact: contact settings for all of them (default the simulator's); progress: a tqdm bar on a tty.

    Returns:
        One RotationResult per plan.
    """
    from tqdm.auto import tqdm

    by_seq: dict[int, list[int]] = defaultdict(list)
    for i, p in enumerate(plans):
        by_seq[p.sequence].append(i)
    out: list[RotationResult | None] = [None] * len(plans)
    bar = tqdm(total=len(plans), desc="physics", disable=not (progress and sys.stderr.isatty()), leave=False)
    for seq, idx in by_seq.items():
        settled = sim.settle(StartGrasp.from_dataset(dataset, seq), contact)
        for i in idx:
            p = plans[i]
            out[i] = sim.rotate(settled, p.joints, p.commanded_deg, p.axis, normals=p.normals)
            bar.update(1)
    bar.close()
    return out  # type: ignore[return-value]


def _json_number(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def summarize(plans: Iterable[PlannedRotation], results: Iterable[RotationResult]) -> dict:
    """Per axis (``X``, ``Y``, ``Z``) and planner: means over the grasps, counts, and each grasp's values.

    Angles count in the commanded sense (a backward run's ``-10 -> -9`` is ``10 -> 9``).
    ``dropped`` counts the grasps that dropped the object; ``ratio`` is the object's rotation over
    the commanded one summed over the grasps (each grasp weighs by its commanded angle, so a
    grasp the planner stopped after a degree does not swing it; ``None`` if none moved), and
    ``ratio_min`` the smallest grasp ratio among the grasps commanded 5 deg or more;
    ``link_contact_grasps`` counts the grasps in which a finger link other than a fingertip touched
    the object (``link_contact_steps``: the 0.5 deg steps it did, per grasp and as a mean).
    """
    groups: dict[tuple[int, str], list[dict]] = defaultdict(list)
    for p, r in zip(plans, results):
        m = r.metrics()
        m["sequence"] = int(p.sequence)
        groups[(p.axis, p.planner)].append(m)
    out: dict = {}
    for (axis, planner), rows in sorted(groups.items()):
        agg: dict = {}
        # both senses together: angles in the commanded sense (a backward run's -10 -> -9 counts as 10 -> 9)
        signed = [dict(r, commanded_deg=abs(r["commanded_deg"]),
                       object_deg=r["object_deg"] * (1.0 if r["commanded_deg"] >= 0 else -1.0)) for r in rows]
        for k in _MEAN_KEYS:
            vals = [r[k] for r in signed if r[k] is not None and math.isfinite(r[k])]
            agg[k] = _json_number(float(np.mean(vals))) if vals else None
        moved = [r for r in signed if r["commanded_deg"] > 0]
        total = sum(r["commanded_deg"] for r in moved)
        agg["ratio"] = _json_number(sum(r["object_deg"] for r in moved) / total) if total > 0 else None
        big = [r["object_deg"] / r["commanded_deg"] for r in signed if r["commanded_deg"] >= 5.0]
        agg["ratio_min"] = _json_number(float(min(big))) if big else None
        agg["dropped"] = int(sum(r["dropped"] for r in rows))
        agg["link_contact_grasps"] = int(sum(r["link_contact_steps"] > 0 for r in rows))
        agg["grasps"] = len(rows)
        agg["per_grasp"] = [{k: (_json_number(v) if isinstance(v, float) else v) for k, v in r.items()} for r in rows]
        out.setdefault(AXIS_NAMES[axis], {})[planner] = agg
    return out
