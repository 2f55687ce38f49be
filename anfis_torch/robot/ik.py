"""Batched position-only inverse kinematics of the fingers: damped least squares with a null-space pull.

A finger has J = 4 joints for a 3-D tip position, so one degree of freedom is
redundant. Every solve here resolves it the same way: among the joint vectors
inside the limits that reach the target, converge to the one closest to a fixed
rest posture ``q_rest`` (the stationary point of ``|q - q_rest|^2`` on the
self-motion manifold). Each iteration takes the damped least-squares step on the
3x4 position Jacobian plus the projection of ``k (q_rest - q)`` onto its null
space, then clamps to the limits:

    z  = k (q_rest - q),   e = target - p(q)
    dq = J^T (J J^T + l^2 I)^-1 e + (I - J^T (J J^T + m^2 I)^-1 J) z,   m << l

(Nakamura & Hanafusa 1986 for the null-space term, Wampler 1986 / Nakamura 1986
for the damping). Iterations continue until the joint step is below tolerance, so the
returned joints depend on the target only, not on the warm start (up to about
``step_tol``), as long as both starts lie in the same basin.

Shapes: B batch, F fingers, J joints per finger.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .kinematics import FingerParams, fk_jacobian_tensor, fk_pose_tensor

__all__ = ["IKResult", "IKSettings", "dls_ik_tensor", "solve_ik"]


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

    q: torch.Tensor
    p: torch.Tensor
    residual: torch.Tensor
    converged: torch.Tensor
    iterations: int


def _dls_step(jac: torch.Tensor, e: torch.Tensor, z: torch.Tensor, damp: torch.Tensor) -> torch.Tensor:
    """One DLS step with a null-space term.

    ``dq = J^T (J J^T + l^2 I)^-1 e + (I - J^T (J J^T + m^2 I)^-1 J) z``: the task
    part is damped (l), the null-space projector nearly exact (m << l), so the
    pull toward the rest posture leaves no bias in the converged residual.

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


def dls_ik_tensor(
    target: torch.Tensor,
    q0: torch.Tensor,
    q_rest: torch.Tensor,
    lower: torch.Tensor,
    upper: torch.Tensor,
    rot: torch.Tensor,
    rot_k: torch.Tensor,
    rot_k2: torch.Tensor,
    trans: torch.Tensor,
    axis: torch.Tensor,
    tip: torch.Tensor,
    step_tol: float = 1e-6,
    max_iters: int = 100,
    damping: float = 1e-3,
    null_damping: float = 1e-6,
    null_gain: float = 1.0,
    max_step: float = 0.3,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Tensor-only DLS iterations (no Python state, TorchScript-able; see the module docstring).

    A finger stops moving once its largest joint step falls below ``step_tol`` (at
    the solution, or stuck against a limit), so each finger's result does not
    depend on the rest of the batch; the loop ends when all have stopped or after
    ``max_iters`` steps.

    Args:
        target: (B, F, 3) tip targets in the palm frame (m).
        q0: (B, F, J) warm start.
        q_rest: (F, J) or (B, F, J) rest posture of the null-space pull.
        lower, upper: (F, J) joint limits.
        rot ... tip: the tensors of :class:`FingerParams`.

    Returns:
        q: (B, F, J) solution, p: (B, F, 3) its tip positions, r: (B, F, 3, 3) tip-frame
        rotations, iterations run.
    """
    eye = torch.eye(3, dtype=target.dtype, device=target.device)
    damp = torch.stack([eye * (damping * damping), eye * (null_damping * null_damping)])  # (2, 3, 3)
    q = torch.minimum(torch.maximum(q0, lower), upper)  # (B, F, J)
    gain = torch.full_like(q[..., :1], null_gain)  # (B, F, 1)
    dq_prev = torch.zeros_like(q)  # (B, F, J)
    running = torch.ones_like(gain)  # (B, F, 1) 1 until the finger's step falls below step_tol
    it = 0
    while it < max_iters:
        p, jac = fk_jacobian_tensor(q, rot, rot_k, rot_k2, trans, axis, tip)  # (B,F,3), (B,F,3,J)
        e = target - p  # (B, F, 3)
        z = gain * (q_rest - q)  # (B, F, J)
        dq = _dls_step(jac, e, z, damp)  # (B, F, J)
        # joints at a limit that the step pushes outward leave the problem (active set)
        at_lower = q <= lower  # (B, F, J)
        at_upper = q >= upper
        if bool((at_lower | at_upper).any()):
            blocked = (at_lower & (dq < 0)) | (at_upper & (dq > 0))  # (B, F, J)
            keep = (~blocked).to(q.dtype)
            dq = _dls_step(jac * keep.unsqueeze(-2), e, z * keep, damp)
        big = dq.abs().amax(-1, keepdim=True)  # (B, F, 1)
        dq = dq * torch.clamp(max_step / big.clamp_min(1e-300), max=1.0)
        # per-finger adaptive null-space gain: halve it when the step reverses
        # (the Gauss-Newton null-space step overshoots near singular configurations),
        # let it grow back by 1.5x per iteration otherwise
        flip = (dq * dq_prev).sum(-1, keepdim=True) < 0  # (B, F, 1)
        gain = torch.where(flip, gain * 0.5, torch.clamp(gain * 1.5, max=null_gain))
        dq_prev = dq
        q = torch.minimum(torch.maximum(q + dq * running, lower), upper)
        it += 1
        running = running * (big > step_tol).to(q.dtype)  # a converged finger stays frozen
        if not bool(running.any()):
            break
    p, r = fk_pose_tensor(q, rot, rot_k, rot_k2, trans, axis, tip)
    return q, p, r, it


def solve_ik(
    params: FingerParams,
    target: torch.Tensor,
    q0: torch.Tensor,
    q_rest: torch.Tensor,
    lower: torch.Tensor,
    upper: torch.Tensor,
    settings: IKSettings = IKSettings(),
) -> IKResult:
    """Batched position-only IK of F fingers with joint limits and a warm start.

    Args:
        params: kinematics of the F fingers.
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
        q, p, _, iters = dls_ik_tensor(
            target,
            q0,
            q_rest,
            lower,
            upper,
            *params.astuple(),
            step_tol=settings.step_tol,
            max_iters=settings.max_iters,
            damping=settings.damping,
            null_damping=settings.null_damping,
            null_gain=settings.null_gain,
            max_step=settings.max_step,
        )
        residual = (target - p).norm(dim=-1)  # (B, F)
    q, p, residual = q.clone(), p.clone(), residual.clone()  # normal tensors, usable with autograd
    return IKResult(q=q, p=p, residual=residual, converged=residual <= settings.tol, iterations=iters)
