"""The analytical in-hand rotation planner (the data generator), after Montaño & Suárez (2019).

Each step turns the grasp by ``sense * step`` about the palm frame's X, Y or Z
axis through a pivot (the fingertip centroid or the thumb tip), and accepts the
step only if every feasibility check passes; otherwise the sequence stops with a
recorded reason. Two contact models (``AnalyticalSettings.contact``):

* ``"rolling"`` (default; the planner knows the object): the *object* turns by the
  step. Where a fingertip sphere touches the object (the object's surface point
  closest to the sphere's centre), the material point of the fingertip must move
  with the object's material point, as in rolling without slipping; the fingertip
  centres then move by whatever that asks, and the contacts roll over both
  surfaces from step to step;
* ``"rigid"``: the three fingertip centres turn rigidly (the contacts then roll, and
  a held object turns by a different angle; kept to compare with).

The joints come from the project IK (:func:`anfis_torch.hand.dls_ik`) for the
fingertip centres, warm-started at the current joints, so the joints of every
sample are the IK's posture of its fingertip centres, whatever the contact model.
``docs/analytical_planner.md`` derives the step and gives the source of each
check; the thresholds are ours (:class:`AnalyticalSettings`).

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
from typing import NamedTuple, Optional, Tuple

import torch
from torch import Tensor

from ..geometry import axis_rotation, grasp_area, tip_distances
from ..hand import FINGERS, TIP_RADIUS, AllegroHand, ChainParams, IKOptions, IKSettings, dls_ik, fk_jacobian, fk_pose
from .contact import Objects, capsule_contact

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
    "friction_margin",
    "rotate_tips",
]

_THUMB = FINGERS.index("f2")


class StopReason(IntEnum):
    """Why a step was refused / a sequence stopped (``ACCEPTED`` for an accepted step)."""

    ACCEPTED = 0
    MAX_ANGLE = 1  # reached theta_max of the axis
    IK_RESIDUAL = 2  # workspace: IK residual above tolerance
    JOINT_LIMIT = 3  # a joint closer to a limit than the margin
    FRICTION = 4  # squeeze direction outside the friction cone (rolling: the object's; rigid: pad proxy)
    DEGENERATE = 5  # grasp triangle area below the ratio of the initial one
    COLLISION = 6  # two fingertips closer than 2 r_tip + clearance
    PALM = 7  # a fingertip sphere touches the palm box
    FINGERTIP_EDGE = 8  # the contact rolled off the fingertip's usable cap
    CONTACT = 9  # the rolling step did not keep the contacts (no-slip or tangency error above tolerance)
    PHYSICS = 10  # the simulated object (MuJoCo, low friction) was lost soon after: set by the data generator, never by a check

    @property
    def label(self) -> str:
        return self.name.lower()


# check_state writes the codes as literals (TorchScript reads no module constants): keep them in step
assert (len(StopReason), StopReason.IK_RESIDUAL, StopReason.JOINT_LIMIT, StopReason.FRICTION, StopReason.DEGENERATE,
        StopReason.COLLISION, StopReason.PALM, StopReason.FINGERTIP_EDGE, StopReason.CONTACT,
        StopReason.PHYSICS) == (11, 2, 3, 4, 5, 6, 7, 8, 9, 10), \
    "check_state's literal StopReason codes are out of date"


@dataclass(frozen=True)
class AnalyticalSettings:
    """Parameters of the analytical planner (our choices; ``docs/analytical_planner.md``).

    Attributes:
        step_deg: rotation per step (paper: 0.5 deg).
        max_angle_deg: theta_max about X, Y, Z (paper: 35, 18, 60 deg).
        pivot: ``"centroid"`` of the three tips or ``"thumb"`` tip.
        contact: ``"rolling"`` (the object turns by the step; needs the objects) or ``"rigid"``
            (the fingertip centres turn by the step).
        ik_tol: IK residual accepted (m).
        joint_margin: smallest distance of a joint to its limits (rad).
        friction_mu: rigid model: the friction proxy compares each finger's squeeze
            direction (toward the grasp centroid) with its pad normal, cone half-angle
            atan(mu); 2.5 (68 deg) for rubber-covered sphere tips; ``math.inf`` turns it off.
        object_mu: rolling model: a grasp that holds must exist with every contact force within
            atan(mu) of the object's inward normal (the three forces meeting in one point,
            :func:`friction_margin`); 0.7, the lowest friction the physics checks run at.
        pad_axis: pad normal in the tip frame (x palmar, z out of the fingertip); the
            default points 45 deg between the two, at the middle of the usable cap of
            the tip sphere (a contact behind it would be on the nail side or the link).
        cap_deg: rolling model: the contact must stay within this angle of ``pad_axis``
            (the rubber of the fingertip: the sphere end and the palmar side of the distal link).
        pad_start: rolling model: the contact must lie at least this fraction of the way from
            the distal joint to the fingertip-sphere centre (the rubber's start on the link).
        contact_tol: rolling model: largest no-slip error of a contact's material point and
            largest gap or penetration of a fingertip sphere after a step (m).
        rolling_iters: rolling model: corrections of the fingertip-centre targets per step.
        min_area_ratio: smallest grasp-triangle area relative to the initial grasp.
        tip_clearance: extra distance between two tip spheres (m).
        palm_box: (centre (3,), half extents (3,)) of the palm collision box (m).
        ik: settings of the warm-started IK.
    """

    step_deg: float = 0.5
    max_angle_deg: tuple[float, float, float] = (35.0, 18.0, 60.0)
    pivot: str = "centroid"
    contact: str = "rolling"
    ik_tol: float = 1e-4
    joint_margin: float = 0.02
    friction_mu: float = 2.5
    object_mu: float = 0.7
    pad_axis: tuple[float, float, float] = (0.7071067811865476, 0.0, 0.7071067811865476)
    cap_deg: float = 75.0
    pad_start: float = 0.3
    contact_tol: float = 5e-5
    rolling_iters: int = 4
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
        if self.contact not in ("rolling", "rigid"):
            raise ValueError(f"expected contact 'rolling' or 'rigid', got {self.contact!r}")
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
        mu = self.object_mu if self.contact == "rolling" else self.friction_mu
        return PlannerOptions(
            step_rad=math.radians(self.step_deg),
            pivot_thumb=self.pivot == "thumb",
            ik_tol=self.ik_tol,
            joint_margin=self.joint_margin,
            cos_cone=-1.0 if math.isinf(mu) else math.cos(math.atan(mu)),
            cos_cap=math.cos(math.radians(self.cap_deg)),
            contact_tol=self.contact_tol,
            force_closure=self.contact == "rolling",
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
    cos_cap: float
    contact_tol: float
    force_closure: bool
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
        objects: the objects after the step (rolling model; ``None`` for the rigid one).
        contact_err: (B, F) no-slip and tangency error of the contacts (m; zeros for rigid).
        normal: (B, F, 3) outward contact normals of the objects at ``p_next`` (rolling model).
    """

    p_next: Tensor
    q_next: Tensor
    ok: Tensor
    reason: Tensor
    residual: Tensor
    objects: Objects | None = None
    contact_err: Tensor | None = None
    normal: Tensor | None = None


@dataclass(frozen=True)
class Rollout:
    """B rotation sequences, padded to the longest.

    Attributes:
        p: (B, T + 1, F, 3) tip positions; entries past ``n_steps`` repeat the last accepted state.
        q: (B, T + 1, F, J) joints, padded the same way.
        n_steps: (B,) accepted steps of each sequence.
        reason: (B,) int64 StopReason that ended each sequence.
        axis: (B,) int64 axis index; sense: (B,) int64 +1 / -1.
        obj_centre: (B, T + 1, 3), obj_rot: (B, T + 1, 3, 3) object poses (rolling model, else None).
        normal: (B, T + 1, F, 3) outward contact normals of the objects at ``p`` (when the objects were given).
    """

    p: Tensor
    q: Tensor
    n_steps: Tensor
    reason: Tensor
    axis: Tensor
    sense: Tensor
    obj_centre: Tensor | None = None
    obj_rot: Tensor | None = None
    normal: Tensor | None = None

    def cut(self, n_steps: Tensor, reason: int) -> "Rollout":
        """A copy whose runs end after ``n_steps (B,)`` steps where that is fewer than they took (those get
        ``reason``); rows past each run's new end repeat its last state, as past a stop."""
        n_new = torch.minimum(self.n_steps, n_steps.to(self.n_steps))
        t = torch.arange(self.p.shape[1])
        row = torch.minimum(t[None], n_new[:, None])  # (B, T+1) the state each row shows

        def take(x: Tensor | None) -> Tensor | None:
            if x is None:
                return None
            idx = row.reshape(row.shape + (1,) * (x.dim() - 2)).expand_as(x)
            return torch.gather(x, 1, idx)

        shorter = n_new < self.n_steps
        return Rollout(take(self.p), take(self.q), n_new, torch.where(shorter, torch.full_like(self.reason, int(reason)), self.reason),
                       self.axis, self.sense, take(self.obj_centre), take(self.obj_rot), take(self.normal))


def rotate_tips(p: Tensor, axis: Tensor, sense: Tensor, opt: PlannerOptions) -> Tensor:
    """Tips rotated rigidly by ``sense * step`` about the pivot: p (B, F, 3), axis (B,), sense (B,) -> (B, F, 3)."""
    rmat = axis_rotation(axis, sense.to(p.dtype) * opt.step_rad)  # (B, 3, 3)
    if opt.pivot_thumb:
        o = p[:, 1:2]  # (B, 1, 3) thumb tip (f2)
    else:
        o = p.mean(1, keepdim=True)  # (B, 1, 3) centroid
    return o + torch.matmul(p - o, rmat.transpose(-1, -2))


def _cone_fit(direction: Tensor, inward: Tensor, cos_cone: float) -> Tensor:
    """(B, F, 3) force directions -> (B,) the smallest ``cos(angle to the inward normal) - cos_cone``."""
    d = direction / torch.linalg.vector_norm(direction, dim=-1, keepdim=True).clamp_min(1e-12)
    return ((d * inward).sum(-1) - cos_cone).amin(-1)


def friction_margin(p: Tensor, inward: Tensor, cos_cone: float, force_closure: bool, reg: float = 0.05) -> Tensor:
    """How well a grasp that holds fits the friction cones: (B,) ``min_i cos(angle_i) - cos_cone`` (< 0: it slips).

    Without ``force_closure`` the grasp forces point from each contact to the contacts'
    centroid (what a planner without object knowledge squeezes along). With it, the best of
    the two ways three contact forces can hold an object without net force or moment:
    forces in one plane meeting in one point ``c`` (taken where the inward normal lines
    ``p_i + t d_i`` pass closest, ``argmin sum |(I - d_i d_i^T)(c - p_i)|^2 + reg |c - g|^2``,
    g the centroid), or parallel forces (along the principal direction of the normals, each
    finger pushing the way its normal points, as on two opposite flat faces).

    Args:
        p: (B, F, 3) contacts (fingertips); inward: (B, F, 3) unit inward normals (or, for the
            rigid model, the pad normals).

    Returns:
        (B,) margins.
    """
    g = p.mean(1, keepdim=True)  # (B, 1, 3)
    if not force_closure:
        return _cone_fit(g - p, inward, cos_cone)
    # sum_i (I - d_i d_i^T) + reg I = (F + reg) I - N^T N = V ((F + reg) - L) V^T with N^T N = V L V^T:
    # one eigendecomposition gives the meeting point and the principal direction (no solve)
    f = p.size(1)
    nt = inward.transpose(-1, -2)  # (B, 3, F)
    lam, vec = torch.linalg.eigh(torch.matmul(nt, inward))  # (B, 3), (B, 3, 3) ascending
    rhs = (f + reg) * g.transpose(-1, -2) - torch.matmul(nt, (inward * p).sum(-1, keepdim=True))  # (B, 3, 1)
    c = torch.matmul(vec, torch.matmul(vec.transpose(-1, -2), rhs) / ((f + reg) - lam).unsqueeze(-1))  # (B, 3, 1)
    axis = vec.select(-1, 2)  # (B, 3) principal direction of the normals
    # parallel forces: finger i pushes along sign(s_i) axis, s_i = axis . d_i, at cos = |s_i| to its normal
    parallel = (inward * axis.unsqueeze(1)).sum(-1).abs().amin(-1) - cos_cone  # (B,)
    return torch.maximum(_cone_fit(c.transpose(-1, -2) - p, inward, cos_cone), parallel)


def check_state(
    p: Tensor,
    q: Tensor,
    tip_rot: Tensor,
    residual: Tensor,
    area0: Optional[Tensor],
    t: PlannerTensors,
    opt: PlannerOptions,
    friction_dir: Tensor,
    contact_dir: Tensor,
    contact_err: Optional[Tensor],
) -> Tensor:
    """Feasibility checks of B hand states (tensor-only); the first failing check wins.

    Args:
        p: (B, F, 3) tips; q: (B, F, J) joints; tip_rot: (B, F, 3, 3) tip-frame rotations;
        residual: (B, F) IK residual (m); area0: (B,) initial grasp-triangle area (``None``:
            the degeneration check is skipped, as by a zero area);
        friction_dir: (B, F, 3) unit direction the squeeze must stay within ``acos(cos_cone)``
            of: the object's inward normal (rolling model) or the fingertip's pad normal (rigid
            model); see :func:`friction_margin`;
        contact_dir: (B, F, 3) unit direction from each sphere centre to its contact, which
            must stay within ``acos(cos_cap)`` of the pad normal (rigid model: the pad normal);
        contact_err: (B, F) no-slip and tangency error of the contacts (m; rigid model: zeros;
            ``None``: the check is skipped, as by zeros).

    Returns:
        (B,) int64 StopReason codes (0 = accepted).
    """
    pad = torch.matmul(tip_rot, t.pad)[..., 0]  # (B, F, 3) pad normal in the palm frame
    margin = torch.minimum(q - t.lower, t.upper - q).amin(-1)  # (B, F)
    palm_gap = torch.linalg.vector_norm(((p - t.palm_c).abs() - t.palm_h).clamp_min(0.0), dim=-1)  # (B, F)
    # the per-finger "below a bound" checks in one comparison (few ops: this runs at batch 1 in
    # the learned planner's step): JOINT_LIMIT, COLLISION, PALM, FINGERTIP_EDGE
    low = torch.stack([margin, tip_distances(p), palm_gap, (contact_dir * pad).sum(-1)], 1)  # (B, 4, F = 3)
    bound = torch.tensor([[opt.joint_margin], [opt.min_dist], [opt.tip_radius], [opt.cos_cap]], dtype=p.dtype,
                         device=p.device)  # (4, 1)
    checks = [
        (residual > opt.ik_tol).any(-1, keepdim=True),
        (friction_margin(p, friction_dir, opt.cos_cone, opt.force_closure) < 0).unsqueeze(1),
        (low < bound).any(-1),
    ]
    codes = [2, 4, 3, 6, 7, 8]  # IK_RESIDUAL, FRICTION, JOINT_LIMIT, COLLISION, PALM, FINGERTIP_EDGE
    if area0 is not None:
        checks.append((grasp_area(p) < opt.min_area_ratio * area0).unsqueeze(1))
        codes.append(5)  # DEGENERATE
    if contact_err is not None:
        checks.append((contact_err > opt.contact_tol).any(-1, keepdim=True))
        codes.append(9)  # CONTACT
    bad = torch.cat(checks, 1)  # (B, K)
    # the codes grow in the order of the checks, so the first failing check has the smallest code
    first = torch.where(bad, torch.tensor(codes, device=p.device), 10).amin(1)  # (B,), 10: none failed
    return torch.where(first < 10, first, 0)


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
    """One step of the rigid model for B grasps (tensor-only, TorchScript-able).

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
    pad = torch.matmul(tip_rot, t.pad)[..., 0]  # (B, F, 3)
    reason = check_state(p_next, q_next, tip_rot, residual, area0, t, opt, pad, pad, torch.zeros_like(residual))
    return p_next, q_next, reason, residual


class AnalyticalPlanner:
    """The planner for a tripod grasp of f1 (index), f2 (thumb), f3 (middle).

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

    @property
    def rolling(self) -> bool:
        return self.settings.contact == "rolling"

    # ------------------------------------------------------------------ checks
    def check(self, p: Tensor, q: Tensor, residual: Tensor, area0: Tensor, objects: Objects | None = None) -> Tensor:
        """Feasibility checks of B hand states (see :func:`check_state`).

        Args:
            p: (B, F, 3) tips; q: (B, F, J) joints; residual: (B, F) IK residual (m);
            area0: (B,) grasp-triangle area of the initial grasp;
            objects: the held objects (needed by the rolling model).

        Returns:
            (B,) int64 StopReason, ACCEPTED where every check passes.
        """
        with torch.inference_mode():
            _, tip_rot = self.hand.tip_pose_f(q)
            friction, contact, err = self._contact_terms(p, tip_rot, objects)
            reason = check_state(p, q, tip_rot, residual, area0, self.tensors, self.options, friction, contact, err)
        return reason.clone()

    def normals(self, p: Tensor, q: Tensor, objects: Objects) -> Tensor:
        """Outward contact normals of the objects where the fingertips touch them: (B, F, 3)."""
        return self.contacts(p, q, objects)[1]

    def contacts(self, p: Tensor, q: Tensor, objects: Objects) -> tuple[Tensor, Tensor]:
        """Where the fingertips touch the objects: ``along`` (B, F), the contact's position along each
        capsule fingertip (1: the sphere end, less: its side), and the outward normals (B, F, 3)
        there (what :meth:`step_about_normals` needs of the object)."""
        with torch.inference_mode():
            _, tip_rot = self.hand.tip_pose_f(q)
            t, _, normal, _ = self._contacts(p, tip_rot, objects)
            return t.clone(), normal.clone()

    def _distal_joints(self, p: Tensor, tip_rot: Tensor) -> Tensor:
        """(B, F, 3) distal joints, the root of each capsule fingertip, from the fingertip-sphere centres
        ``p`` (B, F, 3) and the distal-link rotations ``tip_rot`` (B, F, 3, 3)."""
        return p - torch.matmul(tip_rot, self.hand.chain.tip)[..., 0]

    def _contacts(self, p: Tensor, tip_rot: Tensor, objects: Objects) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Where the capsule fingertips touch the objects (:func:`~.contact.capsule_contact`).

        Args:
            p: (B, F, 3) fingertip-sphere centres; tip_rot: (B, F, 3, 3) distal-link rotations.

        Returns:
            t (B, F) position along the fingertip (1: the sphere end), point (B, F, 3) on the
            object, outward normal (B, F, 3), gap (B, F) between fingertip and object (m).
        """
        t, point, normal, dist = capsule_contact(objects, self._distal_joints(p, tip_rot), p)
        return t, point, normal, dist - self.options.tip_radius

    def _contact_terms(self, p: Tensor, tip_rot: Tensor, objects: Objects | None) -> tuple[Tensor, Tensor, Tensor]:
        """friction_dir, contact_dir (B, F, 3) and the tangency error (B, F) of :func:`check_state`.

        Rolling model: the squeeze must stay in the object's friction cone about the inward
        normal; the contact must lie on the fingertip's rubber, within ``cap_deg`` of the pad
        axis and no nearer the distal joint than ``pad_start`` of the fingertip (a contact
        there reads as a direction opposite the pad, which no cap passes).
        """
        if not self.rolling:
            pad = torch.matmul(tip_rot, self.tensors.pad)[..., 0]
            return pad, pad, torch.zeros_like(p[..., 0])
        if objects is None:
            raise ValueError("expected the held objects for the rolling contact model, got none")
        t, _, normal, gap = self._contacts(p, tip_rot, objects)
        pad = torch.matmul(tip_rot, self.tensors.pad)[..., 0]
        contact_dir = torch.where((t >= self.settings.pad_start)[..., None], -normal, -pad)
        return -normal, contact_dir, gap.abs()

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
        objects: Objects | None = None,
    ) -> StepResult:
        """One rotation step (one planner iteration) of B grasps.

        Args:
            p: (B, F, 3) current tip positions; q: (B, F, J) current joints (the IK warm start).
            axis: int or (B,) in {0, 1, 2} for X, Y, Z; sense: int or (B,) in {+1, -1}.
            area0: (B,) initial grasp-triangle area for the degeneration check (default: that of ``p``).
            objects: the B held objects (the rolling model needs them).

        Returns:
            StepResult with p_next (B, F, 3), q_next (B, F, J), ok (B,), reason (B,), residual (B, F),
            and, for the rolling model, the objects after the step and the contact errors.
        """
        p, q, axis_t, sense_t = self._inputs(p, q, axis, sense)
        with torch.inference_mode():
            if area0 is None:
                area0 = grasp_area(p)
            p_next, q_next, reason, residual, obj, err, normal = self._step(p, q, axis_t, sense_t, area0, objects)
        return StepResult(
            p_next=p_next.clone(), q_next=q_next.clone(), ok=reason == 0, reason=reason.clone(),
            residual=residual.clone(), objects=obj, contact_err=err.clone(),
            normal=None if normal is None else normal.clone(),
        )  # fmt: skip

    def _step(self, p: Tensor, q: Tensor, axis: Tensor, sense: Tensor, area0: Tensor, objects: Objects | None):
        if not self.rolling:
            out = planner_step(p, q, axis, sense, area0, self.hand.chain, self.tensors, self.options, self.ik_options)
            return (*out, None, torch.zeros_like(out[3]), None)
        if objects is None:
            raise ValueError("expected the held objects for the rolling contact model, got none")
        return self._rolling_step(p, q, axis, sense, area0, objects)

    def _rolling_step(self, p: Tensor, q: Tensor, axis: Tensor, sense: Tensor, area0: Tensor, objects: Objects):
        """The rolling model's step (``docs/analytical_planner.md``): :meth:`_roll` about the contacts
        the fingertips have on ``objects``, the objects moved by the step, and the checks."""
        chain, t, opt = self.hand.chain, self.tensors, self.options
        _, tip_rot = fk_pose(q, chain)
        t_c, contact, normal, _ = self._contacts(p, tip_rot, objects)  # the object's point nearest each fingertip
        q_next, p_next, residual, err, rmat, pivot = self._roll(p, q, axis, sense, tip_rot, t_c, contact, normal)
        moved = objects.moved(rmat, pivot[:, 0])
        _, tip_rot = fk_pose(q_next, chain)
        friction, contact_dir, gap = self._contact_terms(p_next, tip_rot, moved)
        err = torch.maximum(err, gap)
        reason = check_state(p_next, q_next, tip_rot, residual, area0, t, opt, friction, contact_dir, err)
        return p_next, q_next, reason, residual, moved, err, -friction

    def step_about_normals(self, p: Tensor, q: Tensor, normal: Tensor, axis: int | Tensor, sense: int | Tensor,
                           along: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The rolling step about given contact normals, with no object: what the step needs of the object.

        The rolling step (:meth:`step`) asks of the object only where it touches each fingertip
        and its normal there: with the contact ``t`` along the capsule fingertip (1: the sphere
        end) and no gap it is ``a + t (c - a) - r n`` (``a`` the distal joint, ``c`` the sphere
        centre), so the step is a function of the fingertips, the joints, the normals and ``t``
        alone, not of the object's shape or curvature (``docs/folds.md``, "What the step needs of
        the object"). No checks: this is the step, not whether to take it.

        Args:
            p: (B, F, 3) fingertip-sphere centres; q: (B, F, J) joints (the IK warm start);
            normal: (B, F, 3) outward unit normals of the object where it touches the fingertips;
            axis: int or (B,) in {0, 1, 2}; sense: int or (B,) in {+1, -1};
            along: (B, F) the contacts' ``t`` in [0, 1] (default 1: the sphere ends touch).

        Returns:
            p_next (B, F, 3), q_next (B, F, J).
        """
        p, q, axis_t, sense_t = self._inputs(p, q, axis, sense)
        normal = torch.as_tensor(normal, dtype=p.dtype, device=p.device)
        if normal.shape != p.shape:
            raise ValueError(f"expected normal of shape {tuple(p.shape)} (as p), got {tuple(normal.shape)}")
        length = torch.linalg.vector_norm(normal, dim=-1)
        if not bool(((length - 1.0).abs() < 1e-6).all()):
            raise ValueError(f"expected unit normals, got lengths {length.min().item():.6g}-{length.max().item():.6g}")
        if along is None:
            along = torch.ones_like(p[..., 0])
        along = torch.as_tensor(along, dtype=p.dtype, device=p.device)
        if along.shape != p.shape[:-1] or not bool(((along >= 0) & (along <= 1)).all()):
            raise ValueError(f"expected along of shape {tuple(p.shape[:-1])} in [0, 1], got {tuple(along.shape)} "
                             f"in [{along.min().item():.3g}, {along.max().item():.3g}]")
        with torch.inference_mode():
            _, tip_rot = fk_pose(q, self.hand.chain)
            joint = self._distal_joints(p, tip_rot)
            contact = joint + along[..., None] * (p - joint) - self.options.tip_radius * normal
            q_next, p_next, *_ = self._roll(p, q, axis_t, sense_t, tip_rot, along, contact, normal)
        return p_next.clone(), q_next.clone()

    def _roll(self, p: Tensor, q: Tensor, axis: Tensor, sense: Tensor, tip_rot: Tensor, t_c: Tensor, contact: Tensor,
              normal: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """The rolling step about the contacts ``contact`` (B, F, 3) on the object, outward normals
        ``normal`` (B, F, 3) there, at ``t_c`` (B, F) along each capsule fingertip.

        With ``x`` the object's surface point nearest a fingertip sphere, ``m`` the sphere's
        material point facing it and ``R`` the step's rotation about the pivot ``o``, ``m``
        must move to ``m* = o + R (x - o)``, where the object's point goes.
        The fingertip centre target ``c*`` starts at ``o + R (c - o)`` and takes Newton
        steps on the remaining no-slip error ``e = m* - m(IK(c*))``: along the IK's
        postures ``dq = J_c^+ dc``, so ``dm/dc = J_m J_c^+`` (the Jacobians of the centre and
        of the material point). The joints are the IK's posture of the centres throughout.

        Returns:
            q_next (B, F, J), p_next (B, F, 3), IK residual (B, F), no-slip error (B, F), the step's
            rotation (B, 3, 3), the pivot (B, 1, 3).
        """
        chain, t, opt = self.hand.chain, self.tensors, self.options
        rmat = axis_rotation(axis, sense.to(p.dtype) * opt.step_rad)  # (B, 3, 3)
        pivot = p[:, 1:2] if opt.pivot_thumb else p.mean(1, keepdim=True)  # (B, 1, 3)
        # the fingertip's material point facing the contact, on the capsule (distal-link frame); it goes
        # where the object's point goes, which also closes any gap or penetration left by the previous step
        m_local = t_c[..., None, None] * chain.tip + torch.matmul(
            tip_rot.transpose(-1, -2), (-opt.tip_radius * normal)[..., None])  # (B, F, 3, 1)
        chain_m = chain._replace(tip=m_local)  # the material point as the "tip" of each finger
        m_target = pivot + torch.matmul(contact - pivot, rmat.transpose(-1, -2))  # (B, F, 3)
        c_target = pivot + torch.matmul(p - pivot, rmat.transpose(-1, -2))
        q_next, p_next, residual = q, p, torch.zeros_like(p[..., 0])
        err = torch.full_like(residual, float("inf"))
        # a finger whose contact point meets its target stays as it is while the others iterate, so
        # each finger's step does not depend on the rest of the batch (every IK call also pulls the
        # joints along the finger's null space: more calls, another posture)
        open_ = torch.ones_like(residual, dtype=torch.bool)  # (B, F) still iterating
        for _ in range(self.settings.rolling_iters):
            q_new, p_new, _, _ = dls_ik(c_target, q_next, t.q_rest, t.lower, t.upper, chain, self.ik_options)
            q_next = torch.where(open_[..., None], q_new, q_next)
            p_next = torch.where(open_[..., None], p_new, p_next)
            residual = torch.linalg.vector_norm(c_target - p_next, dim=-1)
            m_now, jac_m = fk_jacobian(q_next, chain_m)  # (B, F, 3), (B, F, 3, J)
            slip = m_target - m_now  # (B, F, 3)
            err = torch.linalg.vector_norm(slip, dim=-1)
            open_ = open_ & (err >= 0.1 * opt.contact_tol)
            if not bool(open_.any()):
                break
            # Newton on c*: along the IK's postures dq = J_c^+ dc, so dm = J_m J_c^+ dc
            _, jac_c = fk_jacobian(q_next, chain)
            jc_t = jac_c.transpose(-1, -2)  # (B, F, J, 3)
            dm_dc = torch.matmul(jac_m, torch.matmul(jc_t, torch.linalg.inv(torch.matmul(jac_c, jc_t))))  # (B, F, 3, 3)
            step = torch.linalg.solve(dm_dc, slip[..., None])[..., 0]
            c_target = c_target + torch.where(open_[..., None], step, torch.zeros_like(step))
        return q_next, p_next, residual, err, rmat, pivot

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
        objects: Objects | None = None,
    ) -> Rollout:
        """Rotate B grasps until each stops (theta_max or a failed check); all sequences batched.

        Args:
            p0: (B, F, 3) initial tips (FK of ``q0``); q0: (B, F, J) initial joints.
            axis: int or (B,) in {0, 1, 2}; sense: int or (B,) in {+1, -1}.
            max_steps: optional cap below theta_max / step.
            progress: show a tqdm bar (only on a tty).
            objects: the B held objects at the start (the rolling model needs them).

        Returns:
            Rollout with p (B, T + 1, F, 3), q (B, T + 1, F, J), n_steps (B,), reason (B,), and
            the object poses (rolling model).
        """
        p, q, axis_t, sense_t = self._inputs(p0, q0, axis, sense)
        b = p.shape[0]
        if self.rolling and (objects is None or objects.shape.shape[0] != b):
            raise ValueError(f"expected {b} held objects for the rolling contact model, got "
                             f"{None if objects is None else objects.shape.shape[0]}")
        limit = self._max_steps[axis_t]  # (B,)
        if max_steps is not None:
            limit = limit.clamp(max=max_steps)
        area0 = grasp_area(p)
        n_steps = torch.zeros(b, dtype=torch.int64, device=p.device)
        reason = torch.zeros(b, dtype=torch.int64, device=p.device)
        active = torch.ones(b, dtype=torch.bool, device=p.device)
        ps, qs = [p], [q]
        cs, rs = ([objects.centre], [objects.rot]) if self.rolling else ([], [])
        ns = [self.normals(p, q, objects)] if objects is not None else []
        obj = objects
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
                sub = obj[idx] if obj is not None else None
                p_n, q_n, why, _, moved, _, normal = self._step(p[idx], q[idx], axis_t[idx], sense_t[idx], area0[idx], sub)
                ok = why == 0
                acc = idx[ok]
                p = p.clone()
                q = q.clone()
                p[acc] = p_n[ok]
                q[acc] = q_n[ok]
                if moved is not None:
                    centre, rot = obj.centre.clone(), obj.rot.clone()
                    centre[acc], rot[acc] = moved.centre[ok], moved.rot[ok]
                    obj = Objects(obj.shape, obj.size, centre, rot)
                    cs.append(centre)
                    rs.append(rot)
                if ns:  # contact normals of the states reached (the rigid model leaves the objects in place)
                    nrm = ns[-1].clone()
                    nrm[acc] = normal[ok] if normal is not None else self.normals(p[acc], q[acc], obj[acc])
                    ns.append(nrm)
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
            c_all = torch.stack(cs, 1).clone() if cs else None  # (B, T + 1, 3)
            r_all = torch.stack(rs, 1).clone() if rs else None  # (B, T + 1, 3, 3)
            n_all = torch.stack(ns, 1).clone() if ns else None  # (B, T + 1, F, 3)
        bar.close()
        return Rollout(
            p=p_all.clone(), q=q_all.clone(), n_steps=n_steps.clone(), reason=reason.clone(),
            axis=axis_t.clone(), sense=sense_t.clone(), obj_centre=c_all, obj_rot=r_all, normal=n_all,
        )  # fmt: skip
