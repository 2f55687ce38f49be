"""Analytical in-hand rotation planner (the data generator), after Montano & Suarez (2019).

Each step rotates the three fingertip points rigidly by ``sense * step`` about
the palm frame's X, Y or Z axis through a pivot (the contact centroid or the
thumb tip), solves the position-only IK warm-started at the current joints, and
accepts the step only if every feasibility check passes; otherwise the
sequence stops with a recorded reason. See ``ANALYTICAL_PLANNER.md`` section 3
for the source of each check; the concrete thresholds are ours (settings).

Fingertip points are the tip-sphere centres (FK of a fixed point of each
finger), so the joints of a sample are a function of its fingertip points.

Shapes: B batch (independent sequences), F fingers (f1, f2, f3), J joints, T steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import torch

from .fast_numpy import planner_step_numpy
from .hand import FINGERS, TIP_RADIUS, AllegroHand
from .ik import IKSettings, dls_ik_tensor

__all__ = [
    "AXES",
    "AnalyticalPlanner",
    "PlannerSettings",
    "Rollout",
    "StepResult",
    "StopReason",
    "axis_rotation",
    "check_tensor",
    "grasp_area",
    "planner_step_tensor",
    "tip_distances",
]

#: Rotation axes of the palm frame, index 0, 1, 2.
AXES: tuple[str, ...] = ("x", "y", "z")
_THUMB = FINGERS.index("f2")


class StopReason(IntEnum):
    """Why a step was refused / a sequence stopped (``ACCEPTED`` for an accepted step)."""

    ACCEPTED = 0
    MAX_ANGLE = 1  # reached theta_max of the axis
    IK_RESIDUAL = 2  # workspace: IK residual above tolerance
    JOINT_LIMIT = 3  # a joint closer to a limit than the margin
    FRICTION = 4  # squeeze direction outside the fingertip's friction cone (pad proxy)
    DEGENERATE = 5  # grasp triangle area below the ratio of the initial one
    COLLISION = 6  # two fingertips closer than 2 r_tip + clearance
    PALM = 7  # a fingertip sphere touches the palm box

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass(frozen=True)
class PlannerSettings:
    """Parameters of the analytical planner ([P] choices of ANALYTICAL_PLANNER.md section 3).

    Attributes:
        step_deg: rotation per step (paper: 0.5 deg).
        max_angle_deg: theta_max about X, Y, Z (paper: 35, 18, 60 deg).
        pivot: ``"centroid"`` of the three tips or ``"thumb"`` tip.
        ik_tol: IK residual accepted (m).
        joint_margin: smallest distance of a joint to its limits (rad).
        friction_mu: friction coefficient of the fingertip; the cone half-angle is atan(mu).
            The proxy compares each finger's squeeze direction (toward the grasp
            centroid) with its pad normal; 2.5 (68 deg) for rubber-covered sphere tips;
            ``math.inf`` turns the check off.
        pad_axis: pad normal in the tip frame (x palmar, z out of the fingertip); the
            default points 45 deg between the two, at the middle of the usable cap of
            the tip sphere (a contact behind it would be on the nail side or the link).
        min_area_ratio: smallest grasp-triangle area relative to the initial grasp.
        tip_clearance: extra distance between two tip spheres (m).
        palm_box: (centre (3,), half extents (3,)) of the palm collision box (m).
        ik: settings of the warm-started IK.
    """

    step_deg: float = 0.5
    max_angle_deg: tuple[float, float, float] = (35.0, 18.0, 60.0)
    pivot: str = "centroid"
    ik_tol: float = 1e-4
    joint_margin: float = 0.02
    friction_mu: float = 2.5
    pad_axis: tuple[float, float, float] = (0.7071067811865476, 0.0, 0.7071067811865476)
    min_area_ratio: float = 0.3
    tip_clearance: float = 0.002
    palm_box: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (-0.0095, 0.0, -0.0475),
        (0.020, 0.055, 0.0475),
    )
    ik: IKSettings = field(default_factory=lambda: IKSettings(step_tol=1e-5, max_iters=30))

    def __post_init__(self) -> None:
        if self.pivot not in ("centroid", "thumb"):
            raise ValueError(f"expected pivot 'centroid' or 'thumb', got {self.pivot!r}")
        if not self.step_deg > 0:
            raise ValueError(f"expected step_deg > 0, got {self.step_deg}")
        if not self.friction_mu > 0:
            raise ValueError(f"expected friction_mu > 0, got {self.friction_mu}")
        if len(self.max_angle_deg) != 3:
            raise ValueError(f"expected 3 max angles (X, Y, Z), got {self.max_angle_deg}")

    def max_steps(self, axis: int) -> int:
        """Largest number of accepted steps about ``axis`` (0, 1, 2)."""
        return int(math.floor(self.max_angle_deg[axis] / self.step_deg + 1e-9))


@dataclass(frozen=True)
class StepResult:
    """One planner step for B grasps.

    Attributes:
        p_next: (B, F, 3) tip positions reached by the IK (FK of ``q_next``).
        q_next: (B, F, J) joints solved by the IK.
        ok: (B,) bool, the step passed every check.
        reason: (B,) int64 StopReason (ACCEPTED where ok).
        residual: (B, F) IK residual (m).
    """

    p_next: torch.Tensor
    q_next: torch.Tensor
    ok: torch.Tensor
    reason: torch.Tensor
    residual: torch.Tensor


@dataclass(frozen=True)
class Rollout:
    """B rotation sequences, padded to the longest.

    Attributes:
        p: (B, T + 1, F, 3) tip positions; entries past ``n_steps`` repeat the last accepted state.
        q: (B, T + 1, F, J) joints, padded the same way.
        n_steps: (B,) accepted steps of each sequence.
        reason: (B,) int64 StopReason that ended each sequence.
        axis: (B,) int64 axis index; sense: (B,) int64 +1 / -1.
    """

    p: torch.Tensor
    q: torch.Tensor
    n_steps: torch.Tensor
    reason: torch.Tensor
    axis: torch.Tensor
    sense: torch.Tensor


def axis_rotation(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotation matrices about palm axes: axis (B,) int in {0, 1, 2}, angle (B,) rad -> (B, 3, 3)."""
    eye = torch.eye(3, dtype=angle.dtype, device=angle.device)
    a = eye.index_select(0, axis)  # (B, 3)
    z = torch.zeros_like(a[:, 0])
    k = torch.stack(
        [
            torch.stack([z, -a[:, 2], a[:, 1]], -1),
            torch.stack([a[:, 2], z, -a[:, 0]], -1),
            torch.stack([-a[:, 1], a[:, 0], z], -1),
        ],
        -2,
    )  # (B, 3, 3)
    s = torch.sin(angle)[:, None, None]
    c1 = (1.0 - torch.cos(angle))[:, None, None]
    return eye + s * k + c1 * torch.matmul(k, k)


def tip_distances(p: torch.Tensor) -> torch.Tensor:
    """Inter-fingertip distances (f1-f2, f2-f3, f1-f3): p (B, 3, 3) -> (B, 3)."""
    d = torch.stack([p[:, 0] - p[:, 1], p[:, 1] - p[:, 2], p[:, 0] - p[:, 2]], 1)  # (B, 3, 3)
    return torch.linalg.vector_norm(d, dim=-1)


def grasp_area(p: torch.Tensor) -> torch.Tensor:
    """Area of the grasp triangle: p (B, 3, 3) -> (B,) m^2."""
    return 0.5 * torch.linalg.vector_norm(torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], dim=-1), dim=-1)


def check_tensor(
    p: torch.Tensor,
    q: torch.Tensor,
    tip_rot: torch.Tensor,
    residual: torch.Tensor,
    area0: torch.Tensor,
    lower: torch.Tensor,
    upper: torch.Tensor,
    pad: torch.Tensor,
    palm_c: torch.Tensor,
    palm_h: torch.Tensor,
    ik_tol: float,
    joint_margin: float,
    cos_cone: float,
    min_area_ratio: float,
    min_dist: float,
    tip_radius: float,
) -> torch.Tensor:
    """Feasibility checks of B hand states (tensor-only); the first failing check wins.

    Args:
        p: (B, F, 3) tips; q: (B, F, J) joints; tip_rot: (B, F, 3, 3) tip-frame rotations;
        residual: (B, F) IK residual (m); area0: (B,) initial grasp-triangle area;
        lower, upper: (F, J) limits; pad: (3, 1) pad normal in the tip frame;
        palm_c, palm_h: (3,) palm box centre and half extents.

    Returns:
        (B,) int64 StopReason codes (0 = accepted).
    """
    u = p.mean(1, keepdim=True) - p  # (B, F, 3) squeeze direction toward the grasp centre
    u = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True).clamp_min(1e-12)
    normal = torch.matmul(tip_rot, pad)[..., 0]  # (B, F, 3) pad normal in the palm frame
    margin = torch.minimum(q - lower, upper - q).amin(-1)  # (B, F)
    palm_gap = torch.linalg.vector_norm(((p - palm_c).abs() - palm_h).clamp_min(0.0), dim=-1)  # (B, F)
    bad = torch.stack(
        [
            (residual > ik_tol).any(-1),
            (margin < joint_margin).any(-1),
            ((u * normal).sum(-1) < cos_cone).any(-1),
            grasp_area(p) < min_area_ratio * area0,
            (tip_distances(p) < min_dist).any(-1),
            (palm_gap < tip_radius).any(-1),
        ],
        1,
    )  # (B, 6) in the order IK_RESIDUAL .. PALM
    first = torch.argmax(bad.to(torch.int64), dim=1) + 2  # (B,) code of the first failing check
    return torch.where(bad.any(1), first, torch.zeros_like(first))


def planner_step_tensor(
    p: torch.Tensor,
    q: torch.Tensor,
    axis: torch.Tensor,
    sense: torch.Tensor,
    area0: torch.Tensor,
    q_rest: torch.Tensor,
    lower: torch.Tensor,
    upper: torch.Tensor,
    rot: torch.Tensor,
    rot_k: torch.Tensor,
    rot_k2: torch.Tensor,
    trans: torch.Tensor,
    joint_axis: torch.Tensor,
    tip: torch.Tensor,
    pad: torch.Tensor,
    palm_c: torch.Tensor,
    palm_h: torch.Tensor,
    step_rad: float,
    pivot_thumb: bool,
    ik_tol: float,
    joint_margin: float,
    cos_cone: float,
    min_area_ratio: float,
    min_dist: float,
    tip_radius: float,
    step_tol: float,
    max_iters: int,
    damping: float,
    null_damping: float,
    null_gain: float,
    max_step: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One planner iteration for B grasps (tensor-only, TorchScript-able).

    Rotates the tips rigidly about the pivot, solves the warm-started IK, checks the result.

    Args:
        p: (B, F, 3) tips; q: (B, F, J) joints; axis: (B,) int64; sense: (B,) int64 +-1;
        area0: (B,) initial grasp-triangle area; the rest as in :func:`check_tensor` and
        :func:`~anfis_torch.robot.ik.dls_ik_tensor`.

    Returns:
        p_next (B, F, 3), q_next (B, F, J), reason (B,) int64, residual (B, F).
    """
    rmat = axis_rotation(axis, sense.to(p.dtype) * step_rad)  # (B, 3, 3)
    if pivot_thumb:
        o = p[:, 1:2]  # (B, 1, 3) thumb tip (f2)
    else:
        o = p.mean(1, keepdim=True)  # (B, 1, 3) centroid
    target = o + torch.matmul(p - o, rmat.transpose(-1, -2))  # (B, F, 3)
    q_next, p_next, tip_rot, _ = dls_ik_tensor(
        target, q, q_rest, lower, upper, rot, rot_k, rot_k2, trans, joint_axis, tip,
        step_tol, max_iters, damping, null_damping, null_gain, max_step,
    )  # fmt: skip
    residual = torch.linalg.vector_norm(target - p_next, dim=-1)  # (B, F)
    reason = check_tensor(
        p_next, q_next, tip_rot, residual, area0, lower, upper, pad, palm_c, palm_h,
        ik_tol, joint_margin, cos_cone, min_area_ratio, min_dist, tip_radius,
    )  # fmt: skip
    return p_next, q_next, reason, residual


class AnalyticalPlanner:
    """Rigid-rotation planner for a tripod grasp of f1 (index), f2 (thumb), f3 (middle).

    Args:
        hand: the hand model (its dtype and device are used throughout).
        settings: planner parameters.
    """

    def __init__(self, hand: AllegroHand, settings: PlannerSettings | None = None) -> None:
        self.hand = hand
        self.settings = settings or PlannerSettings()
        s = self.settings
        kw = dict(dtype=hand.dtype, device=hand.device)
        self._step = math.radians(s.step_deg)
        self._cos_cone = -1.0 if math.isinf(s.friction_mu) else math.cos(math.atan(s.friction_mu))
        pad = torch.tensor(s.pad_axis, **kw)
        self._pad = (pad / pad.norm())[:, None]  # (3, 1)
        self._palm_c = torch.tensor(s.palm_box[0], **kw)
        self._palm_h = torch.tensor(s.palm_box[1], **kw)
        self._min_dist = 2 * TIP_RADIUS + s.tip_clearance
        self._max_steps = torch.tensor([s.max_steps(a) for a in range(3)], device=hand.device)
        f64 = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
        self._np = {
            "q_rest": f64(hand.q_rest_f), "lower": f64(hand.lower_f), "upper": f64(hand.upper_f),
            "params": hand.params.numpy(), "pad": f64(self._pad), "palm_c": f64(self._palm_c), "palm_h": f64(self._palm_h),
        }  # fmt: skip

    # ------------------------------------------------------------------ checks
    def check(self, p: torch.Tensor, q: torch.Tensor, residual: torch.Tensor, area0: torch.Tensor) -> torch.Tensor:
        """Feasibility checks of B hand states (see :func:`check_tensor`).

        Args:
            p: (B, F, 3) tips; q: (B, F, J) joints; residual: (B, F) IK residual (m);
            area0: (B,) grasp-triangle area of the initial grasp.

        Returns:
            (B,) int64 StopReason, ACCEPTED where every check passes.
        """
        s = self.settings
        h = self.hand
        with torch.inference_mode():
            _, tip_rot = h.tip_pose_f(q)
            reason = check_tensor(
                p, q, tip_rot, residual, area0, h.lower_f, h.upper_f, self._pad, self._palm_c, self._palm_h,
                s.ik_tol, s.joint_margin, self._cos_cone, s.min_area_ratio, self._min_dist, TIP_RADIUS,
            )  # fmt: skip
        return reason.clone()

    # ------------------------------------------------------------------ one step
    def targets(self, p: torch.Tensor, axis: torch.Tensor, sense: torch.Tensor) -> torch.Tensor:
        """Rigidly rotated tips: p (B, F, 3), axis (B,), sense (B,) -> (B, F, 3)."""
        rmat = axis_rotation(axis, sense.to(p.dtype) * self._step)  # (B, 3, 3)
        o = p[:, _THUMB : _THUMB + 1] if self.settings.pivot == "thumb" else p.mean(1, keepdim=True)  # (B, 1, 3)
        return o + torch.matmul(p - o, rmat.transpose(-1, -2))  # (B, F, 3)

    def step(
        self,
        p: torch.Tensor,
        q: torch.Tensor,
        axis: int | torch.Tensor,
        sense: int | torch.Tensor,
        area0: torch.Tensor | None = None,
    ) -> StepResult:
        """One rotation step (one planner iteration) of B grasps.

        Args:
            p: (B, F, 3) current tip positions; q: (B, F, J) current joints (the IK warm start).
            axis: int or (B,) in {0, 1, 2} for X, Y, Z; sense: int or (B,) in {+1, -1}.
            area0: (B,) initial grasp-triangle area for the degeneration check (default: that of ``p``).

        Returns:
            StepResult with p_next (B, F, 3), q_next (B, F, J), ok (B,), reason (B,), residual (B, F).
        """
        p, q, axis_t, sense_t = self._inputs(p, q, axis, sense)
        with torch.inference_mode():
            if area0 is None:
                area0 = grasp_area(p)
            out = self._step_tensor(p, q, axis_t, sense_t, area0)
        p_next, q_next, reason, residual = (t.clone() for t in out)  # normal tensors outside inference mode
        return StepResult(p_next=p_next, q_next=q_next, ok=reason == 0, reason=reason, residual=residual)

    def step_numpy(
        self, p: np.ndarray, q: np.ndarray, axis: int, sense: int, area0: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, bool, int]:
        """Latency-bound batch-1 twin of :meth:`step` in float64 numpy (same algorithm, ~4x faster).

        Args:
            p: (F, 3) tips; q: (F, J) joints; axis in {0, 1, 2}; sense +1 / -1;
            area0: initial grasp-triangle area (default: that of ``p``).

        Returns:
            p_next (F, 3), q_next (F, J), ok, reason (StopReason code).
        """
        s = self.settings
        ik = s.ik
        p = np.asarray(p, dtype=np.float64)[None]
        q = np.asarray(q, dtype=np.float64)[None]
        if p.shape != (1, len(FINGERS), 3) or q.shape != (1, len(FINGERS), 4):
            raise ValueError(f"expected p (3, 3) and q (3, 4), got {p.shape[1:]} and {q.shape[1:]}")
        if axis not in (0, 1, 2) or sense not in (1, -1):
            raise ValueError(f"expected axis in {{0, 1, 2}} and sense +-1, got {axis} and {sense}")
        if area0 is None:
            area0 = float(grasp_area(torch.from_numpy(p))[0])
        c = self._np
        p_n, q_n, why, _ = planner_step_numpy(
            p, q, np.array([axis]), np.array([float(sense)]), area0, c["q_rest"], c["lower"], c["upper"],
            c["params"], c["pad"], c["palm_c"], c["palm_h"], self._step, s.pivot == "thumb",
            s.ik_tol, s.joint_margin, self._cos_cone, s.min_area_ratio, self._min_dist, TIP_RADIUS,
            ik.step_tol, ik.max_iters, ik.damping, ik.null_damping, ik.null_gain, ik.max_step,
        )  # fmt: skip
        return p_n[0], q_n[0], bool(why[0] == 0), int(why[0])

    def _step_tensor(self, p, q, axis_t, sense_t, area0):
        s = self.settings
        ik = s.ik
        h = self.hand
        return planner_step_tensor(
            p, q, axis_t, sense_t, area0, h.q_rest_f, h.lower_f, h.upper_f, *h.params.astuple(),
            self._pad, self._palm_c, self._palm_h, self._step, s.pivot == "thumb",
            s.ik_tol, s.joint_margin, self._cos_cone, s.min_area_ratio, self._min_dist, TIP_RADIUS,
            ik.step_tol, ik.max_iters, ik.damping, ik.null_damping, ik.null_gain, ik.max_step,
        )  # fmt: skip

    def _inputs(self, p, q, axis, sense):
        h = self.hand
        p = torch.as_tensor(p, dtype=h.dtype, device=h.device)
        q = torch.as_tensor(q, dtype=h.dtype, device=h.device)
        if p.dim() != 3 or p.shape[1:] != (len(FINGERS), 3):
            raise ValueError(f"expected p of shape (B, {len(FINGERS)}, 3), got {tuple(p.shape)}")
        if q.shape != p.shape[:1] + (len(FINGERS), 4):
            raise ValueError(f"expected q of shape ({p.shape[0]}, {len(FINGERS)}, 4), got {tuple(q.shape)}")
        b = p.shape[0]
        axis_t = torch.as_tensor(axis, dtype=torch.int64, device=h.device).expand(b)
        sense_t = torch.as_tensor(sense, dtype=torch.int64, device=h.device).expand(b)
        if bool(((axis_t < 0) | (axis_t > 2)).any()):
            raise ValueError(f"expected axis in {{0, 1, 2}} (X, Y, Z), got {axis_t.unique().tolist()}")
        if bool((sense_t.abs() != 1).any()):
            raise ValueError(f"expected sense +1 or -1, got {sense_t.unique().tolist()}")
        return p, q, axis_t, sense_t

    # ------------------------------------------------------------------ sequences
    def rollout(
        self,
        p0: torch.Tensor,
        q0: torch.Tensor,
        axis: int | torch.Tensor,
        sense: int | torch.Tensor,
        max_steps: int | None = None,
        progress: bool = False,
    ) -> Rollout:
        """Rotate B grasps until each stops (theta_max or a failed check); all sequences batched.

        Args:
            p0: (B, F, 3) initial tips (FK of ``q0``); q0: (B, F, J) initial joints.
            axis: int or (B,) in {0, 1, 2}; sense: int or (B,) in {+1, -1}.
            max_steps: optional cap below theta_max / step.
            progress: show a tqdm bar (only on a tty).

        Returns:
            Rollout with p (B, T + 1, F, 3), q (B, T + 1, F, J), n_steps (B,), reason (B,).
        """
        p, q, axis_t, sense_t = self._inputs(p0, q0, axis, sense)
        b = p.shape[0]
        limit = self._max_steps[axis_t]  # (B,)
        if max_steps is not None:
            limit = limit.clamp(max=max_steps)
        area0 = grasp_area(p)
        n_steps = torch.zeros(b, dtype=torch.int64, device=p.device)
        reason = torch.zeros(b, dtype=torch.int64, device=p.device)
        active = torch.ones(b, dtype=torch.bool, device=p.device)
        ps, qs = [p], [q]
        t_max = int(limit.max()) if b else 0
        bar = _progress(t_max, progress, "rotate")
        with torch.inference_mode():
            for k in range(t_max):
                at_max = active & (n_steps >= limit)
                reason = torch.where(at_max, torch.full_like(reason, int(StopReason.MAX_ANGLE)), reason)
                active = active & ~at_max
                if not bool(active.any()):
                    break
                idx = active.nonzero()[:, 0]  # (B_active,)
                p_n, q_n, why, _ = self._step_tensor(p[idx], q[idx], axis_t[idx], sense_t[idx], area0[idx])
                ok = why == 0
                acc = idx[ok]
                p = p.clone()
                q = q.clone()
                p[acc] = p_n[ok]
                q[acc] = q_n[ok]
                n_steps[acc] += 1
                failed = idx[~ok]
                reason[failed] = why[~ok]
                active[failed] = False
                ps.append(p)
                qs.append(q)
                bar.update(1)
            at_max = active & (n_steps >= limit)
            reason = torch.where(at_max, torch.full_like(reason, int(StopReason.MAX_ANGLE)), reason)
            p_all = torch.stack(ps, 1)  # (B, T + 1, F, 3)
            q_all = torch.stack(qs, 1)  # (B, T + 1, F, J)
        bar.close()
        return Rollout(
            p=p_all.clone(), q=q_all.clone(), n_steps=n_steps.clone(), reason=reason.clone(),
            axis=axis_t.clone(), sense=sense_t.clone(),
        )  # fmt: skip


def _progress(total: int, enabled: bool, desc: str):
    import sys

    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not (enabled and sys.stderr.isatty()), leave=False)
