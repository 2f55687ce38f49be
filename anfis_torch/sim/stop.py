"""The analytical planner's physics stop: a data-set run ends before the simulated object is lost.

The analytical planner checks each step's kinematics (joint limits, the friction cone, the IK
residual, the contacts on the fingertips, ...). None of its checks sees what MuJoCo's soft-finger
contacts do when a contact spins about its normal, which costs friction the cone check does not
count (``docs/folds.md``, "The drops at mu = 0.7 about Z"): at the low end of the friction band
the planner is designed for, a few of its runs about Z lose the object although every check held.

The data generator knows the object, so it can ask the simulator (the real hand never could): it
executes each run's joint trajectory in MuJoCo (:class:`~.rollout.PhysicsRollout`, every setting
the default one but the sliding friction, ``PhysicsStopSettings.sliding``, and the palm
orientation, each of ``PhysicsStopSettings.gravity`` in turn) and, where the object
is lost, ends the run ``margin_deg`` before the step at which the loss was detected. The shortened
run is executed again, and shortened again while it still loses the object (at most ``rounds``
times; a run that never holds keeps no step). The data set records such a run's stop as
:attr:`~anfis_torch.planning.StopReason.PHYSICS`; the evaluation's analytical planner stops where
the data set's did (:func:`anfis_torch.training.evaluation.closed_loop`).

Shapes: B runs, T steps, F fingers, J joints.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np
import torch

from ..data.generator import PhysicsStopSettings
from ..data.objects import ObjectSpec
from .grasp import SettledGrasp, StartGrasp
from .rollout import PhysicsRollout
from .settings import PhysicsSettings

__all__ = ["PhysicsStopSettings", "held_steps", "physics_stops"]


def held_steps(sim: PhysicsRollout, settled: SettledGrasp, joints: np.ndarray, normals: np.ndarray | None, n_steps: int,
               axis: int, sense: int, step_deg: float, settings: PhysicsStopSettings) -> int:
    """How many of a run's first ``n_steps`` steps the physics lets it keep.

    Args:
        sim: the physics of the run's object (its contact settings those of ``settled``).
        settled: the run's start grasp, settled by ``sim.settle``.
        joints: (T+1, F, J) the run's joint trajectory, row 0 the start grasp; normals: (T+1, F, 3) its
            contact normals (the squeeze's direction; None: the settled grasp's, turned with the command);
            n_steps: its accepted steps (<= T).
        axis: 0, 1, 2; sense: +1 / -1; step_deg: the commanded angle per step.

    Returns:
        ``n_steps`` when the object stays in the hand over the whole run; else what is left after
        cutting the run ``margin_deg`` before each loss found, once it holds (0 when it still lost
        the object in the ``rounds``-th execution).
    """
    if sense not in (1, -1):
        raise ValueError(f"expected sense +1 or -1, got {sense}")
    margin = int(np.ceil(settings.margin_deg / step_deg - 1e-9))
    k = int(n_steps)
    for _ in range(settings.rounds):
        if k <= 0:
            return 0
        commanded = sense * step_deg * np.arange(k + 1)  # (k+1,)
        res = sim.rotate(settled, joints[: k + 1], commanded, axis, normals=None if normals is None else normals[: k + 1])
        if not res.dropped:
            return k
        k = min(k - 1, res.steps_run - margin)  # at least one step shorter
    return 0


def physics_stops(objects: Sequence[ObjectSpec], grasps: Sequence[StartGrasp], run_grasp: Sequence[int],
                  joints: torch.Tensor, normals: torch.Tensor | None, n_steps: torch.Tensor, axis: Sequence[int],
                  sense: Sequence[int], step_deg: float, settings: PhysicsStopSettings,
                  progress: bool = False) -> torch.Tensor:
    """The steps each run keeps (:func:`held_steps`), every grasp settled once for all its runs.

    Args:
        objects: the object of each grasp; grasps: the start grasps (G of them).
        run_grasp: (B,) the grasp each run starts from; joints: (B, T+1, F, J), normals: (B, T+1, F, 3)
            the runs (rows past a run's stop are not read; normals None: the rigid model's runs, squeezed
            along the settled grasp's normals); n_steps: (B,) their accepted steps;
            axis, sense: (B,) each run's axis and sense.
        settings: the stop's settings (``enabled`` is the caller's to check).
        progress: a tqdm bar on a tty.

    Returns:
        (B,) int64 steps kept, each <= ``n_steps``.
    """
    import sys

    from tqdm.auto import tqdm

    b = len(run_grasp)
    nb = b if normals is None else normals.shape[0]
    if not (len(axis) == len(sense) == b == joints.shape[0] == nb == n_steps.shape[0]):
        raise ValueError(f"expected B runs in run_grasp, joints, normals, n_steps, axis and sense, got {len(run_grasp)}, "
                         f"{joints.shape[0]}, {nb}, {n_steps.shape[0]}, {len(axis)} and {len(sense)}")
    if len(objects) != len(grasps):
        raise ValueError(f"expected one object per grasp, got {len(objects)} objects for {len(grasps)} grasps")
    # one physics per orientation, made first: a bad orientation name fails before any simulation
    physics = [replace(PhysicsSettings(), gravity=name).with_contact(sliding=float(settings.sliding))
               for name in settings.gravity]
    q = joints.double().cpu().numpy()
    nrm = None if normals is None else normals.double().cpu().numpy()
    kept = n_steps.clone().to(torch.int64)
    by_grasp: dict[int, list[int]] = {}
    for i, g in enumerate(run_grasp):
        if int(n_steps[i]) > 0:
            by_grasp.setdefault(int(g), []).append(i)
    bar = tqdm(total=len(physics) * sum(map(len, by_grasp.values())), desc="physics stop", leave=False,
               disable=not (progress and sys.stderr.isatty()))
    # a run keeps what holds in every orientation (a prefix of a run that held holds as well)
    for ps in physics:
        sims: dict[ObjectSpec, PhysicsRollout] = {}
        for g, runs in by_grasp.items():
            sim = sims.get(objects[g])
            if sim is None:  # one compiled scene per object and orientation
                sim = sims[objects[g]] = PhysicsRollout(objects[g], ps)
            settled = None
            for i in runs:
                if int(kept[i]) > 0:
                    if settled is None:
                        settled = sim.settle(grasps[g])
                    n_i = None if nrm is None else nrm[i]
                    kept[i] = held_steps(sim, settled, q[i], n_i, int(kept[i]), int(axis[i]), int(sense[i]), step_deg,
                                         settings)
                bar.update(1)
    bar.close()
    return kept
