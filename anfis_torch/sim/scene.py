"""The MuJoCo scene: the project's Allegro URDF, palm fixed, and one free object.

Built with ``mjSpec`` from the project URDF (MuJoCo's URDF importer, with the
compiler extension ``<mujoco><compiler discardvisual fusestatic=false .../></mujoco>``
added in memory so the tip frames stay bodies).  What changes against the URDF:

* joint ``<dynamics>``: SimLab's damping 3-10 N m s/rad and friction 5-12 N m
  would freeze fingers whose motors give under 0.7 N m; the joints get the small
  armature, damping and friction of :class:`~anfis_torch.sim.settings.JointSettings`;
* the distal phalanx's collision box (20 x 28 mm, wider than the 24 mm tip sphere,
  so a finger would touch with a box edge) and the tip sphere become one capsule
  of the tip radius from the distal joint to the tip-sphere centre: a rubber
  fingertip whose end is exactly the tip sphere of the project's FK;
* the hand does not collide with itself, only with the object;
* 16 position servos (:class:`~anfis_torch.sim.settings.ActuatorSettings`), with the
  fingers' gravity compensated through them; or 16 torque motors for a controller
  outside MuJoCo (the deploy loop).

The world frame is the palm frame (``palm_link`` is welded to the world at the
origin), so gravity in the palm frame is the palm orientation.

Shapes: q16 (16,) joints in URDF order; F = 3 planner fingers f1, f2, f3.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ..data.objects import ObjectSpec
from ..hand import ALL_FINGERS, FINGER_JOINTS, FINGERS, N_JOINTS, TIP_LINKS, TIP_RADIUS, URDF_FINGERS, URDF_PATH
from .settings import ContactSettings, PhysicsSettings

__all__ = ["HandObjectScene", "DISTAL_LINKS", "object_geom_type", "rotation_to_quat"]

#: The distal link of each finger (its collision box becomes the fingertip capsule).
DISTAL_LINKS: dict[str, str] = {"f1": "link_3.0", "f2": "link_15.0", "f3": "link_7.0", "ring": "link_11.0"}

_URDF_IN_ALL = [ALL_FINGERS.index(f) for f in URDF_FINGERS]  # URDF (CAN) finger order in ALL_FINGERS
_URDF_EXTENSION = '<mujoco><compiler balanceinertia="true" discardvisual="true" fusestatic="false"/></mujoco>'
_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
# collision bits: the object collides with the hand, the hand not with itself
_HAND_CONTYPE, _HAND_CONAFFINITY = 0, 1
_OBJECT_CONTYPE, _OBJECT_CONAFFINITY = 1, 0


def object_geom_type(spec: ObjectSpec) -> tuple[mujoco.mjtGeom, tuple[float, float, float]]:
    """MuJoCo geom type and size of a data-set object (the sizes mean the same in both)."""
    s = tuple(float(v) for v in spec.size)
    if spec.shape == "sphere":
        return mujoco.mjtGeom.mjGEOM_SPHERE, (s[0], 0.0, 0.0)
    if spec.shape == "cylinder":  # radius, half length along local z
        return mujoco.mjtGeom.mjGEOM_CYLINDER, (s[0], s[1], 0.0)
    if spec.shape == "box":  # half extents
        return mujoco.mjtGeom.mjGEOM_BOX, (s[0], s[1], s[2])
    if spec.shape == "ellipsoid":  # semi-axes
        return mujoco.mjtGeom.mjGEOM_ELLIPSOID, (s[0], s[1], s[2])
    raise ValueError(f"expected an object shape sphere, cylinder, box or ellipsoid, got {spec.shape!r}")


def rotation_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (4,) (w, x, y, z)."""
    rot = np.asarray(rot, dtype=np.float64)
    if rot.shape != (3, 3):
        raise ValueError(f"expected a rotation matrix of shape (3, 3), got {rot.shape}")
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(9))
    return quat


def _load_urdf_spec(urdf_path: Path) -> mujoco.MjSpec:
    text = urdf_path.read_text()
    head = text.find("<robot")
    end = text.find(">", head)
    if head < 0 or end < 0:
        raise ValueError(f"expected a URDF with a <robot> element in {urdf_path}, found none")
    return mujoco.MjSpec.from_string(text[: end + 1] + _URDF_EXTENSION + text[end + 1 :])


def _build_spec(obj: ObjectSpec | None, settings: PhysicsSettings, urdf_path: Path) -> mujoco.MjSpec:
    s = settings
    spec = _load_urdf_spec(urdf_path)
    spec.modelname = "allegro_hand_object"
    spec.compiler.discardvisual = False  # keep the non-colliding probe spheres added below
    opt = spec.option
    opt.timestep = s.timestep
    opt.integrator = _INTEGRATORS[s.integrator]
    opt.gravity = np.asarray(s.gravity_vector)
    _set_options(opt, s.contact)
    c = s.contact
    joints = {j.name: j for j in spec.joints}
    a = s.actuators
    servo = a.mode == "position"
    gravcomp = servo and a.gravity_compensation
    for i in range(N_JOINTS):
        j = joints[f"joint_{i}.0"]
        j.damping = [s.joints.damping, 0.0, 0.0]  # MuJoCo 4: linear, quadratic, cubic terms
        j.frictionloss = s.joints.frictionloss
        j.armature = s.joints.armature
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.actfrcrange = [-a.torque_limit[i], a.torque_limit[i]]
        j.actgravcomp = gravcomp
    for body in spec.bodies:
        if body.name == "world":
            continue
        body.gravcomp = 1.0 if gravcomp else 0.0
        for g in body.geoms:
            g.contype, g.conaffinity = _HAND_CONTYPE, _HAND_CONAFFINITY
            g.condim, g.friction = c.condim, list(c.friction)
            g.solref, g.solimp, g.margin = list(c.solref), list(c.solimp), c.margin
    for f in ALL_FINGERS:
        tip = spec.body(TIP_LINKS[f])
        for g in list(tip.geoms):
            spec.delete(g)
        distal = spec.body(DISTAL_LINKS[f])
        for g in list(distal.geoms):
            spec.delete(g)
        length = float(tip.pos[2])  # the tip-sphere centre on the distal link's z axis
        distal.add_geom(
            name=f"tip_{f}", type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0, 0, length],
            size=[TIP_RADIUS, 0, 0], contype=_HAND_CONTYPE, conaffinity=_HAND_CONAFFINITY, condim=c.condim,
            friction=list(c.friction), solref=list(c.solref), solimp=list(c.solimp), margin=c.margin,
            mass=0.0, density=0.0,
        )  # fmt: skip
        # the tip sphere of the project's FK as a probe: it never collides (distances and normals only)
        tip.add_geom(name=f"probe_{f}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[TIP_RADIUS, 0, 0], contype=0,
                     conaffinity=0, mass=0.0, density=0.0, group=3)  # fmt: skip
    for i in range(N_JOINTS):
        act = spec.add_actuator(name=f"servo_{i}", target=f"joint_{i}.0", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        if servo:
            act.set_to_position(kp=a.kp, kv=a.kd[i])
        else:
            act.set_to_motor()  # ctrl is the joint torque (N m), clamped to the joint's actuator range
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    if obj is not None:
        gtype, size = object_geom_type(obj)
        body = spec.worldbody.add_body(name="object", pos=list(obj.centre))
        body.add_freejoint(name="object")
        body.add_geom(
            name="object", type=gtype, size=list(size), mass=s.object_mass_kg, contype=_OBJECT_CONTYPE,
            conaffinity=_OBJECT_CONAFFINITY, condim=c.condim, friction=list(c.friction), solref=list(c.solref),
            solimp=list(c.solimp), margin=c.margin,
        )  # fmt: skip
    return spec


def _set_options(opt, contact: ContactSettings) -> None:
    opt.cone = _CONES[contact.cone]
    opt.impratio = contact.impratio


@dataclass(frozen=True)
class _Index:
    joint: np.ndarray  # (16,) joint ids of the hand, URDF order
    qpos: np.ndarray  # (16,) qpos addresses of the hand joints, URDF order
    dof: np.ndarray  # (16,) dof addresses
    tip_body: np.ndarray  # (4,) tip bodies of f1, f2, f3, ring
    tip_geom: np.ndarray  # (4,) fingertip capsules
    probe_geom: np.ndarray  # (4,) non-colliding tip spheres (distance queries)
    finger_of_body: np.ndarray  # (nbody,) finger index 0..2 (f1, f2, f3) of a body, -1 otherwise


class HandObjectScene:
    """The compiled hand (and object) with its data and index tables.

    Args:
        obj: the free object (``None``: the hand alone).
        settings: physics settings (contact, joints, servos, timestep, gravity).
        urdf_path: hand description; default the project's URDF.

    Attributes:
        model, data: MuJoCo ``MjModel`` / ``MjData``.
        obj, settings: as given.
        object_body, object_geom, object_qpos, object_dof: ids / addresses (-1 without an object).
    """

    def __init__(self, obj: ObjectSpec | None, settings: PhysicsSettings | None = None,
                 urdf_path: str | Path | None = None) -> None:  # fmt: skip
        self.obj = obj
        self.settings = settings or PhysicsSettings()
        self.urdf_path = Path(urdf_path) if urdf_path is not None else URDF_PATH
        if not self.urdf_path.is_file():
            raise FileNotFoundError(f"expected the Allegro URDF at {self.urdf_path}, found no file")
        self.spec = _build_spec(obj, self.settings, self.urdf_path)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"joint_{i}.0") for i in range(N_JOINTS)]
        finger_of_body = np.full(m.nbody, -1)
        for k, f in enumerate(FINGERS):
            for i in FINGER_JOINTS[f]:
                finger_of_body[m.jnt_bodyid[jid[i]]] = k
            finger_of_body[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TIP_LINKS[f])] = k
        self.index = _Index(
            joint=np.asarray(jid),
            qpos=np.asarray(m.jnt_qposadr[jid]),
            dof=np.asarray(m.jnt_dofadr[jid]),
            tip_body=np.asarray([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TIP_LINKS[f]) for f in ALL_FINGERS]),
            tip_geom=np.asarray([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"tip_{f}") for f in ALL_FINGERS]),
            probe_geom=np.asarray([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"probe_{f}") for f in ALL_FINGERS]),
            finger_of_body=finger_of_body,
        )
        if obj is not None:
            self.object_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
            self.object_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
            ojnt = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object")
            self.object_qpos = int(m.jnt_qposadr[ojnt])
            self.object_dof = int(m.jnt_dofadr[ojnt])
        else:
            self.object_body = self.object_geom = self.object_qpos = self.object_dof = -1
        self.contact = self.settings.contact

    # ------------------------------------------------------------------ settings
    def set_contact(self, contact: ContactSettings) -> None:
        """Apply contact settings to the compiled model (every geom; no recompilation)."""
        m = self.model
        m.geom_condim[:] = contact.condim
        m.geom_friction[:] = np.asarray(contact.friction)
        m.geom_solref[:] = np.asarray(contact.solref)
        m.geom_solimp[:] = np.asarray(contact.solimp)
        m.geom_margin[:] = contact.margin
        _set_options(m.opt, contact)
        self.contact = contact

    def set_gravity(self, gravity: tuple[float, float, float] | np.ndarray) -> None:
        """Gravity in the palm frame (m/s^2)."""
        self.model.opt.gravity[:] = np.asarray(gravity, dtype=np.float64)

    # ------------------------------------------------------------------ state
    def reset(self, q16: np.ndarray, centre: np.ndarray | None = None, rot: np.ndarray | None = None) -> None:
        """Hand at rest at ``q16`` (16,) with servo targets there (motors: zero torque); the object at rest at
        (centre (3,), rot (3, 3))."""
        m, d = self.model, self.data
        q16 = np.asarray(q16, dtype=np.float64)
        if q16.shape != (N_JOINTS,):
            raise ValueError(f"expected hand joints of shape ({N_JOINTS},), got {q16.shape}")
        mujoco.mj_resetData(m, d)
        d.qpos[self.index.qpos] = q16
        d.ctrl[:] = q16 if self.settings.actuators.mode == "position" else 0.0
        if self.object_body >= 0:
            if centre is None or rot is None:
                raise ValueError("expected the object's centre (3,) and rotation (3, 3) for a scene with an object, got None")
            d.qpos[self.object_qpos : self.object_qpos + 3] = np.asarray(centre, dtype=np.float64)
            d.qpos[self.object_qpos + 3 : self.object_qpos + 7] = rotation_to_quat(rot)
        mujoco.mj_forward(m, d)

    def hand_q(self) -> np.ndarray:
        """Hand joints (16,)."""
        return self.data.qpos[self.index.qpos].copy()

    def hand_qd(self) -> np.ndarray:
        """Hand joint velocities (16,)."""
        return self.data.qvel[self.index.dof].copy()

    def fingertips(self) -> np.ndarray:
        """Tip-sphere centres of f1, f2, f3 in the palm frame: (F, 3) (positions of the last forward pass)."""
        return self.data.xpos[self.index.tip_body[: len(FINGERS)]].copy()

    def fingertips_all(self) -> np.ndarray:
        """Tip-sphere centres of all four fingers in URDF order (index, middle, ring, thumb): (4, 3)."""
        return self.data.xpos[self.index.tip_body[_URDF_IN_ALL]].copy()

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Object centre (3,) and orientation quaternion (4,) (w, x, y, z), palm frame."""
        a = self.object_qpos
        if a < 0:
            raise ValueError("expected a scene with an object, got the hand alone")
        return self.data.qpos[a : a + 3].copy(), self.data.qpos[a + 3 : a + 7].copy()

    def object_rotation(self) -> np.ndarray:
        """Object orientation (3, 3), palm frame."""
        if self.object_body < 0:
            raise ValueError("expected a scene with an object, got the hand alone")
        return self.data.xmat[self.object_body].reshape(3, 3).copy()
