"""Generate the rotation data set with the analytical planner (command line: ``generate.py``).

For each object: 5 varied initial tripod grasps per axis (X, Y, Z), each rotated
forward (sense +1) and backward (sense -1) from the initial grasp until theta_max
of the axis or a failed check; the same for each procedural extra object
(``GeneratorSettings.family``, none by default). All 4 x 15 x 2 = 120 runs (and 30 per
extra object) go through the planner as one batch; then each run is executed in MuJoCo and ends before the simulated object
is lost (:mod:`anfis_torch.sim.stop`, ``GeneratorSettings.physics_stop``).

Shapes: N samples, B runs, T steps, F fingers, J joints.
"""

from __future__ import annotations

import importlib.metadata
import platform
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from ..hand import AllegroHand
from ..threads import intra_op_threads
from ..planning.analytical import AnalyticalPlanner, AnalyticalSettings, StopReason
from ..planning.contact import Objects
from .dataset import SENSES, Dataset
from .objects import (DEFAULT_OBJECTS, EXTRA_PREFIX, GraspSamplerSettings, ObjectFamily, ObjectSpec, family_candidates,
                      is_extra_object, sample_grasps)

__all__ = ["GENERATOR_VERSION", "GeneratorSettings", "PhysicsStopSettings", "generate_dataset"]

#: Bumped whenever the same settings and seed give other data (a fix in the planner or the
#: physics stop); part of the data cache's key, so a cached data set of older code is not reused.
#: 2: the rolling step independent of its batch, and the physics stop.
GENERATOR_VERSION: int = 2


@dataclass(frozen=True)
class PhysicsStopSettings:
    """The analytical planner's physics stop (:mod:`anfis_torch.sim.stop`): each run is executed in
    MuJoCo and ends before the simulated object is lost.

    Attributes:
        enabled: run the check (off: the runs end at the planner's kinematic checks only).
        sliding: the sliding friction of the check (the low end of the band the planner is designed
            for; every other physics setting is ``PhysicsSettings()``'s).
        margin_deg: a run that loses the object ends this far before the step the loss was found at.
        rounds: how often a run is shortened and executed again before it keeps no step.
        gravity: the palm orientations the check runs in (names of
            :data:`anfis_torch.sim.settings.PALM_ORIENTATIONS`); a run keeps what holds in all of them.
    """

    enabled: bool = True
    sliding: float = 0.7
    margin_deg: float = 3.0
    rounds: int = 4
    gravity: tuple[str, ...] = ("palm_up",)

    def __post_init__(self) -> None:
        if not (self.sliding > 0 and self.margin_deg >= 0 and self.rounds >= 1):
            raise ValueError(f"expected sliding > 0, margin_deg >= 0 and rounds >= 1, got {self.sliding}, "
                             f"{self.margin_deg} and {self.rounds}")
        object.__setattr__(self, "gravity", tuple(str(g) for g in self.gravity))
        if not self.gravity:
            raise ValueError("expected at least one palm orientation for the physics stop, got none")


@dataclass(frozen=True)
class GeneratorSettings:
    """What to generate.

    Attributes:
        objects: the grasped objects.
        sequences_per_axis: initial grasps per object and axis (paper: 5).
        planner: planner settings (step, theta_max, pivot, checks, IK).
        grasps: variation of the initial grasps.
        physics_stop: the physics check that ends a run before the simulated object is lost.
        family: procedural training objects added after ``objects`` (default none).
    """

    objects: tuple[ObjectSpec, ...] = DEFAULT_OBJECTS
    sequences_per_axis: int = 5
    planner: AnalyticalSettings = field(default_factory=AnalyticalSettings)
    grasps: GraspSamplerSettings = field(default_factory=GraspSamplerSettings)
    physics_stop: PhysicsStopSettings = field(default_factory=PhysicsStopSettings)
    family: ObjectFamily = field(default_factory=ObjectFamily)

    def __post_init__(self) -> None:
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names) or any(map(is_extra_object, names)):
            raise ValueError(f"expected distinct object names, none starting with {EXTRA_PREFIX!r} (the family's), got {names}")

    def to_dict(self) -> dict:
        return asdict(self)


def _versions() -> dict:
    out = {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__}
    for dist in ("pytorch_kinematics", "anfis-torch"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def generate_dataset(
    settings: GeneratorSettings | None = None,
    seed: int = 0,
    hand: AllegroHand | None = None,
    progress: bool = False,
    workers: int | None = None,
) -> Dataset:
    """Run the analytical planner over every object, axis, initial grasp and sense.

    Deterministic for a seed (torch CPU generator per object; float64).  Runs on one intra-op
    thread: the planner's ops are small (a few 3x3 and 4x4 systems per fingertip), and on a
    shared 2-core machine a second OpenMP thread made them 2.7x slower (measured).

    Args:
        settings: what to generate (default ``GeneratorSettings()``: 4 objects x 15 sequences x 2 senses).
        seed: seed of the grasp sampling.
        hand: hand model (default ``AllegroHand()``).
        progress: tqdm bars on a tty.
        workers: processes the physics stop shares the grasps among (``None``: the free cores, one for
            a small data set: :func:`anfis_torch.sim.stop.default_workers`); the data do not depend on it.

    Returns:
        The raw (uncleaned) Dataset; ``metadata`` holds settings, seed, versions, counts and timings.

    Raises:
        RuntimeError: no feasible initial grasp among the candidates of some sequence.
        DatasetValueError: the result fails :meth:`Dataset.validate` (a bug, never a quiet bad file).
    """
    with intra_op_threads(1):
        return _generate(settings or GeneratorSettings(), seed, hand or AllegroHand(), progress, workers)


def _generate(settings: GeneratorSettings, seed: int, hand: AllegroHand, progress: bool, workers: int | None) -> Dataset:
    planner = AnalyticalPlanner(hand, settings.planner)
    t0 = time.perf_counter()
    spa = settings.sequences_per_axis
    p0, q0, centre, rot, seq_object, seq_axis = [], [], [], [], [], []
    axes = [a for a in range(3) for _ in range(spa)]
    specs: list[ObjectSpec] = []

    def take(spec: ObjectSpec, g) -> None:
        p0.append(g.p), q0.append(g.q), centre.append(g.centre), rot.append(g.rot)
        seq_object.extend([len(specs)] * (3 * spa))
        seq_axis.extend(axes)
        specs.append(spec)

    for oid, spec in enumerate(settings.objects):
        gen = torch.Generator().manual_seed(int(seed) * 1_000_003 + oid)
        g = sample_grasps(hand, planner, spec, 3 * spa, gen, settings.grasps, axes=axes)
        if not bool(g.found.all()):
            bad = (~g.found).nonzero()[:, 0].tolist()
            raise RuntimeError(
                f"expected a feasible initial grasp for every sequence of {spec.name!r}, "
                f"got none among {settings.grasps.rounds} x {settings.grasps.candidates} candidates for grasps {bad}; "
                "raise candidates or rounds"
            )
        take(spec, g)
    family = settings.family
    n_named, tried = len(specs), 0
    quota = {shape: family.count // len(family.shapes) + (i < family.count % len(family.shapes))
             for i, shape in enumerate(family.shapes)}  # as many of each shape as the count allows
    for j, spec in enumerate(family_candidates(family, seed)):  # the extra objects: candidates without a grasp are passed over
        if quota[spec.shape] == 0:
            continue
        tried += 1
        gen = torch.Generator().manual_seed(int(seed) * 1_000_003 + 1_000 + j)
        g = sample_grasps(hand, planner, spec, 3 * spa, gen, settings.grasps, axes=axes)
        if bool(g.found.all()):
            take(spec, g)
            quota[spec.shape] -= 1
    if len(specs) - n_named < family.count:
        raise RuntimeError(f"expected {family.count} extra objects with a feasible grasp for every sequence, found "
                           f"{len(specs) - n_named} among {tried} candidates (still wanted: {quota}); raise family.attempts "
                           "or change its ranges")
    t_grasps = time.perf_counter() - t0
    p0_s, q0_s = torch.cat(p0), torch.cat(q0)  # (S, F, 3), (S, F, J)
    n_seq = p0_s.shape[0]
    axis_s = torch.tensor(seq_axis)
    # runs in (sequence, sense) order: B = 2 S
    p_b = p0_s.repeat_interleave(2, 0)
    q_b = q0_s.repeat_interleave(2, 0)
    axis_b = axis_s.repeat_interleave(2)
    sense_b = torch.tensor(SENSES).repeat(n_seq)
    t1 = time.perf_counter()
    parts = [specs[o].objects(c[None], r[None]) for o, c, r in zip(seq_object, torch.cat(centre), torch.cat(rot))]
    objects = Objects(*(torch.cat([getattr(x, f) for x in parts]).repeat_interleave(2, 0) for f in ("shape", "size", "centre", "rot")))
    roll = planner.rollout(p_b, q_b, axis_b, sense_b, progress=progress, objects=objects)
    t_rollout = time.perf_counter() - t1
    t_physics, n_workers = 0.0, 0
    if settings.physics_stop.enabled:  # end each run before MuJoCo loses the object (anfis_torch.sim.stop)
        from ..sim.grasp import StartGrasp
        from ..sim.stop import default_workers, physics_stops

        n_workers = default_workers(n_seq) if workers is None else workers
        c_s, r_s = torch.cat(centre).numpy(), torch.cat(rot).numpy()
        grasps = [StartGrasp(q=q0_s[s].numpy(), centre=c_s[s], rot=r_s[s], sequence=s) for s in range(n_seq)]
        kept = physics_stops([specs[o] for o in seq_object], grasps, torch.arange(n_seq).repeat_interleave(2).tolist(),
                             roll.q, roll.normal, roll.n_steps, axis_b.tolist(), sense_b.tolist(),
                             float(settings.planner.step_deg), settings.physics_stop, progress=progress,
                             workers=n_workers)
        roll = roll.cut(kept, StopReason.PHYSICS)
        t_physics = time.perf_counter() - t1 - t_rollout
    n_steps = roll.n_steps  # (B,)
    t_len = roll.p.shape[1] - 1
    k = torch.arange(t_len)
    mask = k[None] < n_steps[:, None]  # (B, T)
    b_idx = torch.arange(len(n_steps))[:, None].expand(-1, t_len)[mask]  # (N,)
    step = k[None].expand(len(n_steps), -1)[mask]  # (N,)
    seq = b_idx // 2
    ds = Dataset(
        object=torch.tensor(seq_object)[seq].numpy(),
        sequence=seq.numpy(),
        axis=axis_b[b_idx].numpy(),
        sense=sense_b[b_idx].numpy(),
        step=step.numpy(),
        angle=(sense_b[b_idx] * step).double().numpy() * settings.planner.step_deg,
        p_k=roll.p[:, :-1][mask].numpy(),
        p_next=roll.p[:, 1:][mask].numpy(),
        q_k=roll.q[:, :-1][mask].numpy(),
        q_next=roll.q[:, 1:][mask].numpy(),
        n_k=roll.normal[:, :-1][mask].numpy(),
        object_names=tuple(o.name for o in specs),
        seq_object=np.asarray(seq_object),
        seq_axis=np.asarray(seq_axis),
        seq_p0=p0_s.numpy(),
        seq_q0=q0_s.numpy(),
        seq_centre=torch.cat(centre).numpy(),
        seq_rot=torch.cat(rot).numpy(),
        seq_steps=n_steps.view(n_seq, 2).numpy(),
        seq_reason=roll.reason.view(n_seq, 2).numpy(),
    )
    iterations = int(n_steps.sum()) + int((roll.reason != StopReason.MAX_ANGLE).sum())  # accepted + refused steps
    ds.metadata.update(
        {
            "generator": "anfis_torch.data.generate",
            "generator_version": GENERATOR_VERSION,
            "settings": settings.to_dict(),
            "extra_objects": [o.to_dict() for o in specs[n_named:]],
            "seed": int(seed),
            "versions": _versions(),
            "frame": "palm_link of urdf/allegro_hand_right (right hand), metres and radians; angle in degrees",
            "fingers": {"f1": "index", "f2": "thumb", "f3": "middle"},
            "timing_s": {"grasps": t_grasps, "rollout": t_rollout, "physics_stop": t_physics, "total": time.perf_counter() - t0},
            "physics_stop_workers": n_workers,
            "planner_iterations": iterations,
        }
    )
    ds.metadata["counts"] = ds.counts()
    return ds.validate(hand, source="generated data set")
