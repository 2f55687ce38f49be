"""Batched forward kinematics and position Jacobians of the Allegro fingers in plain torch.

The finger chains are parsed once by pytorch-kinematics (the project's source of
truth for the URDF); :func:`extract_finger_params` turns each serial chain into
a few constant tensors (joint origin rotations and translations, joint axes, tip
offset). :func:`fk_tensor` and :func:`fk_jacobian_tensor` then evaluate all
fingers at once with a handful of fused ops, which is what makes a 3-finger IK
iteration cost tens of microseconds instead of the ~0.7 ms per call of
pytorch-kinematics at batch 1 (see ``benchmarks/bench_data.py``).

Shapes use the letters of DESIGN.md: B batch, F fingers, J joints per finger.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = [
    "FingerParams",
    "extract_finger_params",
    "fk_tensor",
    "fk_jacobian_tensor",
    "fk_numpy",
    "fk_pose_tensor",
]


@dataclass(frozen=True)
class FingerParams:
    """Constant kinematic tensors of F serial fingers with J revolute joints each.

    For joint j of finger f the transform from the previous joint frame is
    ``[A_fj | t_fj] @ Rot(a_fj, q_fj)``; the tip frame sits at ``tip_f`` in the last
    joint frame. Stored pre-multiplied for the Rodrigues form
    ``A Rot(a, q) = A + sin(q) A K + (1 - cos(q)) A K^2`` with ``K = [a]_x``.

    Attributes:
        rot: (F, J, 3, 3) A, origin rotations.
        rot_k: (F, J, 3, 3) A K.
        rot_k2: (F, J, 3, 3) A K^2.
        trans: (F, J, 3, 1) t, origin translations (column vectors).
        axis: (F, J, 3, 1) a, joint axes in their own frames (unit, column vectors).
        tip: (F, 3, 1) tip offset in the last joint frame (column vector).
    """

    rot: torch.Tensor
    rot_k: torch.Tensor
    rot_k2: torch.Tensor
    trans: torch.Tensor
    axis: torch.Tensor
    tip: torch.Tensor

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> "FingerParams":
        """Copy of the parameters with another dtype and/or device."""
        return FingerParams(*(t.to(dtype=dtype, device=device) for t in self.astuple()))

    def astuple(self) -> tuple[torch.Tensor, ...]:
        return (self.rot, self.rot_k, self.rot_k2, self.trans, self.axis, self.tip)

    def select(self, index: list[int] | slice) -> "FingerParams":
        """Parameters of a subset of the fingers (index along F)."""
        return FingerParams(*(t[index].contiguous() for t in self.astuple()))

    def numpy(self) -> tuple[np.ndarray, ...]:
        """float64 numpy copies, in :meth:`astuple` order."""
        return tuple(t.detach().cpu().double().numpy().copy() for t in self.astuple())


def _skew(a: torch.Tensor) -> torch.Tensor:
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


def extract_finger_params(chains: list, dtype: torch.dtype = torch.float64) -> FingerParams:
    """Read joint origins, axes and the tip offset from pytorch-kinematics serial chains.

    Args:
        chains: F ``pk.SerialChain`` objects, each from the palm to a tip frame with
            the same number J of revolute joints (fixed joints are folded into the
            neighbouring origins).
        dtype: dtype of the returned tensors.

    Returns:
        FingerParams with F fingers and J joints.

    Raises:
        ValueError: a chain has a prismatic joint or the fingers differ in J.
    """
    rots, transs, axes, tips = [], [], [], []
    for chain in chains:
        chain = chain.to(dtype=torch.float64)
        pending = torch.eye(4, dtype=torch.float64)  # fixed transform not yet assigned to a joint
        f_rot, f_trans, f_axis = [], [], []
        for name in chain.get_frame_names(exclude_fixed=False):
            frame = chain.find_frame(name)
            joint = frame.joint
            offset = (
                joint.offset.get_matrix()[0].to(torch.float64)
                if joint.offset is not None
                else torch.eye(4, dtype=torch.float64)
            )
            link = (
                frame.link.offset.get_matrix()[0].to(torch.float64)
                if frame.link.offset is not None
                else torch.eye(4, dtype=torch.float64)
            )
            if joint.joint_type == "fixed":
                pending = pending @ offset @ link
            elif joint.joint_type == "revolute":
                origin = pending @ offset
                f_rot.append(origin[:3, :3])
                f_trans.append(origin[:3, 3])
                f_axis.append(joint.axis.to(torch.float64) / joint.axis.to(torch.float64).norm())
                pending = link.clone()
            else:
                raise ValueError(f"expected revolute or fixed joints, got {joint.joint_type!r} for {joint.name!r}")
        if not torch.allclose(pending[:3, :3], torch.eye(3, dtype=torch.float64), atol=1e-12):
            raise ValueError("expected a tip frame without rotation relative to the last joint frame")
        rots.append(torch.stack(f_rot))
        transs.append(torch.stack(f_trans))
        axes.append(torch.stack(f_axis))
        tips.append(pending[:3, 3])
    n_joints = {r.shape[0] for r in rots}
    if len(n_joints) != 1:
        raise ValueError(f"expected fingers with the same number of joints, got {sorted(n_joints)}")
    rot = torch.stack(rots)  # (F, J, 3, 3)
    axis = torch.stack(axes)  # (F, J, 3)
    k = _skew(axis)  # (F, J, 3, 3)
    params = FingerParams(
        rot=rot,
        rot_k=rot @ k,
        rot_k2=rot @ k @ k,
        trans=torch.stack(transs)[..., None],  # (F, J, 3, 1)
        axis=axis[..., None],  # (F, J, 3, 1)
        tip=torch.stack(tips)[..., None],  # (F, 3, 1)
    )
    return params.to(dtype=dtype)


def _joint_transforms(qf: torch.Tensor, rot: torch.Tensor, rot_k: torch.Tensor, rot_k2: torch.Tensor) -> torch.Tensor:
    """qf: (B, F, J) -> (B, F, J, 3, 3) rotation part A Rot(a, q) of every joint."""
    s = torch.sin(qf)[..., None, None]  # (B, F, J, 1, 1)
    c1 = (1.0 - torch.cos(qf))[..., None, None]  # (B, F, J, 1, 1)
    return rot + s * rot_k + c1 * rot_k2


def fk_tensor(
    qf: torch.Tensor,
    rot: torch.Tensor,
    rot_k: torch.Tensor,
    rot_k2: torch.Tensor,
    trans: torch.Tensor,
    axis: torch.Tensor,
    tip: torch.Tensor,
) -> torch.Tensor:
    """Tip positions of F fingers in the palm frame (tensor-only, scriptable).

    Args:
        qf: (B, F, J) joint angles in rad.
        rot, rot_k, rot_k2, trans, axis, tip: the tensors of :class:`FingerParams`.

    Returns:
        (B, F, 3) tip positions in metres.
    """
    m = _joint_transforms(qf, rot, rot_k, rot_k2)  # (B, F, J, 3, 3)
    v = tip  # (F, 3, 1), then (B, F, 3, 1)
    for j in range(m.shape[2] - 1, -1, -1):
        v = torch.matmul(m[:, :, j], v) + trans[:, j]  # (B, F, 3, 1)
    return v[..., 0]


def fk_jacobian_tensor(
    qf: torch.Tensor,
    rot: torch.Tensor,
    rot_k: torch.Tensor,
    rot_k2: torch.Tensor,
    trans: torch.Tensor,
    axis: torch.Tensor,
    tip: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tip positions and position Jacobians of F fingers (tensor-only, scriptable).

    Column j of the Jacobian is ``w_j x (p - o_j)`` with ``w_j`` the world axis and
    ``o_j`` the world origin of joint j.

    Args:
        qf: (B, F, J) joint angles in rad.
        rot, rot_k, rot_k2, trans, axis, tip: the tensors of :class:`FingerParams`.

    Returns:
        p: (B, F, 3) tip positions, jac: (B, F, 3, J) d p / d q in m/rad.
    """
    m = _joint_transforms(qf, rot, rot_k, rot_k2)  # (B, F, J, 3, 3)
    n_j = m.shape[2]
    w = m[:, :, 0]  # (B, F, 3, 3) world rotation of the frame after joint 0
    o = trans[:, 0] + torch.zeros_like(w[..., :1])  # (B, F, 3, 1)
    ws = [w]
    os_ = [o]
    for j in range(1, n_j):
        o = torch.matmul(w, trans[:, j]) + o  # (B, F, 3, 1)
        w = torch.matmul(w, m[:, :, j])  # (B, F, 3, 3)
        ws.append(w)
        os_.append(o)
    p = torch.matmul(w, tip) + o  # (B, F, 3, 1)
    w_all = torch.stack(ws, 2)  # (B, F, J, 3, 3)
    o_all = torch.stack(os_, 2)  # (B, F, J, 3, 1)
    omega = torch.matmul(w_all, axis)[..., 0]  # (B, F, J, 3) world joint axes
    lever = p[:, :, None, :, 0] - o_all[..., 0]  # (B, F, J, 3)
    jac = torch.linalg.cross(omega, lever, dim=-1).transpose(-1, -2)  # (B, F, 3, J)
    return p[..., 0], jac


def fk_pose_tensor(
    qf: torch.Tensor,
    rot: torch.Tensor,
    rot_k: torch.Tensor,
    rot_k2: torch.Tensor,
    trans: torch.Tensor,
    axis: torch.Tensor,
    tip: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tip positions and tip-frame orientations of F fingers (tensor-only).

    Args:
        qf: (B, F, J) joint angles in rad.
        rot, rot_k, rot_k2, trans, axis, tip: the tensors of :class:`FingerParams`.

    Returns:
        p: (B, F, 3) tip positions, r: (B, F, 3, 3) rotation of the tip frame in the palm frame.
    """
    m = _joint_transforms(qf, rot, rot_k, rot_k2)  # (B, F, J, 3, 3)
    w = m[:, :, 0]  # (B, F, 3, 3)
    o = trans[:, 0] + torch.zeros_like(w[..., :1])  # (B, F, 3, 1)
    for j in range(1, m.shape[2]):
        o = torch.matmul(w, trans[:, j]) + o
        w = torch.matmul(w, m[:, :, j])
    return (torch.matmul(w, tip) + o)[..., 0], w


def fk_numpy(qf: np.ndarray, params: tuple[np.ndarray, ...]) -> np.ndarray:
    """float64 numpy twin of :func:`fk_tensor` for single, latency-bound calls.

    Args:
        qf: (B, F, J) joint angles in rad.
        params: ``FingerParams.numpy()``.

    Returns:
        (B, F, 3) tip positions in metres.
    """
    rot, rot_k, rot_k2, trans, _axis, tip = params
    s = np.sin(qf)[..., None, None]
    c1 = (1.0 - np.cos(qf))[..., None, None]
    m = rot + s * rot_k + c1 * rot_k2  # (B, F, J, 3, 3)
    v = tip
    for j in range(m.shape[2] - 1, -1, -1):
        v = m[:, :, j] @ v + trans[:, j]  # (B, F, 3, 1)
    return v[..., 0]
