"""float64 numpy twin of the planner iteration for latency-bound batch-1 calls.

At batch 1 a torch op costs a few microseconds of dispatch, numpy about one, so
the same algorithm as :func:`~anfis_torch.robot.planner.planner_step_tensor`
(rigid rotation, warm-started DLS IK with the null-space pull, checks) runs
several times faster here. Tests hold both paths equal to 1e-9.

Shapes: B batch, F fingers, J joints.
"""

from __future__ import annotations

import numpy as np

__all__ = ["dls_ik_numpy", "planner_step_numpy"]


def _transforms(qf, rot, rot_k, rot_k2):
    return rot + np.sin(qf)[..., None, None] * rot_k + (1.0 - np.cos(qf))[..., None, None] * rot_k2  # (B,F,J,3,3)


def _cross(a, b):
    """Cross product along the last axis (np.cross is slow for tiny arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _fk_jac(qf, params):
    rot, rot_k, rot_k2, trans, axis, tip = params
    m = _transforms(qf, rot, rot_k, rot_k2)
    n_j = m.shape[2]
    ws = np.empty(m.shape)  # (B, F, J, 3, 3) world rotation after each joint
    os_ = np.empty(m.shape[:-1] + (1,))  # (B, F, J, 3, 1) world origin of each joint
    w = ws[:, :, 0] = m[:, :, 0]
    o = os_[:, :, 0] = trans[:, 0]
    for j in range(1, n_j):
        o = os_[:, :, j] = w @ trans[:, j] + o
        w = ws[:, :, j] = w @ m[:, :, j]
    p = (w @ tip + o)[..., 0]  # (B, F, 3)
    omega = (ws @ axis)[..., 0]  # (B, F, J, 3)
    lever = p[:, :, None, :] - os_[..., 0]
    return p, np.swapaxes(_cross(omega, lever), -1, -2)  # (B, F, 3), (B, F, 3, J)


def _fk_pose(qf, params):
    rot, rot_k, rot_k2, trans, axis, tip = params
    m = _transforms(qf, rot, rot_k, rot_k2)
    w = m[:, :, 0]
    o = trans[:, 0] + np.zeros_like(w[..., :1])
    for j in range(1, m.shape[2]):
        o = w @ trans[:, j] + o
        w = w @ m[:, :, j]
    return (w @ tip + o)[..., 0], w


def _dls_step(jac, e, z, damp):
    jt = np.swapaxes(jac, -1, -2)  # (B, F, J, 3)
    a = (jac @ jt)[..., None, :, :] + damp  # (B, F, 2, 3, 3)
    rhs = np.stack([e, (jac @ z[..., None])[..., 0]], -2)[..., None]  # (B, F, 2, 3, 1)
    x = np.linalg.solve(a, rhs)[..., 0]  # (B, F, 2, 3)
    return z + (jt @ (x[..., 0, :] - x[..., 1, :])[..., None])[..., 0]


def dls_ik_numpy(target, q0, q_rest, lower, upper, params, step_tol=1e-6, max_iters=100,
                 damping=1e-3, null_damping=1e-6, null_gain=1.0, max_step=0.3):  # fmt: skip
    """Same iterations as :func:`~anfis_torch.robot.ik.dls_ik_tensor` on numpy arrays.

    Args:
        target: (B, F, 3); q0: (B, F, J); q_rest, lower, upper: (F, J); params: ``FingerParams.numpy()``.

    Returns:
        q (B, F, J), p (B, F, 3), tip rotations (B, F, 3, 3), iterations.
    """
    eye = np.eye(3)
    damp = np.stack([eye * damping**2, eye * null_damping**2])
    q = np.minimum(np.maximum(q0, lower), upper)
    gain = np.full(q.shape[:-1] + (1,), null_gain)
    dq_prev = np.zeros_like(q)
    running = np.ones_like(gain)
    it = 0
    while it < max_iters:
        p, jac = _fk_jac(q, params)
        e = target - p
        z = gain * (q_rest - q)
        dq = _dls_step(jac, e, z, damp)
        at_lower, at_upper = q <= lower, q >= upper
        if (at_lower | at_upper).any():
            keep = (~((at_lower & (dq < 0)) | (at_upper & (dq > 0)))).astype(q.dtype)
            dq = _dls_step(jac * keep[..., None, :], e, z * keep, damp)
        big = np.abs(dq).max(-1, keepdims=True)
        dq = dq * np.minimum(max_step / np.maximum(big, 1e-300), 1.0)
        flip = (dq * dq_prev).sum(-1, keepdims=True) < 0
        gain = np.where(flip, gain * 0.5, np.minimum(gain * 1.5, null_gain))
        dq_prev = dq
        q = np.minimum(np.maximum(q + dq * running, lower), upper)
        it += 1
        running = running * (big > step_tol)
        if not running.any():
            break
    p, r = _fk_pose(q, params)
    return q, p, r, it


def planner_step_numpy(p, q, axis, sense, area0, q_rest, lower, upper, params, pad, palm_c, palm_h,
                       step_rad, pivot_thumb, ik_tol, joint_margin, cos_cone, min_area_ratio, min_dist,
                       tip_radius, step_tol, max_iters, damping, null_damping, null_gain, max_step):  # fmt: skip
    """Same computation as :func:`~anfis_torch.robot.planner.planner_step_tensor` on numpy arrays.

    Returns:
        p_next (B, F, 3), q_next (B, F, J), reason (B,) int64, residual (B, F).
    """
    a = np.eye(3)[axis]  # (B, 3)
    zero = np.zeros(len(a))
    k = np.stack(
        [np.stack([zero, -a[:, 2], a[:, 1]], -1), np.stack([a[:, 2], zero, -a[:, 0]], -1),
         np.stack([-a[:, 1], a[:, 0], zero], -1)], -2,
    )  # fmt: skip  (B, 3, 3)
    ang = sense * step_rad
    rmat = np.eye(3) + np.sin(ang)[:, None, None] * k + (1.0 - np.cos(ang))[:, None, None] * (k @ k)
    o = p[:, 1:2] if pivot_thumb else p.mean(1, keepdims=True)
    target = o + (p - o) @ np.swapaxes(rmat, -1, -2)
    q_next, p_next, tip_rot, _ = dls_ik_numpy(target, q, q_rest, lower, upper, params, step_tol, max_iters,
                                              damping, null_damping, null_gain, max_step)  # fmt: skip
    residual = np.linalg.norm(target - p_next, axis=-1)
    u = p_next.mean(1, keepdims=True) - p_next
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-12)
    normal = (tip_rot @ pad)[..., 0]
    margin = np.minimum(q_next - lower, upper - q_next).min(-1)
    palm_gap = np.linalg.norm(np.maximum(np.abs(p_next - palm_c) - palm_h, 0.0), axis=-1)
    d = np.linalg.norm(np.stack([p_next[:, 0] - p_next[:, 1], p_next[:, 1] - p_next[:, 2], p_next[:, 0] - p_next[:, 2]], 1), axis=-1)
    area = 0.5 * np.linalg.norm(_cross(p_next[:, 1] - p_next[:, 0], p_next[:, 2] - p_next[:, 0]), axis=-1)
    bad = np.stack(
        [(residual > ik_tol).any(-1), (margin < joint_margin).any(-1), ((u * normal).sum(-1) < cos_cone).any(-1),
         area < min_area_ratio * area0, (d < min_dist).any(-1), (palm_gap < tip_radius).any(-1)], 1,
    )  # fmt: skip
    reason = np.where(bad.any(1), np.argmax(bad, 1) + 2, 0).astype(np.int64)
    return p_next, q_next, reason, residual
