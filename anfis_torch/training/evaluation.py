"""Evaluation on the held-out object: one-step errors (paper Table 3) and the full-range closed loop.

Closed loop: from each initial grasp of the held-out object, about each axis and in
both senses, both planners turn the grasp 0.5 deg a step up to the paper's largest
rotation of the axis (35, 18, 60 deg; ``evaluation.max_angle_deg``) or until they
stop. The analytical planner stops at its first infeasible step (it knows the
object); the learned planner feeds its own ``P_k+1`` back and stops where its
:meth:`~anfis_torch.planning.ANFISPlanner.plan` says the next step is infeasible (it
knows only the fingertips). The hand would execute the learned planner's joints, so
its fingertips are measured as ``FK(joints)``.

With rolling contacts the fingertip triangle does not turn by the commanded angle
(the object does); the reference of the learned planner is therefore the analytical
planner's own trajectory from the same grasp, step by step while both run:

* rotation error: largest difference of the best-fit (Kabsch) rotations of the two
  fingertip triangles from the initial one, about the commanded axis (deg);
* grasp distortion: largest difference of an inter-fingertip distance (mm);
* fingertip error: largest distance between the two planners' fingertips (mm);
* joint-limit violations: learned joint values outside the URDF limits, over its whole run;
* stop agreement: the learned planner stops within ``stop_tol_deg`` (1 deg) of the
  analytical planner's stop (a run that reaches the largest rotation stops there);
* cycle drift: the learned planner's largest fingertip distance from the start after five
  10 deg out-and-back cycles (:func:`cycle_drift`; the deploy loop's cycles);
* contact spin, both planners: how far each fingertip turns about its contact normal
  relative to the object, per step, as a share of the step (:func:`contact_spin`). A
  contact that spins is sliding in torsion, and MuJoCo's elliptic cone then leaves it
  less tangential friction: about Z the tripod pinches the object along Z and the
  fingertips hardly turn about Z with it, so every contact spins by about the whole
  step there (docs/physics.md, "Why the object lags about Z").

The object's own rotation is measured in the physics check (:mod:`.physics`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Sequence

import torch
from torch import Tensor

from ..data.dataset import Dataset
from ..geometry import AXES, axis_rotation, rotation_about_axis, tip_distances, twist_about
from ..hand import AllegroHand
from ..planning import ANFISPlanner, AnalyticalPlanner, StopReason
from ..planning.contact import Objects

__all__ = ["IK_NAMES", "NORMAL_NAMES", "PP_NAMES", "Run", "closed_loop", "contact_spin", "cycle_drift", "dataset_physics_stops",
           "one_step_errors", "rollout_analytical", "rollout_learned", "tip_turn_per_step"]

PP_NAMES = [f"f{f + 1}_{c}" for f in range(3) for c in "xyz"]
IK_NAMES = [f"f{f + 1}_q{j + 1}" for f in range(3) for j in range(4)]
NORMAL_NAMES = [f"f{f + 1}_n{c}" for f in range(3) for c in "xyz"]


@torch.no_grad()
def one_step_errors(planner: ANFISPlanner, p_k: Tensor, p_next: Tensor, q_k: Tensor,
                    axis: Tensor, sense: Tensor, n_k: Optional[Tensor] = None) -> Dict[str, object]:
    """Table 3: MSE per output on samples ``p_k, p_next (N, F, 3)``, ``q_k (N, F, J)``.

    PP: each sample through the PP bank of its axis and sense, ``mm^2``.  IK: the
    IK bank on the true fingertip ``p_k`` against ``q_k``, ``rad^2``. Normals (with
    ``n_k (N, F, 3)``): the angle between the learned and the true contact normal (deg).
    """
    dtype = planner.input_lower.dtype
    pp_sq = torch.zeros(p_k.shape[0], 9, dtype=torch.float64)
    for a in range(3):
        for s in (-1, 1):
            m = (axis == a) & (sense == s)
            if bool(m.any()):
                nxt, _ = planner(p_k[m].to(dtype), a, s)
                pp_sq[m] = ((nxt.double() - p_next[m]) * 1000.0).reshape(-1, 9) ** 2
    pp_mse = pp_sq.mean(0)
    ik_in = p_k.to(dtype).index_select(1, planner.ik_finger)  # (N, 12, 3)
    ik_mse = ((planner.ik(ik_in).double() - q_k.reshape(-1, 12)) ** 2).mean(0)
    out = {
        "pp": {"mse_mm2": dict(zip(PP_NAMES, pp_mse.tolist())), "mean_mse_mm2": float(pp_mse.mean())},
        "ik": {"mse_rad2": dict(zip(IK_NAMES, ik_mse.tolist())), "mean_mse_rad2": float(ik_mse.mean())},
    }
    if n_k is not None and planner.has_normals:
        cos = (planner.normals(p_k.to(dtype)).double() * n_k).sum(-1).clamp(-1.0, 1.0)  # (N, F)
        ang = torch.rad2deg(torch.acos(cos))
        out["normal"] = {"mean_deg": {f"f{f + 1}": float(ang[:, f].mean()) for f in range(3)},
                         "p90_deg": float(torch.quantile(ang.flatten(), 0.9))}
    return out


@torch.no_grad()
def tip_turn_per_step(planner: ANFISPlanner, dataset, test_object: str | int) -> Dict[str, dict]:
    """How far the fingertip triangle turns per step of the object, per axis and object.

    For every sample ``(P_k, P_k+1)`` of ``dataset`` (a :class:`~anfis_torch.data.dataset.Dataset`),
    the signed turn (deg, in the step's sense) of the best-fit rotation from ``P_k`` to ``P_k+1``
    about the commanded axis; the object itself turns ``step_deg`` (0.5 deg) per step.

    Returns:
        ``{"X": {"data": {object: mean deg or None}, "learned_test": mean deg}, ...}``:
        ``learned_test`` is the learned planner's one-step prediction ``P_k+1`` on the samples of
        ``test_object`` (``None`` without any).
    """
    dtype = planner.input_lower.dtype
    test = dataset.object_id(test_object)
    out: Dict[str, dict] = {}
    for axis, name in enumerate(AXES):
        data, learned = {}, []
        for oid, obj in enumerate(dataset.object_names):
            m = (dataset.object == oid) & (dataset.axis == axis)
            if not m.any():
                data[obj] = None
                continue
            p_k, p_next = torch.as_tensor(dataset.p_k[m]), torch.as_tensor(dataset.p_next[m])
            sense = torch.as_tensor(dataset.sense[m]).to(torch.float64)
            data[obj] = float((rotation_about_axis(p_k, p_next, axis) * sense).mean())
            if oid == test:
                for s in (-1, 1):
                    ms = sense == s
                    if bool(ms.any()):
                        nxt, _ = planner(p_k[ms].to(dtype), axis, s)
                        learned.append(rotation_about_axis(p_k[ms], nxt.double(), axis) * s)
        out[name] = {"data": data, "learned_test": float(torch.cat(learned).mean()) if learned else None}
    return out


@dataclass
class Run:
    """One planner's runs about one axis in one sense, from B grasps.

    Attributes:
        tips: (B, T+1, F, 3) fingertips (learned: FK of its joints); joints: (B, T+1, F, J);
        fed_back: (B, T+1, F, 3) the planner's own fingertips; normals: (B, T+1, F, 3) the
        contact normals it uses (analytical: the object's; learned: its estimate);
        n_steps: (B,) steps taken; reason: (B,) StopReason codes (MAX_ANGLE at the end of the range).
        Rows past a run's stop repeat its last state.
    """

    tips: Tensor
    joints: Tensor
    fed_back: Tensor
    normals: Tensor
    n_steps: Tensor
    reason: Tensor

    def alive(self) -> Tensor:
        """(B, T+1) True up to each run's last state."""
        t = torch.arange(self.tips.shape[1])
        return t[None] <= self.n_steps[:, None]


@torch.no_grad()
def rollout_learned(planner: ANFISPlanner, hand: AllegroHand, p0: Tensor, axis: int, sense: int, n: int) -> Run:
    """The learned planner from fingertips ``p0 (B, F, 3)``: ``n`` steps or its first infeasible one."""
    dtype = planner.input_lower.dtype
    b = p0.shape[0]
    p = p0.to(dtype)
    normal = planner.normals(p).double()
    q0 = planner.ik(p.index_select(1, planner.ik_finger)).reshape(b, 3, 4).double()  # the IK bank on p0
    ps, qs, ns = [p0.double()], [q0], [normal]
    alive = torch.ones(b, dtype=torch.bool)
    n_steps = torch.zeros(b, dtype=torch.int64)
    reason = torch.full((b,), int(StopReason.MAX_ANGLE), dtype=torch.int64)
    for _ in range(n):
        nxt, q, normal, why = planner.plan(p, axis, sense)
        ok = alive & (why == 0)
        reason = torch.where(alive & ~ok, why, reason)
        alive = ok
        p = torch.where(ok[:, None, None], nxt, p)
        n_steps += ok.to(torch.int64)
        ps.append(p.double())
        qs.append(torch.where(ok[:, None, None], q.double(), qs[-1]))
        ns.append(torch.where(ok[:, None, None], normal.double(), ns[-1]))
        if not bool(alive.any()):
            break
    joints = torch.stack(qs, 1)  # (B, T+1, F, J)
    t1 = joints.shape[1]
    tips = hand.fingertips_f(joints.reshape(-1, 3, 4)).reshape(b, t1, 3, 3)
    tips[:, 0] = p0.double()
    return Run(tips, joints, torch.stack(ps, 1), torch.stack(ns, 1), n_steps, reason)


@torch.no_grad()
def rollout_analytical(analytical: AnalyticalPlanner, p0: Tensor, q0: Tensor, objects: Objects, axis: int,
                       sense: int, n: int, physics_stop: Optional[Tensor] = None) -> Run:
    """The analytical planner from ``p0 (B, F, 3)``, ``q0 (B, F, J)`` holding ``objects``; a run
    ends after ``physics_stop (B,)`` steps where that comes first (:data:`StopReason.PHYSICS`:
    where the data set's physics check ended it, :func:`dataset_physics_stops`)."""
    r = analytical.rollout(p0.double(), q0.double(), axis, sense, max_steps=n, objects=objects)
    if physics_stop is not None:
        r = r.cut(physics_stop, StopReason.PHYSICS)
    return Run(r.p, r.q, r.p, r.normal, r.n_steps, r.reason)


def dataset_physics_stops(dataset: Dataset, sequences: Sequence[int]) -> Tensor:
    """(B, 2) where the data set's physics check (:mod:`anfis_torch.sim.stop`) ended each of
    ``sequences``' runs (columns sense +1, -1), in steps; a run it did not end gets its
    ``int64`` maximum. The analytical planner is deterministic: from the same start grasp it
    takes the same steps, and its physics stop comes where the data set's did."""
    seq = torch.as_tensor(list(sequences), dtype=torch.int64)
    steps = torch.as_tensor(dataset.seq_steps)[seq]  # (B, 2)
    hit = torch.as_tensor(dataset.seq_reason)[seq] == int(StopReason.PHYSICS)
    return torch.where(hit, steps, torch.full_like(steps, torch.iinfo(torch.int64).max))


@torch.no_grad()
def contact_spin(hand: AllegroHand, run: Run, axis: int, sense: int, step_deg: float) -> Tensor:
    """Each fingertip's spin about its contact normal relative to the object, per step (deg).

    Step ``k -> k+1`` turns the object by ``sense * step_deg`` about palm axis ``axis`` and each
    fingertip by the change of its tip frame, ``R_k+1 R_k^T`` (palm frame, FK of the run's joints);
    the relative turn ``R_k+1 R_k^T R_obj^T`` has a twist about the normal ``n_k`` (the run's
    contact normals: the object's for the analytical planner, the learned ones for ANFIS).
    Zero where the tip turns with the object about the normal; ``-sense * step_deg`` times the
    normal's component along the axis where the tip does not turn at all.

    Returns:
        (B, T, F) deg; steps past a run's stop are NaN.
    """
    b, t1 = run.joints.shape[:2]
    _, rt = hand.tip_pose_f(run.joints.reshape(-1, 3, 4).double())
    rt = rt.reshape(b, t1, 3, 3, 3)  # (B, T+1, F, 3, 3)
    d_tip = rt[:, 1:] @ rt[:, :-1].transpose(-1, -2)  # (B, T, F, 3, 3)
    angle = torch.tensor([sense * step_deg], dtype=torch.float64).deg2rad()
    r_obj = axis_rotation(torch.tensor([axis]), angle)[0]  # (3, 3)
    spin = torch.rad2deg(twist_about(d_tip @ r_obj.t(), run.normals[:, :-1].double()))  # (B, T, F)
    alive = torch.arange(t1 - 1)[None] < run.n_steps[:, None]  # (B, T)
    return torch.where(alive[..., None], spin, torch.full_like(spin, float("nan")))


@torch.no_grad()
def cycle_drift(planner: ANFISPlanner, p0: Tensor, axis: int, angle_deg: float = 10.0, cycles: int = 5,
                step_deg: float = 0.5) -> Tensor:
    """How far out-and-back cycles walk the learned planner's fingertips away from where they started.

    From ``p0 (B, F, 3)``, ``cycles`` times ``angle_deg`` forward and the same back about ``axis``,
    each step fed the planner's own prediction (as the closed loop and the deploy loop do; no
    feasibility stop: this measures the steps, not where they end).

    Returns:
        (B,) the largest fingertip's distance from its start (mm).
    """
    n = int(round(angle_deg / step_deg))
    p = p0.to(planner.input_lower.dtype)
    for _ in range(cycles):
        for sense in (1, -1):
            for _ in range(n):
                p = planner(p, axis, sense)[0]
    return (p.double() - p0.double()).norm(dim=-1).amax(-1) * 1000.0


def _mean_spin_share(spins: Sequence[Tensor], step_deg: float) -> Optional[float]:
    """Mean |spin| over every fingertip and step of ``spins`` ((B, T, F) each), over the step; None if none."""
    v = torch.cat([s.reshape(-1) for s in spins])
    v = v[~v.isnan()]
    return float(v.abs().mean() / step_deg) if v.numel() else None


def _pad(x: Tensor, t1: int) -> Tensor:
    """(B, T+1, ...) -> (B, t1, ...) repeating the last row."""
    if x.shape[1] >= t1:
        return x[:, :t1]
    return torch.cat([x, x[:, -1:].expand(-1, t1 - x.shape[1], *x.shape[2:])], 1)


def _compare(learned: Run, ref: Run, p0: Tensor, axis: int, hand: AllegroHand, step_deg: float,
             stop_tol_deg: float) -> Dict[str, object]:
    t1 = max(learned.tips.shape[1], ref.tips.shape[1])
    lt, rt = _pad(learned.tips, t1), _pad(ref.tips, t1)
    both = _pad(learned.alive(), t1) & _pad(ref.alive(), t1)  # (B, T+1)
    zero = torch.zeros_like(both, dtype=torch.float64)
    rot_l = rotation_about_axis(p0.double()[:, None], lt, axis)  # (B, T+1)
    rot_r = rotation_about_axis(p0.double()[:, None], rt, axis)
    err = torch.where(both, (rot_l - rot_r).abs(), zero)
    dist = (tip_distances(lt) - tip_distances(rt)).abs().amax(-1) * 1000.0  # (B, T+1) mm
    tip_err = (lt - rt).norm(dim=-1).amax(-1) * 1000.0
    lo, hi = hand.lower_f.double(), hand.upper_f.double()
    lj = learned.joints
    viol = ((lj < lo - 1e-6) | (lj > hi + 1e-6)) & learned.alive()[..., None, None]
    stop_l = learned.n_steps.double() * step_deg
    stop_r = ref.n_steps.double() * step_deg
    return {
        "rotation_error_deg": float(err.max()),
        "grasp_distortion_mm": float(torch.where(both, dist, zero).max()),
        "fingertip_error_mm": float(torch.where(both, tip_err, zero).max()),
        "limit_violations": int(viol.sum()),
        "stop_deg": stop_l.tolist(),
        "reference_stop_deg": stop_r.tolist(),
        "stop_reason": [StopReason(int(x)).label for x in learned.reason],
        "reference_stop_reason": [StopReason(int(x)).label for x in ref.reason],
        "stop_agree": ((stop_l - stop_r).abs() <= stop_tol_deg + 1e-9).tolist(),
    }


def closed_loop(planner: ANFISPlanner, hand: AllegroHand, analytical: AnalyticalPlanner,
                grasps: Dict[int, tuple], max_angle_deg: Sequence[float], step_deg: float = 0.5,
                stop_tol_deg: float = 1.0, senses: Sequence[int] = (1, -1),
                physics: Optional[Dict[int, Tensor]] = None,
                ) -> tuple[Dict[str, dict], Dict[str, Dict[str, Run]]]:
    """Both planners from the held-out grasps, about each axis, in each sense, over the full range.

    Args:
        grasps: ``{axis: (p0 (B, F, 3), q0 (B, F, J), objects)}`` initial grasps and held objects per axis.
        max_angle_deg: (3,) largest rotation about X, Y, Z.
        stop_tol_deg: the learned planner's stop agrees within this angle.
        physics: ``{axis: (B, 2)}`` the data set's physics stops of the grasps (:func:`dataset_physics_stops`),
            where the analytical planner's runs end when they get there (None: its checks alone).

    Returns:
        ``({"X": {"anfis": metrics, "analytical": metrics}, ...}, {"X+": {"anfis": Run, "analytical": Run}, ...})``
        with the metrics aggregated over grasps and senses (module docstring); ``contact_spin_share``:
        the mean |:func:`contact_spin`| over the step, every fingertip and step of both senses;
        ``cycle_drift_mm``: the largest :func:`cycle_drift` of the grasps.
    """
    results: Dict[str, dict] = {}
    runs: Dict[str, Dict[str, Run]] = {}
    for axis, (p0, q0, objects) in grasps.items():
        name = AXES[axis]
        n = int(round(float(max_angle_deg[axis]) / step_deg))
        rows = []
        spins: Dict[str, list] = {"anfis": [], "analytical": []}
        for sense in senses:
            stop = None if physics is None else physics[axis][:, 0 if sense > 0 else 1]
            ref = rollout_analytical(analytical, p0, q0, objects, axis, sense, n, stop)
            learned = rollout_learned(planner, hand, p0, axis, sense, n)
            rows.append(_compare(learned, ref, p0, axis, hand, step_deg, stop_tol_deg))
            runs[f"{name}{'+' if sense > 0 else '-'}"] = {"anfis": learned, "analytical": ref}
            spins["anfis"].append(contact_spin(hand, learned, axis, sense, step_deg))
            spins["analytical"].append(contact_spin(hand, ref, axis, sense, step_deg))
        agree = [a for r in rows for a in r["stop_agree"]]
        stops_l = [x for r in rows for x in r["stop_deg"]]
        stops_r = [x for r in rows for x in r["reference_stop_deg"]]
        results[name] = {
            "max_angle_deg": float(max_angle_deg[axis]),
            "anfis": {
                "reached_deg": sum(stops_l) / len(stops_l),
                "rotation_error_deg": max(r["rotation_error_deg"] for r in rows),
                "grasp_distortion_mm": max(r["grasp_distortion_mm"] for r in rows),
                "fingertip_error_mm": max(r["fingertip_error_mm"] for r in rows),
                "limit_violations": sum(r["limit_violations"] for r in rows),
                "stop_agreement": sum(agree) / len(agree),
                "runs": len(agree),
                "contact_spin_share": _mean_spin_share(spins["anfis"], step_deg),
                "cycle_drift_mm": float(cycle_drift(planner, p0, axis, step_deg=step_deg).max()),
            },
            "analytical": {"reached_deg": sum(stops_r) / len(stops_r),
                           "contact_spin_share": _mean_spin_share(spins["analytical"], step_deg)},
            "per_run": [
                {"sense": int(sense), "sequence_index": i, "stop_deg": r["stop_deg"][i],
                 "reference_stop_deg": r["reference_stop_deg"][i], "stop_reason": r["stop_reason"][i],
                 "reference_stop_reason": r["reference_stop_reason"][i], "stop_agree": r["stop_agree"][i]}
                for sense, r in zip(senses, rows) for i in range(len(r["stop_deg"]))
            ],
        }
    return results, runs
