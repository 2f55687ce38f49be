"""Hand model for the deploy side: kinematics and gravity from the project URDF.

The deploy loop needs, every 3 ms cycle, the gravity torques of the 16 joints,
and at each planner step the three fingertips.  pytorch-kinematics costs about
0.7 ms per call at batch 1, so this module parses the project URDF once
(``urdf/allegro_hand_right/allegro_hand_right.urdf``, plain XML) and evaluates
the four finger chains with small numpy arrays (tens of microseconds).  The
tests check it against pytorch-kinematics built from the same file, and
against ``anfis_torch.robot.AllegroHand`` when that is installed.

Fingers here are the driver's (CAN) order: 0 index, 1 middle, 2 ring, 3 thumb,
joints 4f..4f+3.  The planner's fingers F = (f1 index, f2 thumb, f3 middle) are
:data:`PLANNER_FINGERS` in that order.

Shapes: ``q (16,)`` joint angles in URDF order; ``(4, J)`` per CAN finger,
``J = 4``; fingertips ``(4, 3)`` or, for the planner, ``(F, 3)`` with F = 3.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "DEFAULT_URDF",
    "TIP_LINKS",
    "PLANNER_FINGERS",
    "RING_FINGER",
    "HandModel",
    "load_hand_model",
]

#: The project URDF, relative to the repository root (deploy/ is one level down).
DEFAULT_URDF: Path = Path(__file__).resolve().parents[1] / "urdf" / "allegro_hand_right" / "allegro_hand_right.urdf"

#: Tip frames (tip-sphere centres) of the CAN fingers 0..3.
TIP_LINKS: tuple[str, ...] = ("link_3.0_tip", "link_7.0_tip", "link_11.0_tip", "link_15.0_tip")

#: CAN finger index of the planner's f1 (index), f2 (thumb), f3 (middle).
PLANNER_FINGERS: tuple[int, int, int] = (0, 3, 1)
#: The ring finger: not used by the planner, held in a fixed pose.
RING_FINGER: int = 2

_J = 4


def _rpy_matrix(rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r).  -> (3, 3)"""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _floats(text: str | None, n: int, default: float = 0.0) -> tuple[float, ...]:
    if text is None:
        return (default,) * n
    vals = tuple(float(v) for v in text.split())
    if len(vals) != n:
        raise ValueError(f"expected {n} numbers in URDF attribute, got {text!r}")
    return vals


def _origin(el: ET.Element | None) -> np.ndarray:
    """<origin xyz rpy> -> homogeneous (4, 4)."""
    T = np.eye(4)
    if el is not None:
        T[:3, :3] = _rpy_matrix(_floats(el.get("rpy"), 3))  # type: ignore[arg-type]
        T[:3, 3] = _floats(el.get("xyz"), 3)
    return T


@dataclass
class _Inertial:
    mass: float
    com: np.ndarray  # (3,) in the link frame
    inertia: np.ndarray  # (3, 3) about the COM, link axes


def _combine(parts: list[tuple[np.ndarray, _Inertial]]) -> _Inertial:
    """Lump inertials given with their pose (4, 4) in a common frame into one."""
    m = sum(p.mass for _, p in parts)
    if m <= 0.0:
        return _Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
    coms = [T[:3, :3] @ p.com + T[:3, 3] for T, p in parts]
    c = sum(p.mass * x for (_, p), x in zip(parts, coms)) / m
    inertia = np.zeros((3, 3))
    for (T, p), x in zip(parts, coms):
        R = T[:3, :3]
        d = x - c
        inertia += R @ p.inertia @ R.T + p.mass * (d @ d * np.eye(3) - np.outer(d, d))  # parallel axis
    return _Inertial(m, c, inertia)


class HandModel:
    """Four finger chains of the Allegro hand from a URDF, in numpy.

    Attributes (CAN finger order, J = 4):
        joint_names: 16 names in URDF order.
        lower, upper: (16,) position limits, rad.
        origins: (4, J, 4, 4) fixed transform parent -> joint frame.
        axes: (4, J, 3) joint axes in the joint frame.
        tips: (4, 4, 4) last joint frame -> tip frame.
        masses: (4, J) lumped link masses (kg), link of joint j plus fixed children.
        coms: (4, J, 3) their centres of mass in the joint-j frame.
        inertias: (4, J, 3, 3) about the COM, joint-j axes.
    """

    def __init__(self, urdf_text: str, source: str = "<string>") -> None:
        root = ET.fromstring(urdf_text)
        self.source = source
        links = {l.get("name"): l for l in root.findall("link")}
        joints = {j.get("name"): j for j in root.findall("joint")}
        by_child = {j.find("child").get("link"): j for j in joints.values()}  # type: ignore[union-attr]
        children: dict[str, list[ET.Element]] = {}
        for j in joints.values():
            children.setdefault(j.find("parent").get("link"), []).append(j)  # type: ignore[union-attr]

        def inertial(link: str) -> _Inertial:
            el = links[link].find("inertial")
            if el is None or el.find("mass") is None:
                return _Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
            T = _origin(el.find("origin"))
            i = el.find("inertia")
            g = (lambda k: float(i.get(k, 0.0))) if i is not None else (lambda k: 0.0)
            local = np.array(
                [[g("ixx"), g("ixy"), g("ixz")], [g("ixy"), g("iyy"), g("iyz")], [g("ixz"), g("iyz"), g("izz")]]
            )
            R = T[:3, :3]
            return _Inertial(float(el.find("mass").get("value")), T[:3, 3].copy(), R @ local @ R.T)  # type: ignore[union-attr]

        def lumped(link: str) -> _Inertial:
            """The link plus every link hanging from it by fixed joints, in its frame."""
            parts = [(np.eye(4), inertial(link))]
            stack = [(link, np.eye(4))]
            while stack:
                name, T = stack.pop()
                for j in children.get(name, []):
                    if j.get("type") == "fixed":
                        child = j.find("child").get("link")  # type: ignore[union-attr]
                        Tc = T @ _origin(j.find("origin"))
                        parts.append((Tc, inertial(child)))
                        stack.append((child, Tc))
            return _combine(parts)

        origins = np.zeros((4, _J, 4, 4))
        axes = np.zeros((4, _J, 3))
        tips = np.zeros((4, 4, 4))
        masses = np.zeros((4, _J))
        coms = np.zeros((4, _J, 3))
        inertias = np.zeros((4, _J, 3, 3))
        lower = np.zeros(16)
        upper = np.zeros(16)
        names: list[str] = []
        for f, tip in enumerate(TIP_LINKS):
            if tip not in links:
                raise ValueError(f"expected tip link {tip!r} in the URDF {source}, got links {sorted(links)[:6]}...")
            chain: list[ET.Element] = []
            link = tip
            while link in by_child:
                j = by_child[link]
                chain.append(j)
                link = j.find("parent").get("link")  # type: ignore[union-attr]
            chain.reverse()
            moving = [j for j in chain if j.get("type") != "fixed"]
            if len(moving) != _J or any(j.get("type") != "revolute" for j in moving):
                kinds = [j.get("type") for j in chain]
                raise ValueError(f"expected 4 revolute joints from the root to {tip}, got {kinds} in {source}")
            T_fixed = np.eye(4)
            k = 0
            for j in chain:
                T = _origin(j.find("origin"))
                if j.get("type") == "fixed":
                    T_fixed = T_fixed @ T
                    continue
                origins[f, k] = T_fixed @ T
                T_fixed = np.eye(4)
                axis_el = j.find("axis")
                ax = np.array(_floats(axis_el.get("xyz"), 3) if axis_el is not None else (1.0, 0.0, 0.0))  # URDF default x
                axes[f, k] = ax / np.linalg.norm(ax)
                lim = j.find("limit")
                if lim is None:
                    raise ValueError(f"expected a <limit> on revolute joint {j.get('name')} in {source}")
                lower[4 * f + k] = float(lim.get("lower", 0.0))
                upper[4 * f + k] = float(lim.get("upper", 0.0))
                names.append(j.get("name", ""))
                li = lumped(j.find("child").get("link"))  # type: ignore[union-attr]
                masses[f, k], coms[f, k], inertias[f, k] = li.mass, li.com, li.inertia
                k += 1
            tips[f] = T_fixed
        self.joint_names = tuple(names)
        self.origins, self.axes, self.tips = origins, axes, tips
        self.masses, self.coms, self.inertias = masses, coms, inertias
        self.lower, self.upper = lower, upper
        # Rodrigues constants per joint: K (4, J, 3, 3) and K @ K
        K = np.zeros((4, _J, 3, 3))
        a = axes
        K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
        K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = a[..., 2], -a[..., 1], a[..., 0]
        self._K, self._KK = K, K @ K
        Ro = origins[..., :3, :3]  # (4, J, 3, 3)
        self._Ro_eye, self._RoK, self._RoKK = Ro, Ro @ K, Ro @ (K @ K)
        self._to = origins[..., :3, 3].copy()  # (4, J, 3)
        self._mask = np.triu(np.ones((_J, _J)))  # [i, k] = 1 for links k >= joint i
        self._msuffix = np.cumsum(masses[:, ::-1], axis=1)[:, ::-1].copy()  # (4, J) mass from joint i on

    # -- kinematics ----------------------------------------------------------

    def joint_frames(self, q: np.ndarray) -> np.ndarray:
        """World (palm) pose of every joint frame after its rotation.  q: (16,) -> (4, J, 4, 4)"""
        qf = np.asarray(q, dtype=float).reshape(4, _J)  # (4, J)
        s, c = np.sin(qf)[..., None, None], np.cos(qf)[..., None, None]
        Rq = self._Ro_eye + s * self._RoK + (1.0 - c) * self._RoKK  # (4, J, 3, 3) = R_origin @ R_joint(q)
        out = np.zeros((4, _J, 4, 4))
        out[..., 3, 3] = 1.0
        R = Rq[:, 0]  # (4, 3, 3)
        p = self._to[:, 0]  # (4, 3)
        out[:, 0, :3, :3], out[:, 0, :3, 3] = R, p
        for j in range(1, _J):
            p = p + (R @ self._to[:, j, :, None])[..., 0]
            R = R @ Rq[:, j]
            out[:, j, :3, :3], out[:, j, :3, 3] = R, p
        return out

    def fingertips_all(self, q: np.ndarray) -> np.ndarray:
        """Tip-sphere centres of the four CAN fingers in the palm frame.  q: (16,) -> (4, 3)"""
        frames = self.joint_frames(q)  # (4, J, 4, 4)
        return np.einsum("fab,fb->fa", frames[:, -1, :3, :3], self.tips[:, :3, 3]) + frames[:, -1, :3, 3]

    def fingertips(self, q: np.ndarray) -> np.ndarray:
        """Planner fingertips f1 index, f2 thumb, f3 middle.  q: (16,) -> (F, 3)"""
        return self.fingertips_all(q)[list(PLANNER_FINGERS)]

    def finger_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip positions and position Jacobians.  q: (16,) -> ((4, 3), (4, 3, J))"""
        frames = self.joint_frames(q)
        tip = np.einsum("fab,fb->fa", frames[:, -1, :3, :3], self.tips[:, :3, 3]) + frames[:, -1, :3, 3]  # (4, 3)
        z = np.einsum("fjab,fjb->fja", frames[:, :, :3, :3], self.axes)  # (4, J, 3)
        p = frames[:, :, :3, 3]  # (4, J, 3)
        J = np.cross(z, tip[:, None, :] - p)  # (4, J, 3)
        return tip, J.transpose(0, 2, 1)

    def solve_fingertips(
        self, q0: np.ndarray, targets: np.ndarray, iters: int = 100, tol: float = 1e-9
    ) -> tuple[np.ndarray, float]:
        """Damped-least-squares IK of the planner fingers, warm-started at q0, inside the limits.

        q0: (16,); targets: (F, 3) for f1, f2, f3.  Returns (q (16,), residual m).
        The other joints keep their values from q0.
        """
        q = np.array(q0, dtype=float)
        fingers = list(PLANNER_FINGERS)
        err = np.inf
        for _ in range(iters):
            tip, J = self.finger_jacobian(q)  # (4, 3), (4, 3, J)
            e = targets - tip[fingers]  # (F, 3)
            err = float(np.linalg.norm(e, axis=1).max())
            if err < tol:
                break
            Jf = J[fingers]  # (F, 3, J)
            A = Jf @ Jf.transpose(0, 2, 1) + 1e-8 * np.eye(3)  # (F, 3, 3)
            dq = (Jf.transpose(0, 2, 1) @ np.linalg.solve(A, e[..., None]))[..., 0]  # (F, J)
            for k, f in enumerate(fingers):
                q[4 * f : 4 * f + 4] += dq[k]
            q = np.clip(q, self.lower, self.upper)
        return q, err

    # -- dynamics ------------------------------------------------------------

    def gravity_torques(self, q: np.ndarray, gravity: np.ndarray) -> np.ndarray:
        """Joint torques that hold the fingers against gravity, G(q) = dV/dq.

        gravity: (3,) acceleration in the palm frame, m/s^2.  q: (16,) -> (16,)
        The simulated hand applies ``-G(q)``; the controller adds ``+G(q)``.
        With suffix sums over the links k >= i of a finger, M_i = sum m_k and
        S_i = sum m_k c_k:  G_i = -z_i . ((S_i - M_i p_i) x g).
        """
        frames = self.joint_frames(q)
        R, p = frames[:, :, :3, :3], frames[:, :, :3, 3]  # (4, J, 3, 3), (4, J, 3)
        z = (R @ self.axes[..., None])[..., 0]  # (4, J, 3) joint axes in the palm frame
        c = (R @ self.coms[..., None])[..., 0] + p  # (4, J, 3) link COMs
        mc = self.masses[..., None] * c  # (4, J, 3)
        S = np.cumsum(mc[:, ::-1], axis=1)[:, ::-1]  # (4, J, 3) suffix sums
        lever = S - self._msuffix[..., None] * p  # (4, J, 3)
        gx, gy, gz = (float(v) for v in gravity)
        skew = np.array([[0.0, -gz, gy], [gz, 0.0, -gx], [-gy, gx, 0.0]])  # l @ skew = l x g
        return -(z * (lever @ skew)).sum(-1).reshape(16)

    def potential_energy(self, q: np.ndarray, gravity: np.ndarray) -> float:
        """V(q) = -sum m_k g . c_k (J); its gradient is :meth:`gravity_torques`."""
        frames = self.joint_frames(q)
        c = np.einsum("fkab,fkb->fka", frames[:, :, :3, :3], self.coms) + frames[:, :, :3, 3]
        return float(-(self.masses[..., None] * c * np.asarray(gravity, dtype=float)).sum())

    def mass_matrix_diagonal(self, q: np.ndarray) -> np.ndarray:
        """Diagonal of each finger's joint-space inertia M(q), kg m^2.  q: (16,) -> (16,)"""
        frames = self.joint_frames(q)
        R, p = frames[:, :, :3, :3], frames[:, :, :3, 3]
        z = np.einsum("fjab,fjb->fja", R, self.axes)  # (4, J, 3)
        c = np.einsum("fkab,fkb->fka", R, self.coms) + p  # (4, J, 3)
        I_w = R @ self.inertias @ R.transpose(0, 1, 3, 2)  # (4, J, 3, 3) world axes
        lever = np.cross(z[:, :, None, :], c[:, None, :, :] - p[:, :, None, :])  # (4, i, k, 3)
        trans = self.masses[:, None, :] * (lever**2).sum(-1)  # (4, i, k)
        rot = np.einsum("fia,fkab,fib->fik", z, I_w, z)  # (4, i, k)
        return ((trans + rot) * self._mask[None]).sum(-1).reshape(16)


def load_hand_model(urdf_path: str | Path | None = None) -> HandModel:
    """Parse the project URDF (default :data:`DEFAULT_URDF`) into a :class:`HandModel`."""
    path = Path(urdf_path) if urdf_path is not None else DEFAULT_URDF
    if not path.is_file():
        raise FileNotFoundError(f"expected the Allegro URDF at {path}, got no such file")
    return HandModel(path.read_text(), source=str(path))
