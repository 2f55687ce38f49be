"""The one inverse kinematics of the fingers: damped least squares with a null-space pull.

A finger has J = 4 joints for a 3-D tip position, so one degree of freedom is
redundant. This solver resolves it the same way for every caller (data
generation, the analytical planner, the evaluation, the deploy side): among the
joint vectors inside the limits that reach the target, it converges to the one
closest to a fixed rest posture ``q_rest`` (the stationary point of
``|q - q_rest|^2`` on the self-motion manifold). Each iteration takes the damped
least-squares step on the 3x4 position Jacobian plus the projection of
``k (q_rest - q)`` onto its null space, then clamps to the limits:

    z  = k (q_rest - q),   e = target - p(q)
    dq = J^T (J J^T + l^2 I)^-1 e + (I - J^T (J J^T + m^2 I)^-1 J) z,   m << l

(Nakamura & Hanafusa 1986 for the null-space term, Wampler 1986 / Nakamura 1986
for the damping). Iterations continue until the joint step is below tolerance, so
the returned joints depend on the target only, not on the warm start (up to about
``step_tol``), as long as both starts lie in the same basin. ``docs/kinematics.md``
has the derivation.

Shapes: B batch, F fingers, J joints per finger.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Tuple

import torch
from torch import Tensor

from .chain import ChainParams, fk_jacobian, fk_pose

__all__ = ["IKOptions", "IKResult", "IKSettings", "dls_ik", "solve_ik"]


class IKOptions(NamedTuple):
    """The numbers of the iteration, as the tensor kernel :func:`dls_ik` takes them (see :class:`IKSettings`)."""

    step_tol: float
    max_iters: int
    damping: float
    null_damping: float
    null_gain: float
    max_step: float


@dataclass(frozen=True)
class IKSettings:
    """Parameters of :func:`solve_ik`.

    Attributes:
        tol: residual (m) below which a finger counts as converged (0.1 mm).
        step_tol: the iterations stop once every finger's largest joint step is below it (rad).
        max_iters: iteration cap.
        damping: lambda of the damped least squares of the task step (m).
        null_damping: damping of the null-space projector (m), << damping.
        null_gain: k of the null-space pull toward the rest posture (0 < k <= 1).
        max_step: largest joint change per iteration (rad); larger steps are scaled.
    """

    tol: float = 1e-4
    step_tol: float = 1e-6
    max_iters: int = 100
    damping: float = 1e-3
    null_damping: float = 1e-6
    null_gain: float = 1.0
    max_step: float = 0.3

    def __post_init__(self) -> None:
        if not (self.tol > 0 and self.step_tol > 0 and self.max_iters >= 1 and self.max_step > 0):
            raise ValueError(f"expected positive tolerances, max_iters >= 1 and max_step > 0, got {self}")
        if not 0 < self.null_gain <= 1:
            raise ValueError(f"expected 0 < null_gain <= 1, got {self.null_gain}")
        if not 0 < self.null_damping < self.damping:
            raise ValueError(f"expected 0 < null_damping < damping, got {self.null_damping} and {self.damping}")

    def options(self) -> IKOptions:
        return IKOptions(self.step_tol, self.max_iters, self.damping, self.null_damping, self.null_gain, self.max_step)


@dataclass(frozen=True)
class IKResult:
    """Outcome of a batched IK solve.

    Attributes:
        q: (B, F, J) joint angles, inside the limits.
        p: (B, F, 3) tip positions reached, FK of ``q``.
        residual: (B, F) distance to the target in metres.
        converged: (B, F) bool, ``residual <= tol``.
        iterations: iterations run (one count for the whole batch).
    """

    q: Tensor
    p: Tensor
    residual: Tensor
    converged: Tensor
    iterations: int


def _dls_step(jac: Tensor, e: Tensor, z: Tensor, damp: Tensor) -> Tensor:
    """One DLS step with a null-space term.

    ``dq = J^T (J J^T + l^2 I)^-1 e + (I - J^T (J J^T + m^2 I)^-1 J) z``: the task part
    is damped (l), the null-space projector nearly exact (m << l), so the pull toward
    the rest posture leaves no bias in the converged residual.

    Args:
        jac: (B, F, 3, J), e: (B, F, 3), z: (B, F, J), damp: (2, 3, 3) diag(l^2), diag(m^2).

    Returns:
        dq: (B, F, J).
    """
    jt = jac.transpose(-1, -2)  # (B, F, J, 3)
    a = torch.matmul(jac, jt)[..., None, :, :] + damp  # (B, F, 2, 3, 3)
    rhs = torch.stack([e, torch.matmul(jac, z[..., None])[..., 0]], -2)[..., None]  # (B, F, 2, 3, 1)
    x = torch.linalg.solve(a, rhs)[..., 0]  # (B, F, 2, 3)
    return z + torch.matmul(jt, (x[..., 0, :] - x[..., 1, :])[..., None])[..., 0]


def dls_ik(
    target: Tensor, q0: Tensor, q_rest: Tensor, lower: Tensor, upper: Tensor, chain: ChainParams, opt: IKOptions
) -> Tuple[Tensor, Tensor, Tensor, int]:
    """The DLS iterations (tensor-only, TorchScript-able; see the module docstring).

    A finger stops moving once its largest joint step falls below ``step_tol`` (at the
    solution, or stuck against a limit), so each finger's result does not depend on the
    rest of the batch; the loop ends when all have stopped or after ``max_iters`` steps.

    Args:
        target: (B, F, 3) tip targets in the palm frame (m).
        q0: (B, F, J) warm start.
        q_rest: (F, J) or (B, F, J) rest posture of the null-space pull.
        lower, upper: (F, J) joint limits.
        chain: the F fingers.
        opt: iteration numbers.

    Returns:
        q (B, F, J) solution, p (B, F, 3) its tip positions, r (B, F, 3, 3) tip-frame
        rotations, iterations run.
    """
    eye = torch.eye(3, dtype=target.dtype, device=target.device)
    damp = torch.stack([eye * (opt.damping * opt.damping), eye * (opt.null_damping * opt.null_damping)])  # (2, 3, 3)
    q = torch.minimum(torch.maximum(q0, lower), upper)  # (B, F, J)
    gain = torch.full_like(q[..., :1], opt.null_gain)  # (B, F, 1)
    dq_prev = torch.zeros_like(q)  # (B, F, J)
    running = torch.ones_like(gain)  # (B, F, 1): 1 until the finger's step falls below step_tol
    it = 0
    while it < opt.max_iters:
        p, jac = fk_jacobian(q, chain)  # (B, F, 3), (B, F, 3, J)
        e = target - p  # (B, F, 3)
        z = gain * (q_rest - q)  # (B, F, J)
        dq = _dls_step(jac, e, z, damp)  # (B, F, J)
        # joints at a limit that the step pushes outward leave the problem (active set)
        at_lower = q <= lower
        at_upper = q >= upper
        if bool((at_lower | at_upper).any()):
            blocked = (at_lower & (dq < 0)) | (at_upper & (dq > 0))  # (B, F, J)
            keep = (~blocked).to(q.dtype)
            dq = _dls_step(jac * keep.unsqueeze(-2), e, z * keep, damp)
        big = dq.abs().amax(-1, keepdim=True)  # (B, F, 1)
        dq = dq * torch.clamp(opt.max_step / big.clamp_min(1e-300), max=1.0)
        # per-finger adaptive null-space gain: halve it when the step reverses (the
        # Gauss-Newton null-space step overshoots near singular configurations), let it
        # grow back by 1.5x per iteration otherwise
        flip = (dq * dq_prev).sum(-1, keepdim=True) < 0  # (B, F, 1)
        gain = torch.where(flip, gain * 0.5, torch.clamp(gain * 1.5, max=opt.null_gain))
        dq_prev = dq
        q = torch.minimum(torch.maximum(q + dq * running, lower), upper)
        it += 1
        running = running * (big > opt.step_tol).to(q.dtype)  # a converged finger stays frozen
        if not bool(running.any()):
            break
    p, r = fk_pose(q, chain)
    return q, p, r, it


def solve_ik(
    chain: ChainParams,
    target: Tensor,
    q0: Tensor,
    q_rest: Tensor,
    lower: Tensor,
    upper: Tensor,
    settings: IKSettings = IKSettings(),
) -> IKResult:
    """Batched position-only IK of F fingers with joint limits and a warm start.

    Args:
        chain: kinematics of the F fingers.
        target: (B, F, 3) tip targets in the palm frame (m).
        q0: (B, F, J) or (F, J) warm start (clamped to the limits first).
        q_rest: (F, J) rest posture that resolves the redundant DOF.
        lower, upper: (F, J) joint limits.
        settings: tolerances and gains.

    Returns:
        IKResult with q (B, F, J), p (B, F, 3), residual (B, F), converged (B, F).

    Raises:
        ValueError: shapes do not fit.
    """
    n_f, n_j = lower.shape
    if target.dim() != 3 or target.shape[1:] != (n_f, 3):
        raise ValueError(f"expected target of shape (B, {n_f}, 3), got {tuple(target.shape)}")
    if q0.dim() == 2:
        q0 = q0.expand(target.shape[0], n_f, n_j)
    if q0.shape != (target.shape[0], n_f, n_j):
        raise ValueError(f"expected q0 of shape ({target.shape[0]}, {n_f}, {n_j}), got {tuple(q0.shape)}")
    with torch.inference_mode():
        q, p, _, iters = dls_ik(target, q0, q_rest, lower, upper, chain, settings.options())
        residual = (target - p).norm(dim=-1)  # (B, F)
    q, p, residual = q.clone(), p.clone(), residual.clone()  # normal tensors, usable with autograd
    return IKResult(q=q, p=p, residual=residual, converged=residual <= settings.tol, iterations=iters)
