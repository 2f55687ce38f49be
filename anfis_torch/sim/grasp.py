"""Start grasps, grasp force (the squeeze) and a grasp that settles.

A start grasp is what the data set stores per sequence: the joints ``seq_q0``
(tip spheres touching the object), the object centre ``seq_centre`` and its
orientation ``seq_rot``.  Position targets exactly on the surface give no
grasp force, so each fingertip's target is moved ``squeeze_m`` *into* the
object along its contact normal (:func:`squeeze_joints`; the normal at the
start grasp, turned with the commanded rotation while the object turns).  A
squeeze toward the fingertip centroid instead pushes tangentially on flat faces
and uses up friction; the normals are the object's own.

:func:`settle` closes the fingers with gravity off (the object supported while
the fingers close, as when it is handed over), then lets gravity act; the pose
at its end is the reference of every rotation measure.

Shapes: F fingers (f1, f2, f3), J joints per finger, T + 1 commanded steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from ..data.dataset import Dataset
from ..hand import FINGERS, AllegroHand, IKSettings, solve_ik
from .measure import finger_contacts
from .scene import HandObjectScene

__all__ = ["SQUEEZE_IK", "StartGrasp", "SettledGrasp", "contact_normals", "squeeze_joints", "settle", "hand_q16"]


@dataclass(frozen=True)
class StartGrasp:
    """Joints of a tripod grasp with the tip spheres on the object, and the object's pose.

    Attributes:
        q: (F, J) joints of f1, f2, f3; centre: (3,) object centre; rot: (3, 3) object orientation
        (object -> palm); sequence: the data-set sequence it came from (or None).
    """

    q: np.ndarray
    centre: np.ndarray
    rot: np.ndarray
    sequence: int | None = None

    def __post_init__(self) -> None:
        for name, shape in (("q", (len(FINGERS), 4)), ("centre", (3,)), ("rot", (3, 3))):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"expected {name} of shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)

    @classmethod
    def from_dataset(cls, dataset: Dataset, sequence: int) -> "StartGrasp":
        """The start grasp of data-set sequence ``sequence`` (``seq_q0``, ``seq_centre``, ``seq_rot``)."""
        if not 0 <= int(sequence) < dataset.n_sequences:
            raise IndexError(f"expected a sequence in [0, {dataset.n_sequences}), got {sequence}")
        s = int(sequence)
        return cls(q=dataset.seq_q0[s], centre=dataset.seq_centre[s], rot=dataset.seq_rot[s], sequence=s)


def hand_q16(hand: AllegroHand, qf: np.ndarray) -> np.ndarray:
    """(F, J) planner-finger joints -> (16,) with the ring at the driver's home pose."""
    return hand.merge(torch.as_tensor(qf, dtype=torch.float64)).double().numpy()[0]


def contact_normals(scene: HandObjectScene) -> tuple[np.ndarray, np.ndarray]:
    """Outward object normals at the points nearest the tip-sphere centres, at the scene's current state.

    Returns:
        normals: (F, 3) unit vectors (palm frame); gaps: (F,) tip-sphere surface to object distance (m,
        negative inside).
    """
    if scene.object_geom < 0:
        raise ValueError("expected a scene with an object, got the hand alone")
    m, d = scene.model, scene.data
    fromto = np.zeros(6)
    normals, gaps = np.zeros((len(FINGERS), 3)), np.zeros(len(FINGERS))
    tips = scene.fingertips()
    for k in range(len(FINGERS)):
        gaps[k] = mujoco.mj_geomDistance(m, d, int(scene.index.probe_geom[k]), scene.object_geom, 1.0, fromto)
        n = tips[k] - fromto[3:]  # object surface point -> tip centre
        normals[k] = n / np.linalg.norm(n)
    return normals, gaps


#: IK of the squeeze, converged tightly; its null-space pull aims at the joints being squeezed (not the
#: hand's rest posture), so they move only as far as the tip must.
SQUEEZE_IK = IKSettings(tol=1e-6, step_tol=1e-6, max_iters=12)


def squeeze_joints(hand: AllegroHand, q: np.ndarray, normals: np.ndarray, depth: float) -> np.ndarray:
    """Joint targets whose tip spheres lie ``depth`` inside the object along the normals.

    The project's IK (:data:`SQUEEZE_IK`), warm-started at ``q`` and with ``q`` itself as the posture its
    null space holds, moves each tip from ``FK(q)`` to ``FK(q) - depth n``; inside the joint limits (a
    target beyond them squeezes less).

    Args:
        q: (T, F, J) or (F, J) joints; normals: same leading shape, (..., F, 3) outward unit normals;
        depth: squeeze (m).

    Returns:
        (T, F, J) or (F, J) joint targets.
    """
    q = np.asarray(q, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    single = q.ndim == 2
    qb, nb = (q[None], n[None]) if single else (q, n)
    if qb.ndim != 3 or qb.shape[1:] != (len(FINGERS), 4) or nb.shape != qb.shape[:2] + (3,):
        raise ValueError(f"expected q (T, F, J) and normals (T, F, 3) with F = 3, J = 4, got {q.shape} and {n.shape}")
    if depth == 0.0:
        return q.copy()
    qt = torch.from_numpy(qb).to(hand.dtype)
    target = hand.fingertips_f(qt) - depth * torch.from_numpy(nb).to(hand.dtype)  # (T, F, 3)
    sol = solve_ik(hand.chain, target, qt, qt, hand.lower_f, hand.upper_f, SQUEEZE_IK)  # rest posture = q itself
    out = sol.q.double().numpy()  # (T, F, J)
    return out[0] if single else out


@dataclass(frozen=True)
class SettledGrasp:
    """A grasp after closing and settling, ready to rotate.

    Attributes:
        state: MuJoCo integration state (``mjSTATE_INTEGRATION``) to restore with :meth:`restore`.
        grasp: the start grasp; normals: (F, 3) start contact normals; gaps: (F,) start gaps (m).
        q16: (16,) start joints; targets16: (16,) squeezed servo targets.
        centre, quat: (3,), (4,) object pose after settling (the rotation reference).
        tips: (F, 3) fingertips after settling; contacts: (F,) bool fingertip touches the object.
        hand_speed: largest joint speed at the end (rad/s); object_speed: object speed (m/s).
        settle_drift_mm: distance the object centre moved from the start pose while settling.
    """

    state: np.ndarray
    grasp: StartGrasp
    normals: np.ndarray
    gaps: np.ndarray
    q16: np.ndarray
    targets16: np.ndarray
    centre: np.ndarray
    quat: np.ndarray
    tips: np.ndarray
    contacts: np.ndarray
    hand_speed: float
    object_speed: float
    settle_drift_mm: float

    def restore(self, scene: HandObjectScene) -> None:
        """Put the scene back into this settled state."""
        mujoco.mj_setState(scene.model, scene.data, self.state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(scene.model, scene.data)


def settle(scene: HandObjectScene, hand: AllegroHand, grasp: StartGrasp, squeeze_m: float | None = None,
           hold_s: float | None = None) -> SettledGrasp:  # fmt: skip
    """Place the hand and object at ``grasp``, close with the squeeze (gravity off), then hold under gravity.

    Args:
        scene: a scene with an object; hand: the project's hand model (Jacobians); grasp: the start grasp;
        squeeze_m: squeeze depth (default ``scene.settings.grasp.squeeze_m``);
        hold_s: time under gravity (default ``scene.settings.grasp.settle_s``).

    Returns:
        The settled grasp (the scene is left in that state).
    """
    gs = scene.settings.grasp
    depth = gs.squeeze_m if squeeze_m is None else float(squeeze_m)
    hold = gs.settle_s if hold_s is None else float(hold_s)
    m, d = scene.model, scene.data
    q16 = hand_q16(hand, grasp.q)
    scene.reset(q16, grasp.centre, grasp.rot)
    normals, gaps = contact_normals(scene)
    target = hand_q16(hand, squeeze_joints(hand, grasp.q, normals, depth))
    d.ctrl[:] = target
    gravity = m.opt.gravity.copy()
    m.opt.gravity[:] = 0.0
    try:
        mujoco.mj_step(m, d, nstep=max(0, int(round(gs.close_s / m.opt.timestep))))
    finally:
        m.opt.gravity[:] = gravity
    mujoco.mj_step(m, d, nstep=max(1, int(round(hold / m.opt.timestep))))
    mujoco.mj_forward(m, d)
    centre, quat = scene.object_pose()
    state = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    ov = d.qvel[scene.object_dof : scene.object_dof + 3]
    return SettledGrasp(
        state=state, grasp=grasp, normals=normals, gaps=gaps, q16=q16, targets16=target, centre=centre, quat=quat,
        tips=scene.fingertips(), contacts=finger_contacts(scene), hand_speed=float(np.abs(scene.hand_qd()).max()),
        object_speed=float(np.linalg.norm(ov)), settle_drift_mm=float(np.linalg.norm(centre - grasp.centre) * 1e3),
    )  # fmt: skip

