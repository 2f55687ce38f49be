"""The finger chains of the hand as a few constant tensors, and the one FK / Jacobian / dynamics kernel.

The URDF is parsed once, by pytorch-kinematics' URDF reader
(``pytorch_kinematics.urdf_parser_py``, which also reads the inertials), into
:class:`ChainParams`: for finger f and joint j the fixed transform from the
previous joint frame is ``[A_fj | t_fj]``, followed by the rotation ``Rot(a_fj,
q_fj)`` about the joint axis; the tip frame (the fingertip-sphere centre) sits at
``tip_f`` in the last joint frame. Fixed joints are folded into the neighbouring
origins, and the inertials of links hanging from a joint's child by fixed joints
are lumped into that child. See ``docs/kinematics.md`` for the conventions.

The chain walk, the tip, the Jacobian and the gravity torques are written once,
with operators and four small functions that call torch or numpy by the type of
their input. On tensors they are TorchScript-able and serve batches; the
``*_numpy`` entry points run the same code on numpy arrays, for the deploy
loop's 3 ms cycle, where a batch-1 torch call costs several times more than the
arithmetic (``benchmarks/bench_data.py`` prints both). Every caller uses
these: data generation, the analytical planner, the evaluation, the physics
model and the deploy loop.

Shapes: B batch, F fingers, J joints per finger.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, NamedTuple, Sequence, Tuple

import numpy as np
import torch
from torch import Tensor

from ..geometry import rpy_matrix, skew

__all__ = [
    "ChainParams",
    "HandDescription",
    "fk",
    "fk_jacobian",
    "fk_pose",
    "gravity_torques",
    "joint_frames",
    "mass_matrix_diagonal",
    "potential_energy",
    "read_urdf",
    "select_fingers",
    "fk_numpy",
    "fk_jacobian_numpy",
    "gravity_torques_numpy",
    "params_numpy",
]


class ChainParams(NamedTuple):
    """Constant kinematic and inertial tensors of F serial fingers with J revolute joints each.

    The rotation part of joint j is stored pre-multiplied for the Rodrigues form
    ``A Rot(a, q) = A + sin(q) A K + (1 - cos(q)) A K^2`` with ``K = [a]_x``.

    Attributes:
        rot: (F, J, 3, 3) A, origin rotations (previous joint frame -> joint frame at q = 0).
        rot_k: (F, J, 3, 3) A K.
        rot_k2: (F, J, 3, 3) A K^2.
        trans: (F, J, 3, 1) t, origin translations in the previous joint frame.
        axis: (F, J, 3, 1) a, unit joint axes in their own frames.
        tip: (F, 3, 1) tip-frame origin in the last joint frame.
        mass: (F, J) lumped mass of the link each joint moves (kg), fixed children included.
        com: (F, J, 3, 1) its centre of mass in the joint frame.
        inertia: (F, J, 3, 3) its inertia about the centre of mass, joint-frame axes (kg m^2).
        suffix: (J, J) upper-triangular ones: ``suffix @ x`` sums ``x`` over the joints k >= j.
    """

    rot: Tensor
    rot_k: Tensor
    rot_k2: Tensor
    trans: Tensor
    axis: Tensor
    tip: Tensor
    mass: Tensor
    com: Tensor
    inertia: Tensor
    suffix: Tensor


def select_fingers(params: ChainParams, index: Sequence[int]) -> ChainParams:
    """The parameters of a subset (or a reordering) of the fingers, along F."""
    idx = torch.as_tensor(list(index), dtype=torch.int64, device=params.rot.device)
    return params._replace(**{k: getattr(params, k).index_select(0, idx).contiguous()
                              for k in params._fields if k != "suffix"})


def params_to(params: ChainParams, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> ChainParams:
    """A copy of the parameters in another dtype and/or on another device."""
    return ChainParams(*(t.to(dtype=dtype, device=device) for t in params))


# ---------------------------------------------------------------------------------------- URDF


@dataclass(frozen=True)
class HandDescription:
    """What the URDF says about a set of fingers, parsed once.

    Attributes:
        params: the chains, float64 on the CPU (F fingers in the order asked for).
        joint_names: (F * J) joint names, finger by finger.
        lower, upper: (F, J) position limits (rad).
        tip_links: the F tip frames.
        source: where the URDF came from.
    """

    params: ChainParams
    joint_names: tuple[str, ...]
    lower: Tensor
    upper: Tensor
    tip_links: tuple[str, ...]
    source: str


def _pose(origin) -> np.ndarray:
    """A urdf_parser_py ``Pose`` (or None) -> homogeneous (4, 4)."""
    t = np.eye(4)
    if origin is not None:
        t[:3, :3] = rpy_matrix(torch.tensor(origin.rpy if origin.rpy is not None else (0.0, 0.0, 0.0), dtype=torch.float64)).numpy()
        t[:3, 3] = origin.xyz if origin.xyz is not None else (0.0, 0.0, 0.0)
    return t


def _inertial(link) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass (3,) and inertia (3, 3) about it, in the link frame (zeros if none)."""
    inertial = getattr(link, "inertial", None)
    if inertial is None or inertial.mass is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    t = _pose(inertial.origin)
    i = inertial.inertia
    local = np.zeros((3, 3)) if i is None else np.asarray(i.to_matrix(), dtype=np.float64)
    rot = t[:3, :3]
    return float(inertial.mass), t[:3, 3].copy(), rot @ local @ rot.T


def _lump(parts: list[tuple[np.ndarray, tuple[float, np.ndarray, np.ndarray]]]) -> tuple[float, np.ndarray, np.ndarray]:
    """Inertials given with their pose (4, 4) in one frame -> one (parallel-axis theorem)."""
    m = sum(p[0] for _, p in parts)
    if m <= 0.0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    coms = [t[:3, :3] @ p[1] + t[:3, 3] for t, p in parts]
    c = sum(p[0] * x for (_, p), x in zip(parts, coms)) / m
    inertia = np.zeros((3, 3))
    for (t, p), x in zip(parts, coms):
        rot = t[:3, :3]
        d = x - c
        inertia += rot @ p[2] @ rot.T + p[0] * (d @ d * np.eye(3) - np.outer(d, d))
    return m, c, inertia


def read_urdf(urdf: str | Path, tip_links: Sequence[str]) -> HandDescription:
    """Parse a URDF (path or XML text) into the chains from its root to each tip frame.

    Args:
        urdf: a file path, or the XML text itself.
        tip_links: the tip frame of every finger, in the order wanted along F.

    Returns:
        HandDescription with float64 CPU parameters.

    Raises:
        FileNotFoundError: ``urdf`` is a path that does not exist.
        ValueError: a tip link is missing, a chain has a prismatic or continuous joint, a
            revolute joint has no limits, the fingers differ in J, or a tip frame is rotated.
    """
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    text, source = _urdf_text(urdf)
    try:
        robot = URDF.from_xml_string(text)
    except Exception as e:  # the reader raises its own ParseError / lxml errors
        raise ValueError(f"expected a valid URDF in {source}, got: {e}") from e
    links = robot.link_map
    by_child = {j.child: j for j in robot.joints}
    fixed_children: dict[str, list] = {}
    for j in robot.joints:
        if j.joint_type == "fixed":
            fixed_children.setdefault(j.parent, []).append(j)

    def lumped(link: str) -> tuple[float, np.ndarray, np.ndarray]:
        parts = [(np.eye(4), _inertial(links[link]))]
        stack = [(link, np.eye(4))]
        while stack:
            name, t = stack.pop()
            for j in fixed_children.get(name, []):
                tc = t @ _pose(j.origin)
                parts.append((tc, _inertial(links[j.child])))
                stack.append((j.child, tc))
        return _lump(parts)

    rows: dict[str, list] = {k: [] for k in ("rot", "trans", "axis", "tip", "mass", "com", "inertia", "lower", "upper")}
    names: list[str] = []
    for tip in tip_links:
        if tip not in links:
            raise ValueError(f"expected tip link {tip!r} in the URDF {source}, got no such link")
        chain = []
        link = tip
        while link in by_child:
            chain.append(by_child[link])
            link = by_child[link].parent
        chain.reverse()
        pending = np.eye(4)
        f = {k: [] for k in rows if k != "tip"}
        for j in chain:
            t = _pose(j.origin)
            if j.joint_type == "fixed":
                pending = pending @ t
                continue
            if j.joint_type != "revolute":
                raise ValueError(f"expected revolute or fixed joints to {tip}, got {j.joint_type!r} for {j.name!r} in {source}")
            if j.limit is None or j.limit.lower is None or j.limit.upper is None:
                raise ValueError(f"expected position limits on revolute joint {j.name!r} in {source}, got none")
            origin = pending @ t
            axis = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=np.float64)  # URDF default x
            mass, com, inertia = lumped(j.child)
            f["rot"].append(origin[:3, :3])
            f["trans"].append(origin[:3, 3:4])
            f["axis"].append((axis / np.linalg.norm(axis))[:, None])
            f["mass"].append(mass)
            f["com"].append(com[:, None])
            f["inertia"].append(inertia)
            f["lower"].append(float(j.limit.lower))
            f["upper"].append(float(j.limit.upper))
            names.append(j.name)
            pending = np.eye(4)
        if not np.allclose(pending[:3, :3], np.eye(3), atol=1e-12):
            raise ValueError(f"expected the tip frame {tip} without rotation relative to its last joint, got {pending[:3, :3]}")
        for k, v in f.items():
            rows[k].append(np.asarray(v))
        rows["tip"].append(pending[:3, 3:4])
    n_j = {len(r) for r in rows["rot"]}
    if len(n_j) != 1:
        raise ValueError(f"expected fingers with the same number of joints, got {sorted(n_j)} in {source}")
    t64 = {k: torch.as_tensor(np.stack(v), dtype=torch.float64) for k, v in rows.items()}
    axis = t64["axis"][..., 0]  # (F, J, 3)
    k = skew(axis)  # (F, J, 3, 3)
    params = ChainParams(
        rot=t64["rot"], rot_k=t64["rot"] @ k, rot_k2=t64["rot"] @ k @ k, trans=t64["trans"], axis=t64["axis"],
        tip=t64["tip"], mass=t64["mass"], com=t64["com"], inertia=t64["inertia"],
        suffix=torch.triu(torch.ones(k.shape[1], k.shape[1], dtype=torch.float64)),
    )  # fmt: skip
    return HandDescription(params, tuple(names), t64["lower"], t64["upper"], tuple(tip_links), source)


def _urdf_text(urdf: str | Path) -> tuple[str, str]:
    if isinstance(urdf, Path) or (isinstance(urdf, str) and "<robot" not in urdf):
        path = Path(urdf)
        if not path.is_file():
            raise FileNotFoundError(f"expected a URDF file at {path}, found no file")
        return path.read_text(), str(path)
    return str(urdf), "<string>"


# ---------------------------------------------------------------- the kernels (tensors or arrays)
#
# Written once for torch tensors and numpy arrays: operators, indexing and the four
# functions below, which call torch or numpy by the type of their input. TorchScript
# compiles only the torch branch (``torch.jit.is_scripting()`` is a constant there).


def _sin(x: Tensor) -> Tensor:
    if torch.jit.is_scripting() or isinstance(x, Tensor):
        return torch.sin(x)
    return np.sin(x)


def _cos(x: Tensor) -> Tensor:
    if torch.jit.is_scripting() or isinstance(x, Tensor):
        return torch.cos(x)
    return np.cos(x)


def _stack(xs: List[Tensor], dim: int) -> Tensor:
    if torch.jit.is_scripting() or isinstance(xs[0], Tensor):
        return torch.stack(xs, dim)
    return np.stack(xs, dim)


def _cross(a: Tensor, b: Tensor) -> Tensor:
    """Cross product over the last dimension."""
    if torch.jit.is_scripting() or isinstance(a, Tensor):
        return torch.linalg.cross(a, b, dim=-1)
    return np.cross(a, b)


def _unbind(x: Tensor, dim: int) -> List[Tensor]:
    """``x`` split along ``dim`` (one op on tensors: the chain walk runs at batch 1 in the
    planner's checks, where the cost is the number of ops)."""
    if torch.jit.is_scripting() or isinstance(x, Tensor):
        return list(torch.unbind(x, dim))
    return [x.take(k, axis=dim) for k in range(x.shape[dim])]


def _walk(qf: Tensor, c: ChainParams, keep: bool) -> Tuple[Tensor, Tensor, List[Tensor], List[Tensor]]:
    """World rotation (B, F, 3, 3) and origin (B, F, 3, 1) of the last joint frame, and,
    when ``keep``, the lists of all J of them (each frame after its joint's rotation)."""
    q = qf[..., None, None]  # (B, F, J, 1, 1)
    m = c.rot + _sin(q) * c.rot_k + (1.0 - _cos(q)) * c.rot_k2  # (B, F, J, 3, 3)
    ms = _unbind(m, 2)  # J of (B, F, 3, 3)
    ts = _unbind(c.trans, 1)  # J of (F, 3, 1)
    w = ms[0]  # (B, F, 3, 3)
    # the first origin is constant; spread over the batch only where the frames are kept
    o = ts[0] + 0.0 * w[..., :1] if keep else ts[0]  # (B, F, 3, 1), or (F, 3, 1)
    ws: List[Tensor] = [w]
    os: List[Tensor] = [o]
    for j in range(1, len(ms)):
        o = w @ ts[j] + o
        w = w @ ms[j]
        if keep:
            ws.append(w)
            os.append(o)
    return w, o, ws, os


def joint_frames(qf: Tensor, c: ChainParams) -> Tuple[Tensor, Tensor]:
    """World (palm) rotation and origin of every joint frame.

    Args:
        qf: (B, F, J) joint angles (rad).
        c: the chains.

    Returns:
        rot (B, F, J, 3, 3), origin (B, F, J, 3, 1): frame of joint j after its rotation.
    """
    _, _, ws, os = _walk(qf, c, True)
    return _stack(ws, 2), _stack(os, 2)


def fk(qf: Tensor, c: ChainParams) -> Tensor:
    """Tip positions: qf (B, F, J) -> (B, F, 3) in metres, palm frame."""
    w, o, _, _ = _walk(qf, c, False)
    return (w @ c.tip + o)[..., 0]


def fk_pose(qf: Tensor, c: ChainParams) -> Tuple[Tensor, Tensor]:
    """Tip positions (B, F, 3) and tip-frame rotations (B, F, 3, 3) from qf (B, F, J)."""
    w, o, _, _ = _walk(qf, c, False)
    return (w @ c.tip + o)[..., 0], w


def fk_jacobian(qf: Tensor, c: ChainParams) -> Tuple[Tensor, Tensor]:
    """Tip positions and position Jacobians.

    Column j is ``w_j x (p - o_j)`` with ``w_j`` the world axis and ``o_j`` the
    world origin of joint j.

    Args:
        qf: (B, F, J) joint angles (rad).

    Returns:
        p (B, F, 3), jac (B, F, 3, J) d p / d q in m/rad.
    """
    w, o, ws, os = _walk(qf, c, True)
    p = (w @ c.tip + o)[..., 0]  # (B, F, 3)
    omega = (_stack(ws, 2) @ c.axis)[..., 0]  # (B, F, J, 3) world joint axes
    lever = p[:, :, None] - _stack(os, 2)[..., 0]  # (B, F, J, 3)
    return p, _cross(omega, lever).swapaxes(-1, -2)


def _gravity(qf: Tensor, c: ChainParams, g_skew: Tensor) -> Tensor:
    """Gravity torques (B, F, J); ``g_skew = [g]_x``, so that ``l x g = l @ g_skew`` for row vectors.

    ``G_j = -w_j . ((S_j - M_j o_j) x g)`` with the suffix sums ``S_j = sum_{k >= j} m_k c_k``
    and ``M_j = sum_{k >= j} m_k`` (``docs/kinematics.md``).
    """
    _, _, ws, os = _walk(qf, c, True)
    rot = _stack(ws, 2)  # (B, F, J, 3, 3)
    origin = _stack(os, 2)[..., 0]  # (B, F, J, 3)
    omega = (rot @ c.axis)[..., 0]  # (B, F, J, 3)
    mc = c.mass[..., None] * ((rot @ c.com)[..., 0] + origin)  # (B, F, J, 3) m_k c_k
    lever = c.suffix @ mc - (c.suffix @ c.mass[..., None]) * origin  # (B, F, J, 3) S_j - M_j o_j
    return -(omega * (lever @ g_skew)).sum(-1)


def gravity_torques(qf: Tensor, c: ChainParams, gravity: Tensor) -> Tensor:
    """Joint torques that hold the fingers against gravity, ``G(q) = dV/dq``.

    A simulated hand applies ``-G(q)``; a controller that compensates gravity adds ``+G(q)``.

    Args:
        qf: (B, F, J) joint angles; gravity: (3,) acceleration in the palm frame (m/s^2).

    Returns:
        (B, F, J) torques in N m.
    """
    g = gravity.to(qf.dtype)
    z = torch.zeros_like(g[0])
    g_skew = torch.stack([torch.stack([z, -g[2], g[1]]), torch.stack([g[2], z, -g[0]]), torch.stack([-g[1], g[0], z])])
    return _gravity(qf, c, g_skew)


def _link_coms(qf: Tensor, c: ChainParams) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """Joint-frame rotations (B, F, J, 3, 3), world joint axes, origins and link centres of mass (B, F, J, 3)."""
    rot, origin = joint_frames(qf, c)  # (B, F, J, 3, 3), (B, F, J, 3, 1)
    omega = torch.matmul(rot, c.axis)[..., 0]
    com = (torch.matmul(rot, c.com) + origin)[..., 0]
    return rot, omega, origin[..., 0], com


def potential_energy(qf: Tensor, c: ChainParams, gravity: Tensor) -> Tensor:
    """``V(q) = -sum m_k g . c_k``: qf (B, F, J), gravity (3,) -> (B,) J; its gradient is :func:`gravity_torques`."""
    _, _, _, com = _link_coms(qf, c)
    return -(c.mass[..., None] * com * gravity.to(com.dtype)).sum((1, 2, 3))


def mass_matrix_diagonal(qf: Tensor, c: ChainParams) -> Tensor:
    """Diagonal of each finger's joint-space inertia matrix: qf (B, F, J) -> (B, F, J) kg m^2.

    ``M_jj = sum_{k >= j} m_k |w_j x (c_k - o_j)|^2 + w_j^T I_k w_j`` (world axes).
    """
    rot, omega, origin, com = _link_coms(qf, c)
    inertia = torch.matmul(torch.matmul(rot, c.inertia), rot.transpose(-1, -2))  # (B, F, J, 3, 3) world axes
    d = com[:, :, None] - origin[:, :, :, None]  # (B, F, j, k, 3)
    lever = torch.linalg.cross(omega[:, :, :, None].expand_as(d), d, dim=-1)
    trans = c.mass[:, None, :] * (lever * lever).sum(-1)  # (B, F, j, k)
    rot_part = torch.einsum("bfja,bfkac,bfjc->bfjk", omega, inertia, omega)  # (B, F, j, k)
    n_j = qf.shape[-1]
    upper = torch.triu(torch.ones(n_j, n_j, dtype=qf.dtype, device=qf.device))  # [j, k] = 1 for k >= j
    return ((trans + rot_part) * upper).sum(-1)


# ---------------------------------------------------------------------------- numpy entry points


def params_numpy(c: ChainParams) -> ChainParams:
    """The same parameters as float64 numpy arrays, for the ``*_numpy`` functions."""
    return ChainParams(*(t.detach().to("cpu", torch.float64).numpy().copy() for t in c))


def fk_numpy(qf: np.ndarray, c: ChainParams) -> np.ndarray:
    """:func:`fk` on numpy: qf (B, F, J) -> (B, F, 3); ``c`` from :func:`params_numpy`."""
    return fk(qf, c)


def fk_jacobian_numpy(qf: np.ndarray, c: ChainParams) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fk_jacobian` on numpy: qf (B, F, J) -> p (B, F, 3), jac (B, F, 3, J)."""
    return fk_jacobian(qf, c)


def gravity_torques_numpy(qf: np.ndarray, c: ChainParams, gravity: np.ndarray) -> np.ndarray:
    """:func:`gravity_torques` on numpy: qf (B, F, J), gravity (3,) -> (B, F, J) N m."""
    g = np.asarray(gravity, dtype=np.float64)
    return _gravity(qf, c, np.array([[0.0, -g[2], g[1]], [g[2], 0.0, -g[0]], [-g[1], g[0], 0.0]]))
