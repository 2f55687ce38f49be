"""Evaluation on the held-out object: one-step errors (paper Table 3) and closed loop.

Closed loop: from each initial grasp of the held-out object, both planners run
``cycles`` forward/backward cycles about one axis (``n`` steps of +0.5 deg, then
``n`` of -0.5 deg).  The ANFIS planner feeds its own ``P_k+1`` back; the hand
would execute its joints, so what it *achieves* is measured on ``FK(joints)``:

* achieved rotation: best-fit (Kabsch) rotation of the fingertip triangle from
  the initial one, as a signed angle about the commanded axis;
* rotation error: largest ``|achieved - commanded|`` over the rollout;
* grasp distortion: largest change of an inter-fingertip distance (mm);
* joint-limit violations: joint values outside the URDF limits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List

import torch
from torch import Tensor

from ..geometry import AXES, grasp_area, rotation_about_axis, tip_distances
from ..hand import AllegroHand
from ..planning import ANFISPlanner, AnalyticalPlanner

__all__ = ["one_step_errors", "closed_loop", "Trajectory", "PP_NAMES", "IK_NAMES"]

PP_NAMES = [f"f{f + 1}_{c}" for f in range(3) for c in "xyz"]
IK_NAMES = [f"f{f + 1}_q{j + 1}" for f in range(3) for j in range(4)]


@torch.no_grad()
def one_step_errors(planner: ANFISPlanner, p_k: Tensor, p_next: Tensor, q_k: Tensor,
                    axis: Tensor, sense: Tensor) -> Dict[str, object]:
    """Table 3: MSE per output on samples ``p_k, p_next (N, F, 3)``, ``q_k (N, F, J)``.

    PP: each sample through the PP bank of its axis and sense, ``mm^2``.  IK: the
    IK bank on the true fingertip ``p_k`` against ``q_k``, ``rad^2``.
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
    return {
        "pp": {"mse_mm2": dict(zip(PP_NAMES, pp_mse.tolist())), "mean_mse_mm2": float(pp_mse.mean())},
        "ik": {"mse_rad2": dict(zip(IK_NAMES, ik_mse.tolist())), "mean_mse_rad2": float(ik_mse.mean())},
    }


@dataclass
class Trajectory:
    """One planner's closed-loop rollouts about one axis.

    Attributes: commanded ``(T+1,)`` deg; fingertips ``(B, T+1, F, 3)`` (achieved, FK of
    the joints); joints ``(B, T+1, F, J)``; fed_back ``(B, T+1, F, 3)`` (the planner's own
    ``P_k``); alive ``(B, T+1)`` bool (analytical: steps it accepted).
    """

    commanded: Tensor
    fingertips: Tensor
    joints: Tensor
    fed_back: Tensor
    alive: Tensor


def _senses(n: int, cycles: int) -> List[int]:
    return ([1] * n + [-1] * n) * cycles


@torch.no_grad()
def _rollout_anfis(planner: ANFISPlanner, hand: AllegroHand, p0: Tensor, q0: Tensor, axis: int,
                   senses: List[int]) -> Trajectory:
    dtype = planner.input_lower.dtype
    p = p0.to(dtype)
    ps, qs = [p0.double()], [q0.double()]
    for s in senses:
        p, q = planner(p, axis, s)
        ps.append(p.double())
        qs.append(q.double())
    fed = torch.stack(ps, 1)  # (B, T+1, F, 3)
    joints = torch.stack(qs, 1)  # (B, T+1, F, J)
    b, t1 = joints.shape[:2]
    tips = hand.fingertips_f(joints.reshape(-1, 3, 4)).reshape(b, t1, 3, 3)
    tips[:, 0] = p0.double()
    commanded = torch.tensor([0.0] + senses, dtype=torch.float64).cumsum(0) * 0.5
    return Trajectory(commanded, tips, joints, fed, torch.ones(b, t1, dtype=torch.bool))


@torch.no_grad()
def _rollout_analytical(analytical: AnalyticalPlanner, p0: Tensor, q0: Tensor, axis: int,
                        senses: List[int]) -> Trajectory:
    p, q = p0.double(), q0.double()
    alive = torch.ones(p.shape[0], dtype=torch.bool)
    ps, qs, al = [p], [q], [alive]
    area0 = grasp_area(p)
    for s in senses:
        res = analytical.step(p, q, axis, s, area0=area0)
        ok = res.ok & alive
        p = torch.where(ok[:, None, None], res.p_next, p)
        q = torch.where(ok[:, None, None], res.q_next, q)
        alive = ok
        ps.append(p)
        qs.append(q)
        al.append(alive)
    commanded = torch.tensor([0.0] + senses, dtype=torch.float64).cumsum(0) * 0.5
    tips = torch.stack(ps, 1)
    return Trajectory(commanded, tips, torch.stack(qs, 1), tips, torch.stack(al, 1))


def _metrics(traj: Trajectory, p0: Tensor, axis: int, hand: AllegroHand) -> Dict[str, object]:
    achieved = rotation_about_axis(p0.double()[:, None], traj.fingertips, axis)  # (B, T+1)
    err = (achieved - traj.commanded).abs()
    err = torch.where(traj.alive, err, torch.zeros_like(err))
    dist = tip_distances(traj.fingertips)  # (B, T+1, 3)
    distortion = ((dist - dist[:, :1]).abs() * 1000.0).amax(-1)  # (B, T+1) mm
    distortion = torch.where(traj.alive, distortion, torch.zeros_like(distortion))
    lo, hi = hand.lower_f.double(), hand.upper_f.double()
    viol = ((traj.joints < lo - 1e-6) | (traj.joints > hi + 1e-6)) & traj.alive[..., None, None]
    amplitude = float(traj.commanded.max())
    peak = achieved.amax(1)  # (B,)
    completed = traj.alive[:, -1]
    return {
        "commanded_deg": amplitude,
        "achieved_deg": float(peak.mean()),
        "achieved_deg_per_grasp": peak.tolist(),
        "rotation_error_deg": float(err.max()),
        "grasp_distortion_mm": float(distortion.max()),
        "limit_violations": int(viol.sum()),
        "completed_rollouts": int(completed.sum()),
        "rollouts": int(completed.numel()),
        "final_error_deg": float((achieved[:, -1] - traj.commanded[-1]).abs().max()),
    }


def closed_loop(planner: ANFISPlanner, hand: AllegroHand, analytical: AnalyticalPlanner,
                grasps: Dict[int, tuple], amplitude_deg: Dict[str, float], cycles: int,
                step_deg: float = 0.5) -> tuple[Dict[str, dict], Dict[str, Dict[str, Trajectory]]]:
    """Both planners from the held-out grasps, ``cycles`` forward/backward cycles per axis.

    Args:
        grasps: ``{axis: (p0 (B, F, 3), q0 (B, F, J))}`` initial grasps per axis.
        amplitude_deg: ``{"X": deg, ...}`` rotation of each forward half-cycle.

    Returns:
        ``({"X": {"anfis": metrics, "analytical": metrics}, ...}, trajectories)``.
    """
    results: Dict[str, dict] = {}
    trajs: Dict[str, Dict[str, Trajectory]] = {}
    for axis, (p0, q0) in grasps.items():
        name = AXES[axis]
        n = int(round(amplitude_deg[name] / step_deg))
        senses = _senses(n, cycles)
        ta = _rollout_anfis(planner, hand, p0, q0, axis, senses)
        tr = _rollout_analytical(analytical, p0, q0, axis, senses)
        results[name] = {"anfis": _metrics(ta, p0, axis, hand), "analytical": _metrics(tr, p0, axis, hand)}
        trajs[name] = {"anfis": ta, "analytical": tr}
    return results, trajs
