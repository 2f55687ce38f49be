"""The analytical in-hand rotation planner (the data generator), after Montaño & Suárez (2019).

Each step rotates the three fingertip points rigidly by ``sense * step`` about
the palm frame's X, Y or Z axis through a pivot (the contact centroid or the
thumb tip), solves the position-only IK warm-started at the current joints
(:func:`anfis_torch.hand.dls_ik`), and accepts the step only if every
feasibility check passes; otherwise the sequence stops with a recorded reason.
``docs/analytical_planner.md`` gives the source of each check; the thresholds
are ours (:class:`AnalyticalSettings`).

Fingertip points are the tip-sphere centres (FK of a fixed point of each
finger), so the joints of a sample are a function of its fingertip points.

The tensor kernels (:func:`rotate_tips`, :func:`check_state`,
:func:`planner_step`) take the hand and the settings as named structures
(:class:`~anfis_torch.hand.ChainParams`, :class:`PlannerTensors`,
:class:`PlannerOptions`, :class:`~anfis_torch.hand.IKOptions`) and are
TorchScript-able.

Shapes: B batch (independent sequences), F fingers (f1, f2, f3), J joints, T steps.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple, Tuple

import torch
from torch import Tensor

from ..geometry import axis_rotation, grasp_area, tip_distances
from ..hand import FINGERS, TIP_RADIUS, AllegroHand, ChainParams, IKOptions, IKSettings, dls_ik

__all__ = [
    "AnalyticalPlanner",
    "AnalyticalSettings",
    "PlannerOptions",
    "PlannerTensors",
    "Rollout",
    "StepResult",
    "StopReason",
    "check_state",
    "planner_step",
    "rotate_tips",
]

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
class AnalyticalSettings:
    """Parameters of the analytical planner (our choices; ``docs/analytical_planner.md``).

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

    def options(self) -> "PlannerOptions":
        """The scalar settings as the kernels take them."""
        return PlannerOptions(
            step_rad=math.radians(self.step_deg),
            pivot_thumb=self.pivot == "thumb",
            ik_tol=self.ik_tol,
            joint_margin=self.joint_margin,
            cos_cone=-1.0 if math.isinf(self.friction_mu) else math.cos(math.atan(self.friction_mu)),
            min_area_ratio=self.min_area_ratio,
            min_dist=2 * TIP_RADIUS + self.tip_clearance,
            tip_radius=TIP_RADIUS,
        )


class PlannerOptions(NamedTuple):
    """Scalar settings of the kernels (from :meth:`AnalyticalSettings.options`)."""

    step_rad: float
    pivot_thumb: bool
    ik_tol: float
    joint_margin: float
    cos_cone: float
    min_area_ratio: float
    min_dist: float
    tip_radius: float


class PlannerTensors(NamedTuple):
    """Constant tensors of the kernels.

    Attributes:
        q_rest: (F, J) rest posture of the IK; lower, upper: (F, J) joint limits;
        pad: (3, 1) pad normal in the tip frame; palm_c, palm_h: (3,) palm box centre, half extents.
    """

    q_rest: Tensor
    lower: Tensor
    upper: Tensor
    pad: Tensor
    palm_c: Tensor
    palm_h: Tensor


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

    p_next: Tensor
    q_next: Tensor
    ok: Tensor
    reason: Tensor
    residual: Tensor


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

    p: Tensor
    q: Tensor
    n_steps: Tensor
    reason: Tensor
    axis: Tensor
    sense: Tensor


def rotate_tips(p: Tensor, axis: Tensor, sense: Tensor, opt: PlannerOptions) -> Tensor:
    """Tips rotated rigidly by ``sense * step`` about the pivot: p (B, F, 3), axis (B,), sense (B,) -> (B, F, 3)."""
    rmat = axis_rotation(axis, sense.to(p.dtype) * opt.step_rad)  # (B, 3, 3)
    if opt.pivot_thumb:
        o = p[:, 1:2]  # (B, 1, 3) thumb tip (f2)
    else:
        o = p.mean(1, keepdim=True)  # (B, 1, 3) centroid
    return o + torch.matmul(p - o, rmat.transpose(-1, -2))


def check_state(
    p: Tensor, q: Tensor, tip_rot: Tensor, residual: Tensor, area0: Tensor, t: PlannerTensors, opt: PlannerOptions
) -> Tensor:
    """Feasibility checks of B hand states (tensor-only); the first failing check wins.

    Args:
        p: (B, F, 3) tips; q: (B, F, J) joints; tip_rot: (B, F, 3, 3) tip-frame rotations;
        residual: (B, F) IK residual (m); area0: (B,) initial grasp-triangle area.

    Returns:
        (B,) int64 StopReason codes (0 = accepted).
    """
    u = p.mean(1, keepdim=True) - p  # (B, F, 3) squeeze direction toward the grasp centre
    u = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True).clamp_min(1e-12)
    normal = torch.matmul(tip_rot, t.pad)[..., 0]  # (B, F, 3) pad normal in the palm frame
    margin = torch.minimum(q - t.lower, t.upper - q).amin(-1)  # (B, F)
    palm_gap = torch.linalg.vector_norm(((p - t.palm_c).abs() - t.palm_h).clamp_min(0.0), dim=-1)  # (B, F)
    bad = torch.stack(
        [
            (residual > opt.ik_tol).any(-1),
            (margin < opt.joint_margin).any(-1),
            ((u * normal).sum(-1) < opt.cos_cone).any(-1),
            grasp_area(p) < opt.min_area_ratio * area0,
            (tip_distances(p) < opt.min_dist).any(-1),
            (palm_gap < opt.tip_radius).any(-1),
        ],
        1,
    )  # (B, 6) in the order IK_RESIDUAL .. PALM
    first = torch.argmax(bad.to(torch.int64), dim=1) + 2  # (B,) code of the first failing check
    return torch.where(bad.any(1), first, torch.zeros_like(first))


def planner_step(
    p: Tensor,
    q: Tensor,
    axis: Tensor,
    sense: Tensor,
    area0: Tensor,
    chain: ChainParams,
    t: PlannerTensors,
    opt: PlannerOptions,
    ik: IKOptions,
) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """One planner iteration for B grasps (tensor-only, TorchScript-able).

    Rotates the tips rigidly about the pivot, solves the warm-started IK, checks the result.

    Args:
        p: (B, F, 3) tips; q: (B, F, J) joints; axis: (B,) int64; sense: (B,) int64 +-1;
        area0: (B,) initial grasp-triangle area; chain, t, opt, ik: the hand and the settings.

    Returns:
        p_next (B, F, 3), q_next (B, F, J), reason (B,) int64, residual (B, F).
    """
    target = rotate_tips(p, axis, sense, opt)  # (B, F, 3)
    q_next, p_next, tip_rot, _ = dls_ik(target, q, t.q_rest, t.lower, t.upper, chain, ik)
    residual = torch.linalg.vector_norm(target - p_next, dim=-1)  # (B, F)
    reason = check_state(p_next, q_next, tip_rot, residual, area0, t, opt)
    return p_next, q_next, reason, residual


class AnalyticalPlanner:
    """Rigid-rotation planner for a tripod grasp of f1 (index), f2 (thumb), f3 (middle).

    Args:
        hand: the hand model (its dtype and device are used throughout).
        settings: planner parameters.
    """

    def __init__(self, hand: AllegroHand, settings: AnalyticalSettings | None = None) -> None:
        self.hand = hand
        self.settings = settings or AnalyticalSettings()
        s = self.settings
        kw = dict(dtype=hand.dtype, device=hand.device)
        pad = torch.tensor(s.pad_axis, **kw)
        self.tensors = PlannerTensors(
            q_rest=hand.q_rest_f, lower=hand.lower_f, upper=hand.upper_f, pad=(pad / pad.norm())[:, None],
            palm_c=torch.tensor(s.palm_box[0], **kw), palm_h=torch.tensor(s.palm_box[1], **kw),
        )  # fmt: skip
        self.options = s.options()
        self.ik_options = s.ik.options()
        self._max_steps = torch.tensor([s.max_steps(a) for a in range(3)], device=hand.device)

    # ------------------------------------------------------------------ checks
    def check(self, p: Tensor, q: Tensor, residual: Tensor, area0: Tensor) -> Tensor:
        """Feasibility checks of B hand states (see :func:`check_state`).

        Args:
            p: (B, F, 3) tips; q: (B, F, J) joints; residual: (B, F) IK residual (m);
            area0: (B,) grasp-triangle area of the initial grasp.

        Returns:
            (B,) int64 StopReason, ACCEPTED where every check passes.
        """
        with torch.inference_mode():
            _, tip_rot = self.hand.tip_pose_f(q)
            reason = check_state(p, q, tip_rot, residual, area0, self.tensors, self.options)
        return reason.clone()

    # ------------------------------------------------------------------ one step
    def targets(self, p: Tensor, axis: Tensor, sense: Tensor) -> Tensor:
        """Rigidly rotated tips: p (B, F, 3), axis (B,), sense (B,) -> (B, F, 3)."""
        return rotate_tips(p, axis, sense, self.options)

    def step(
        self,
        p: Tensor,
        q: Tensor,
        axis: int | Tensor,
        sense: int | Tensor,
        area0: Tensor | None = None,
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
            out = self._step(p, q, axis_t, sense_t, area0)
        p_next, q_next, reason, residual = (x.clone() for x in out)  # normal tensors outside inference mode
        return StepResult(p_next=p_next, q_next=q_next, ok=reason == 0, reason=reason, residual=residual)

    def _step(self, p: Tensor, q: Tensor, axis: Tensor, sense: Tensor, area0: Tensor):
        return planner_step(p, q, axis, sense, area0, self.hand.chain, self.tensors, self.options, self.ik_options)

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
        p0: Tensor,
        q0: Tensor,
        axis: int | Tensor,
        sense: int | Tensor,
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
        from tqdm.auto import tqdm

        bar = tqdm(total=t_max, desc="rotate", disable=not (progress and sys.stderr.isatty()), leave=False)
        with torch.inference_mode():
            for _ in range(t_max):
                at_max = active & (n_steps >= limit)
                reason = torch.where(at_max, torch.full_like(reason, int(StopReason.MAX_ANGLE)), reason)
                active = active & ~at_max
                if not bool(active.any()):
                    break
                idx = active.nonzero()[:, 0]  # (B_active,)
                p_n, q_n, why, _ = self._step(p[idx], q[idx], axis_t[idx], sense_t[idx], area0[idx])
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
