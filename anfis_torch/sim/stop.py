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
from typing import Callable, Sequence

import numpy as np
import torch

from ..data.generator import PhysicsStopSettings
from ..data.objects import ObjectSpec
from .grasp import SettledGrasp, StartGrasp
from .rollout import PhysicsRollout
from .settings import PhysicsSettings

__all__ = ["PARALLEL_MIN_GRASPS", "PhysicsStopSettings", "default_workers", "held_steps", "physics_stops"]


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


#: grasps below which :func:`physics_stops` with ``workers=None`` runs in this process: a worker's
#: start costs 2-4 s (torch and MuJoCo load, the hand model builds), the stop about 0.1 s a run
PARALLEL_MIN_GRASPS = 24


def default_workers(n_grasps: int) -> int:
    """Worker processes for the physics stop of ``n_grasps`` grasps: the cores other processes
    leave free (:func:`~anfis_torch.threads.free_cores`), 1 for fewer than
    :data:`PARALLEL_MIN_GRASPS` grasps or where there is no interpreter to start (an embedded Python)."""
    import sys

    from ..threads import free_cores

    if n_grasps < PARALLEL_MIN_GRASPS or not sys.executable:
        return 1
    return max(1, min(free_cores(), n_grasps))


def _grasp_stops(physics: Sequence[PhysicsSettings], items: Sequence[tuple], step_deg: float,
                 settings: PhysicsStopSettings, done: Callable[[], object]) -> list[list[int]]:
    """The steps kept by the runs of some grasps, each grasp in every orientation in turn.

    ``items``: ``(object, grasp, [(joints (T+1, F, J), normals (T+1, F, 3) | None, n_steps, axis,
    sense), ...])`` per grasp; ``done`` is called after each grasp (a progress bar, a worker's
    line); returns the kept steps of each grasp's runs, in order."""
    sims: dict = {}  # one compiled scene per object and orientation
    out = []
    for obj, grasp, runs in items:
        kept = [int(r[2]) for r in runs]
        for ps in physics:
            sim = sims.get((obj, ps))
            if sim is None:
                sim = sims[(obj, ps)] = PhysicsRollout(obj, ps)
            settled = None
            for j, (q, nrm, _, axis, sense) in enumerate(runs):
                if kept[j] > 0:
                    if settled is None:
                        settled = sim.settle(grasp)
                    kept[j] = held_steps(sim, settled, q, nrm, kept[j], axis, sense, step_deg, settings)
        out.append(kept)
        done()
    return out


def _count_lines(stream, bar) -> None:
    """One step of ``bar`` per line a worker prints, until it closes its output."""
    for _ in stream:
        bar.update(1)


def _in_workers(physics: Sequence[PhysicsSettings], items: list, step_deg: float, settings: PhysicsStopSettings,
                n_workers: int, bar) -> list[list[int]]:
    """:func:`_grasp_stops` of ``items`` in ``n_workers`` fresh interpreters
    (``python -m anfis_torch.sim.stop_worker``), grasp ``k`` in worker ``k % n_workers``.

    Fresh interpreters rather than :mod:`multiprocessing`: a spawned child runs the caller's main
    module again (a script without the ``__main__`` guard would start it over), and a forked one
    inherits the parent's OpenMP and MuJoCo state.  Each worker reports a line per grasp (the
    progress bar) and writes its results to a file; one that fails raises with its stderr."""
    import os
    import pickle
    import subprocess
    import sys
    import tempfile
    import threading
    from pathlib import Path

    import anfis_torch

    env = dict(os.environ, OMP_NUM_THREADS="1")
    root = str(Path(anfis_torch.__file__).resolve().parent.parent)  # the workers import this very package
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])
    with tempfile.TemporaryDirectory(prefix="anfis_physics_stop_") as tmp:
        procs, pumps = [], []
        try:
            for w in range(n_workers):
                src, dst, err = (Path(tmp) / f"{name}{w}" for name in ("in", "out", "err"))
                src.write_bytes(pickle.dumps((list(physics), items[w::n_workers], float(step_deg), settings)))
                with open(err, "wb") as fe:
                    proc = subprocess.Popen([sys.executable, "-m", "anfis_torch.sim.stop_worker", str(src), str(dst)],
                                            stdout=subprocess.PIPE, stderr=fe, env=env)
                procs.append((proc, dst, err))
                pump = threading.Thread(target=_count_lines, args=(proc.stdout, bar), daemon=True)
                pump.start()
                pumps.append(pump)
            for (proc, dst, err), pump in zip(procs, pumps):
                code = proc.wait()
                pump.join()
                if code != 0 or not dst.is_file():
                    tail = err.read_text(errors="replace")[-2000:]
                    raise RuntimeError(f"expected the physics stop's worker to finish, got exit status {code}:\n{tail}")
            parts = [pickle.loads(dst.read_bytes()) for _, dst, _ in procs]
        finally:  # a worker that failed, or an interrupt here: none of them runs on
            for proc, _, _ in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
                proc.stdout.close()
    results: list[list[int]] = [[] for _ in items]
    for w, part in enumerate(parts):
        for k, res in zip(range(w, len(items), n_workers), part):
            results[k] = res
    return results


def physics_stops(objects: Sequence[ObjectSpec], grasps: Sequence[StartGrasp], run_grasp: Sequence[int],
                  joints: torch.Tensor, normals: torch.Tensor | None, n_steps: torch.Tensor, axis: Sequence[int],
                  sense: Sequence[int], step_deg: float, settings: PhysicsStopSettings,
                  progress: bool = False, workers: int | None = 1) -> torch.Tensor:
    """The steps each run keeps (:func:`held_steps`), every grasp settled once for all its runs.

    Args:
        objects: the object of each grasp; grasps: the start grasps (G of them).
        run_grasp: (B,) the grasp each run starts from; joints: (B, T+1, F, J), normals: (B, T+1, F, 3)
            the runs (rows past a run's stop are not read; normals None: the rigid model's runs, squeezed
            along the settled grasp's normals); n_steps: (B,) their accepted steps;
            axis, sense: (B,) each run's axis and sense.
        settings: the stop's settings (``enabled`` is the caller's to check).
        progress: a tqdm bar on a tty.
        workers: processes that share the grasps (``None``: :func:`default_workers`; more than one: worker
            interpreters, :func:`_in_workers`). Every grasp is simulated from its own settled state, so the
            result does not hang on the split (tested).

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
    if workers is not None and (isinstance(workers, bool) or int(workers) != workers or workers < 1):
        raise ValueError(f"expected workers >= 1 or None, got {workers!r}")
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
    # a run keeps what holds in every orientation (a prefix of a run that held holds as well)
    items = [(objects[g], grasps[g], [(q[i], None if nrm is None else nrm[i], int(n_steps[i]), int(axis[i]), int(sense[i]))
                                      for i in runs]) for g, runs in by_grasp.items()]
    index = list(by_grasp.values())
    n_workers = default_workers(len(items)) if workers is None else min(int(workers), max(1, len(items)))
    bar = tqdm(total=len(items), desc="physics stop", unit="grasp", leave=False,
               disable=not (progress and sys.stderr.isatty()))
    if n_workers == 1:
        results = _grasp_stops(physics, items, step_deg, settings, lambda: bar.update(1))
    else:
        results = _in_workers(physics, items, step_deg, settings, n_workers, bar)
    bar.close()
    for runs, res in zip(index, results):
        for i, k in zip(runs, res):
            kept[i] = k
    return kept
