"""Rotations and grasp geometry shared by the planners, the evaluation, the physics and deploy.

One implementation each of: rotations about the palm axes, roll-pitch-yaw
matrices, the best-fit rotation of two point sets (Kabsch), the angle of a
rotation about a given axis or direction (its *twist*) and away from it (*swing*), and the
inter-fingertip distances and area of a grasp triangle. All tensor-only.

The angle about an axis ``a`` is the twist of the swing-twist decomposition
``R = R_twist(a) R_swing``: from the quaternion ``(w, v)`` of ``R``,
``twist = 2 atan2(v . a, w) = 2 atan2(a . vee(R - R^T), 1 + tr R)``. For a
rotation about ``a`` itself it is the rotation angle; a tilt of the axis does not
leak into it to first order. ``docs/architecture.md`` says where each is used.

Shapes: B batch (any leading dimensions where stated), F points (fingers).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "AXES",
    "axis_index",
    "axis_rotation",
    "best_fit_rotation",
    "grasp_area",
    "rotation_about_axis",
    "rpy_matrix",
    "skew",
    "swing_angle",
    "tip_distances",
    "twist_about",
    "twist_angle",
]

#: The palm axes a rotation can be about, index 0, 1, 2.
AXES: tuple[str, ...] = ("X", "Y", "Z")


def axis_index(axis: str | int) -> int:
    """``"x"``/``"X"``/``0`` -> 0 and so on; anything else is an error."""
    if isinstance(axis, int) and not isinstance(axis, bool) and axis in (0, 1, 2):
        return axis
    if isinstance(axis, str) and axis.upper() in AXES:
        return AXES.index(axis.upper())
    raise ValueError(f"expected an axis X, Y, Z (or 0, 1, 2), got {axis!r}")


def skew(a: Tensor) -> Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrix."""
    z = torch.zeros_like(a[..., 0])
    return torch.stack(
        [
            torch.stack([z, -a[..., 2], a[..., 1]], -1),
            torch.stack([a[..., 2], z, -a[..., 0]], -1),
            torch.stack([-a[..., 1], a[..., 0], z], -1),
        ],
        -2,
    )


def axis_rotation(axis: Tensor, angle: Tensor) -> Tensor:
    """Rotations about palm axes: axis (B,) int64 in {0, 1, 2}, angle (B,) rad -> (B, 3, 3)."""
    eye = torch.eye(3, dtype=angle.dtype, device=angle.device)
    k = skew(eye.index_select(0, axis))  # (B, 3, 3)
    s = torch.sin(angle)[:, None, None]
    c1 = (1.0 - torch.cos(angle))[:, None, None]
    return eye + s * k + c1 * torch.matmul(k, k)


def rpy_matrix(rpy: Tensor) -> Tensor:
    """Fixed-axis roll-pitch-yaw (rad), ``R = Rz(y) Ry(p) Rx(r)`` as in URDF: (..., 3) -> (..., 3, 3)."""
    r, p, y = rpy.unbind(-1)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    row0 = torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1)
    row1 = torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1)
    row2 = torch.stack([-sp, cp * sr, cp * cr], -1)
    return torch.stack([row0, row1, row2], -2)


def _vee(r: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 3): the axial vector of ``R - R^T`` (``2 sin(theta) n`` for a rotation)."""
    return torch.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)


def twist_angle(r: Tensor, axis: int) -> Tensor:
    """Signed angle (rad) of rotations about palm axis ``axis``: r (..., 3, 3) -> (...,).

    The twist of the swing-twist decomposition (module docstring), in (-pi, pi].
    """
    return _twist(_vee(r)[..., axis], r)


def twist_about(r: Tensor, u: Tensor) -> Tensor:
    """Signed angle (rad) of rotations about unit directions: r (..., 3, 3), u (..., 3) -> (...,).

    :func:`twist_angle` about any direction (e.g. how far a fingertip spins about its contact normal).
    """
    return _twist((_vee(r) * u).sum(-1), r)


def _twist(vee_u: Tensor, r: Tensor) -> Tensor:
    """``2 atan2(u . vee(R - R^T), 1 + tr R)`` from its numerator ``vee_u`` (...,) and r (..., 3, 3)."""
    tr = r.diagonal(dim1=-2, dim2=-1).sum(-1)
    return 2.0 * torch.atan2(vee_u, 1.0 + tr)


def swing_angle(r: Tensor, axis: int) -> Tensor:
    """Angle (rad, >= 0) by which rotations turn the palm axis ``axis`` away from itself: (..., 3, 3) -> (...,)."""
    e = r[..., :, axis]  # (..., 3) image of the axis
    return torch.acos(e[..., axis].clamp(-1.0, 1.0))


def best_fit_rotation(p0: Tensor, p: Tensor) -> Tensor:
    """Kabsch: the rotation R minimising ``sum |R (p0 - mean) - (p - mean)|^2``.

    Args:
        p0: (..., F, 3) reference points; p: (..., F, 3) moved points (same leading shape,
            or broadcastable to it).

    Returns:
        (..., 3, 3) rotations, ``p - mean(p) ~ R (p0 - mean(p0))``.
    """
    a = p0 - p0.mean(-2, keepdim=True)
    b = p - p.mean(-2, keepdim=True)
    h = torch.matmul(a.transpose(-1, -2), b)  # (..., 3, 3) cross-covariance sum a_f b_f^T
    u, _, vh = torch.linalg.svd(h)
    d = torch.sign(torch.linalg.det(torch.matmul(vh.transpose(-1, -2), u.transpose(-1, -2))))
    corr = torch.ones_like(h[..., 0])  # (..., 3)
    corr[..., -1] = d
    return torch.matmul(vh.transpose(-1, -2) * corr[..., None, :], u.transpose(-1, -2))


def rotation_about_axis(p0: Tensor, p: Tensor, axis: int) -> Tensor:
    """Signed angle (deg) about palm axis ``axis`` of the best-fit rotation from ``p0`` to ``p``.

    ``p0: (..., F, 3)``, ``p: (..., F, 3)`` broadcastable to it -> ``(...,)``.
    """
    return torch.rad2deg(twist_angle(best_fit_rotation(p0, p), axis))


def tip_distances(p: Tensor) -> Tensor:
    """Inter-fingertip distances f1-f2, f1-f3, f2-f3: p (..., 3, 3) -> (..., 3)."""
    i = torch.tensor([0, 0, 1], device=p.device)
    j = torch.tensor([1, 2, 2], device=p.device)
    return torch.linalg.vector_norm(p.index_select(-2, i) - p.index_select(-2, j), dim=-1)


def grasp_area(p: Tensor) -> Tensor:
    """Area of the grasp triangle: p (..., 3, 3) -> (...,) m^2."""
    e1 = p[..., 1, :] - p[..., 0, :]
    e2 = p[..., 2, :] - p[..., 0, :]
    return 0.5 * torch.linalg.vector_norm(torch.linalg.cross(e1, e2, dim=-1), dim=-1)
