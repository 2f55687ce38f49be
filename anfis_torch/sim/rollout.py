"""Execute a planner's joint trajectory on the hand holding the object, and measure the object.

Planner-agnostic: any planner hands over its joint trajectory ``joints (T+1, F, J)``
(row 0 the start grasp) with the commanded rotation ``commanded_deg (T+1,)``
about one palm axis; each planner makes its trajectory kinematically (the ANFIS
planner feeding back its own predicted fingertips).  Per commanded step the
servo targets move linearly, over ``step_s``, to the step's joints plus the
squeeze: each fingertip ``squeeze_m`` into the object along its start contact
normal turned by the commanded angle (:func:`~anfis_torch.sim.grasp.squeeze_joints`).

What is measured at the end of every commanded step (the last one after the fingers
held its targets for ``hold_s``), relative to the settled grasp:

* ``object_deg``: the object's rotation about the commanded axis (quaternion
  twist); ``off_axis_deg``: its rotation off that axis (swing);
* ``translation_mm``: distance of the object centre from where the commanded
  motion puts it (the settled centre turned by the commanded angle about the
  axis through the settled fingertip centroid, the planners' pivot);
* ``contacts (F,)``: which fingertips touch; ``slip_mm``: per finger, the
  integrated tangential relative velocity at its contacts (see
  :mod:`~anfis_torch.sim.measure`);
* ``dropped``: the object centre moved more than ``drop_distance_m`` relative to
  the fingertip centroid (the rollout stops there), or at the end fewer than
  ``min_contacts`` fingertips touch it.

With ``settings.grip.enabled`` (the default) the squeeze is not fixed: every
``grip.period_s`` the regulator of :mod:`anfis_torch.grip` reads the fingertips (the
encoders' forward kinematics; the object is not looked at) and deepens a finger's
target where the object's surface moved away from the plan since the grasp settled;
the extra depth enters the targets through each finger's damped least-squares step
(:func:`~anfis_torch.grip.squeeze_direction`).

Shapes: T commanded steps, F fingers, J joints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch

from ..data.objects import ObjectSpec
from ..geometry import axis_rotation
from ..grip import GripRegulator, squeeze_direction
from ..hand import FINGERS, AllegroHand
from .grasp import SettledGrasp, StartGrasp, settle, squeeze_joints
from .measure import SlipMeter, link_contacts, twist_swing_deg
from .scene import HandObjectScene
from .settings import ContactSettings, PhysicsSettings

__all__ = ["PhysicsRollout", "RotationResult"]


@dataclass
class RotationResult:
    """One rotation of the held object.

    Attributes:
        axis: 0, 1, 2 (X, Y, Z).
        commanded_deg: (T+1,) commanded angles; the arrays below have one row per step simulated
            (``steps_run + 1`` rows, row 0 the settled grasp).
        object_deg, off_axis_deg, translation_mm: (S+1,) measures at each step's end.
        contacts: (S+1, F) bool fingertip touches the object.
        link_contacts: (S+1, F) bool a link of the finger other than its fingertip touched the object
            during the step (any physics step of it; row 0 the settled grasp); None: not measured.
        slip_mm: (F,) total slip per finger.
        dropped: bool; steps_run: commanded steps simulated (fewer than T after a drop).
        settled: the settled grasp it started from.
        contact: the contact settings it ran with.
    """

    axis: int
    commanded_deg: np.ndarray
    object_deg: np.ndarray
    off_axis_deg: np.ndarray
    translation_mm: np.ndarray
    contacts: np.ndarray
    slip_mm: np.ndarray
    dropped: bool
    steps_run: int
    settled: SettledGrasp
    contact: ContactSettings = field(default_factory=ContactSettings)
    link_contacts: np.ndarray | None = None

    def metrics(self) -> dict:
        """The report's numbers at the end of the rotation (JSON-ready)."""
        s = self.steps_run
        commanded = float(self.commanded_deg[s])
        obj = float(self.object_deg[s])
        return {
            "commanded_deg": commanded,
            "object_deg": obj,
            "ratio": obj / commanded if commanded != 0.0 else float("nan"),
            "off_axis_deg": float(self.off_axis_deg[s]),
            "translation_mm": float(self.translation_mm[s]),
            "slip_mm": float(self.slip_mm.max()),
            "slip_mm_per_finger": {f: float(v) for f, v in zip(FINGERS, self.slip_mm)},
            "contact_lost_steps": int((~self.contacts[1:]).any(-1).sum()),
            "link_contact_steps": 0 if self.link_contacts is None else int(self.link_contacts[1:].any(-1).sum()),
            "dropped": bool(self.dropped),
            "steps": s,
            "steps_commanded": int(len(self.commanded_deg) - 1),
        }


class PhysicsRollout:
    """The hand holding one object in MuJoCo; settles grasps and executes joint trajectories.

    Args:
        obj: the object (a data-set ``ObjectSpec``).
        settings: physics settings (default ``PhysicsSettings()``).
        hand: the project's hand model (Jacobians for the squeeze); default ``AllegroHand()``.

    Example::

        sim = PhysicsRollout(spec)                                  # compile once per object
        grasp = StartGrasp.from_dataset(dataset, sequence)
        res = sim.rotate(grasp, joints, commanded_deg, axis=2)      # joints (T+1, F, J)
        res.metrics()["object_deg"]
        sim.rotate(grasp, joints, commanded_deg, 2, contact=ContactSettings(sliding=0.7))
    """

    def __init__(self, obj: ObjectSpec, settings: PhysicsSettings | None = None, hand: AllegroHand | None = None) -> None:
        self.settings = settings or PhysicsSettings()
        self.scene = HandObjectScene(obj, self.settings)
        self.hand = hand or AllegroHand(dtype=torch.float64)
        self._settled_contact: dict[int, ContactSettings] = {}

    @property
    def obj(self) -> ObjectSpec:
        return self.scene.obj  # type: ignore[return-value]

    def settle(self, grasp: StartGrasp, contact: ContactSettings | None = None) -> SettledGrasp:
        """Close on ``grasp`` with the squeeze and settle under gravity (contact settings for this call)."""
        c = contact or self.settings.contact
        self.scene.set_contact(c)
        settled = settle(self.scene, self.hand, grasp)
        self._settled_contact[id(settled)] = c
        return settled

    def rotate(
        self,
        grasp: StartGrasp | SettledGrasp,
        joints: np.ndarray | torch.Tensor,
        commanded_deg: np.ndarray | torch.Tensor,
        axis: int,
        contact: ContactSettings | None = None,
        step_s: float | None = None,
        normals: np.ndarray | torch.Tensor | None = None,
    ) -> RotationResult:
        """Execute a joint trajectory from a grasp and measure the object.

        Args:
            grasp: a start grasp (settled here first) or a grasp settled by :meth:`settle` (reused, so
                several planners can start from the same settled state).
            joints: (T+1, F, J) joint trajectory, row 0 at the start grasp.
            commanded_deg: (T+1,) commanded rotation about ``axis`` (deg), 0 at row 0.
            axis: 0, 1, 2 (palm X, Y, Z).
            contact: contact settings for this call (default: the settings'); with a settled grasp they
                must be the ones it settled with.
            step_s: duration of one commanded step (default ``settings.step_s``).
            normals: (T+1, F, 3) the planner's outward contact normal at each fingertip and step,
                the squeeze's direction (default: the settled grasp's contact normals turned by
                the commanded angle).

        Returns:
            RotationResult.
        """
        q = np.asarray(torch.as_tensor(joints, dtype=torch.float64).cpu(), dtype=np.float64)
        cmd = np.asarray(torch.as_tensor(commanded_deg, dtype=torch.float64).cpu(), dtype=np.float64)
        if q.ndim != 3 or q.shape[1:] != (len(FINGERS), 4) or cmd.shape != (q.shape[0],):
            raise ValueError(f"expected joints (T+1, {len(FINGERS)}, 4) and commanded_deg (T+1,), got {q.shape} and {cmd.shape}")
        if axis not in (0, 1, 2):
            raise ValueError(f"expected axis 0, 1 or 2 (X, Y, Z), got {axis}")
        nrm = None
        if normals is not None:
            nrm = np.asarray(torch.as_tensor(normals, dtype=torch.float64).cpu(), dtype=np.float64)
            if nrm.shape != q.shape[:2] + (3,):
                raise ValueError(f"expected normals of shape {q.shape[:2] + (3,)}, got {nrm.shape}")
        if isinstance(grasp, StartGrasp):
            settled = self.settle(grasp, contact)
        else:
            settled = grasp
            used = self._settled_contact.get(id(settled))
            if used is None:
                raise ValueError("expected a grasp settled by this PhysicsRollout's settle(), got another one")
            if contact is not None and contact != used:
                raise ValueError(f"expected the contact settings the grasp settled with ({used}), got {contact}")
            self.scene.set_contact(used)
            settled.restore(self.scene)
        return self._execute(settled, q, cmd, axis, step_s, nrm)

    # ------------------------------------------------------------------ internals
    def _targets(self, settled: SettledGrasp, q: np.ndarray, cmd: np.ndarray, axis: int,
                 normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Servo targets of every step (T+1, 16), the squeeze along ``normals`` (T+1, F, 3) when given,
        and the normals used (T+1, F, 3)."""
        n = q.shape[0]
        if normals is None:
            rot = axis_rotation(torch.full((n,), axis), torch.from_numpy(np.radians(cmd))).numpy()  # (T+1, 3, 3)
            normals = np.einsum("tij,fj->tfi", rot, settled.normals)  # (T+1, F, 3)
        squeezed = squeeze_joints(self.hand, q, normals, self.settings.grasp.squeeze_m)  # (T+1, F, J)
        # the ring (and any joint the planner does not move) keeps its settled target
        targets = self.hand.merge(torch.from_numpy(squeezed), torch.from_numpy(settled.targets16)).numpy()  # (T+1, 16)
        return targets, normals

    def _grip_plan(self, q: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the grip regulator needs of a plan: the planned fingertips (T+1, F, 3), the inward
        directions (T+1, F, 3) and the servo-target offsets per metre of extra depth of each finger
        (T+1, F, 16)."""
        tips, jac = self.hand.fk_jacobian_f(torch.from_numpy(q))  # (T+1, F, 3), (T+1, F, 3, J)
        inward = -normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
        g = squeeze_direction(jac.double().numpy(), inward)  # (T+1, F, J)
        t1, nf, nj = g.shape
        per_finger = np.zeros((t1, nf, nf, nj))  # finger f's offsets alone
        per_finger[:, range(nf), range(nf)] = g
        g16 = self.hand.merge(torch.from_numpy(per_finger.reshape(t1 * nf, nf, nj)), torch.zeros(16, dtype=torch.float64))
        return tips.double().numpy(), inward, g16.numpy().reshape(t1, nf, 16)

    def _execute(self, settled: SettledGrasp, q: np.ndarray, cmd: np.ndarray, axis: int, step_s: float | None,
                 normals: np.ndarray | None = None) -> RotationResult:
        sc = self.scene
        m, d = sc.model, sc.data
        gs = self.settings.grasp
        n_sub = max(1, int(round((self.settings.step_s if step_s is None else step_s) / m.opt.timestep)))
        targets, normals = self._targets(settled, q, cmd, axis, normals)
        grip = self.settings.grip
        regulator = GripRegulator(len(FINGERS), gs.squeeze_m, grip)  # its depth: each finger's squeeze (F,)
        every = max(1, int(round(grip.period_s / m.opt.timestep)))  # physics steps per grip update
        if grip.enabled:
            g_tips, g_in, g16 = self._grip_plan(q, normals)

        def control(k0: int, k1: int, f: float, i: int) -> np.ndarray:
            """Servo targets at fraction ``f`` from step ``k0`` to ``k1`` (physics step ``i`` of it)."""
            def lerp(a: np.ndarray) -> np.ndarray:
                return a[k0] + f * (a[k1] - a[k0])

            base = lerp(targets)
            if not grip.enabled:
                return base
            if i % every == 0:
                regulator.update(sc.fingertips(), lerp(g_tips), lerp(g_in))
            extra = regulator.depth - gs.squeeze_m  # (F,) beyond the squeeze in ``targets``
            return base + extra @ lerp(g16) if extra.any() else base

        t_len = q.shape[0] - 1
        tips0 = settled.tips
        pivot = tips0.mean(0)
        rel0 = settled.centre - pivot
        rot = axis_rotation(torch.full((t_len + 1,), axis), torch.from_numpy(np.radians(cmd))).numpy()  # (T+1, 3, 3)
        expected = pivot + np.einsum("tij,j->ti", rot, rel0)  # (T+1, 3) commanded object centre
        meter = SlipMeter(sc)
        quats = [settled.quat]
        centres = [settled.centre]
        contacts = [settled.contacts]
        links = [link_contacts(sc)]  # the settled grasp's (settle and restore end with a forward pass)
        dropped = False
        steps = 0
        frac = np.arange(1, n_sub + 1) / n_sub  # (n_sub,)
        for k in range(1, t_len + 1):
            touching = [False] * len(FINGERS)
            link = np.zeros(len(FINGERS), dtype=bool)
            for i in range(n_sub):
                d.ctrl[:] = control(k - 1, k, float(frac[i]), i)
                mujoco.mj_step(m, d)
                touching = meter.step()
                link |= meter.link_touching
            centre, quat = sc.object_pose()
            quats.append(quat)
            centres.append(centre)
            contacts.append(np.asarray(touching))
            links.append(link)
            steps = k
            mujoco.mj_kinematics(m, d)
            drift = np.linalg.norm((centre - sc.fingertips().mean(0)) - rel0)
            if drift > gs.drop_distance_m:
                dropped = True
                break
        if not dropped and steps > 0 and self.settings.hold_s > 0:
            # the fingers reach the last targets: the last step is measured after the hold
            touching = [False] * len(FINGERS)
            for i in range(max(1, int(round(self.settings.hold_s / m.opt.timestep)))):
                d.ctrl[:] = control(steps, steps, 0.0, i)
                mujoco.mj_step(m, d)
                touching = meter.step()
                links[-1] = links[-1] | meter.link_touching
            centres[-1], quats[-1] = sc.object_pose()
            contacts[-1] = np.asarray(touching)
            mujoco.mj_kinematics(m, d)
            dropped = bool(np.linalg.norm((centres[-1] - sc.fingertips().mean(0)) - rel0) > gs.drop_distance_m)
        contacts_a = np.asarray(contacts)
        if int(contacts_a[-1].sum()) < gs.min_contacts:
            dropped = True
        twist, swing = twist_swing_deg(np.asarray(quats), settled.quat, axis)
        trans = np.linalg.norm(np.asarray(centres) - expected[: steps + 1], axis=-1) * 1e3
        return RotationResult(
            axis=axis, commanded_deg=cmd, object_deg=twist, off_axis_deg=swing, translation_mm=trans,
            contacts=contacts_a, slip_mm=meter.slip * 1e3, dropped=dropped, steps_run=steps, settled=settled,
            contact=sc.contact, link_contacts=np.asarray(links),
        )  # fmt: skip

