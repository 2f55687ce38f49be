"""Settings of the MuJoCo physics: contact model, joints and motors, grasp, rotation.

Every number here is a config value (``configs/physics/default.yaml`` mirrors
these defaults); the README section "Physics" says why each default was chosen.
All units SI (m, kg, s, rad) unless a name ends in ``_deg`` or ``_mm``.

The palm is fixed in the world and the world frame *is* the palm frame, so the
palm orientation is the direction of gravity in the palm frame
(:data:`PALM_ORIENTATIONS`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Mapping

from ..grip import GripSettings

__all__ = [
    "PALM_ORIENTATIONS",
    "ActuatorSettings",
    "ContactSettings",
    "GraspSettings",
    "JointSettings",
    "PhysicsSettings",
    "gravity_vector",
]

#: Palm orientations: unit gravity direction in the palm frame (+x palm normal on the
#: palmar side, +z along the extended fingers, +y toward the thumb side).
PALM_ORIENTATIONS: dict[str, tuple[float, float, float]] = {
    "palm_up": (-1.0, 0.0, 0.0),  # palm facing up: the object's weight presses toward the palm
    "palm_down": (1.0, 0.0, 0.0),  # palm facing down: the object hangs from the fingertips
    "fingers_up": (0.0, 0.0, -1.0),  # palm upright, fingers up (the deploy loop's default gravity)
    "fingers_down": (0.0, 0.0, 1.0),
    "thumb_up": (0.0, -1.0, 0.0),  # hand on its little-finger side
    "thumb_down": (0.0, 1.0, 0.0),
}

G: float = 9.81


def gravity_vector(orientation: str | tuple[float, float, float] | list) -> tuple[float, float, float]:
    """Gravity (m/s^2, palm frame) for a palm orientation name or a 3-vector (used as given)."""
    if isinstance(orientation, str):
        if orientation not in PALM_ORIENTATIONS:
            raise ValueError(f"expected a palm orientation in {sorted(PALM_ORIENTATIONS)} or a 3-vector, got {orientation!r}")
        return tuple(G * c for c in PALM_ORIENTATIONS[orientation])  # type: ignore[return-value]
    g = tuple(float(c) for c in orientation)
    if len(g) != 3:
        raise ValueError(f"expected gravity as 3 numbers (m/s^2, palm frame), got {orientation!r}")
    return g  # type: ignore[return-value]


@dataclass(frozen=True)
class ContactSettings:
    """Fingertip-object contact (MuJoCo soft contacts; overridable per rollout).

    Attributes:
        condim: 4 (soft finger: sliding + torsional friction) or 6 (also rolling friction); 3 is
            point contact with sliding friction only.
        sliding: Coulomb coefficient mu (rubber on a hard object: about 1).
        torsional: torsional friction, m (largest spin torque per normal force); a contact patch of
            radius a gives (2/3) mu a (uniform pressure) to (3 pi / 16) mu a (Hertz): about 2 mm for a
            12 mm rubber tip (E ~ 0.3 MPa) at the grasp's ~1 N (patch radius ~2.8 mm).
        rolling: rolling friction, m (the rolling-resistance lever arm; acts only with condim 6).
        cone: ``elliptic`` (the true friction cone) or ``pyramidal``.
        impratio: frictional-to-normal impedance ratio (elliptic cones; > 1 makes sticking stiffer).
        solref: (time constant s, damping ratio) of the contact constraint.
        solimp: MuJoCo constraint impedance (dmin, dmax, width m, midpoint, power).
        margin: contact detection margin (m); 0: contacts only where the shapes touch.
    """

    condim: int = 4
    sliding: float = 1.0
    torsional: float = 0.002
    rolling: float = 1.0e-4
    cone: str = "elliptic"
    impratio: float = 10.0
    solref: tuple[float, float] = (0.004, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    margin: float = 0.0

    def __post_init__(self) -> None:
        if self.condim not in (3, 4, 6):
            raise ValueError(f"expected condim 3, 4 or 6 (a frictionless contact cannot hold), got {self.condim}")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"expected cone 'elliptic' or 'pyramidal', got {self.cone!r}")
        if min(self.sliding, self.torsional, self.rolling) < 0 or self.impratio <= 0:
            raise ValueError(
                f"expected friction >= 0 and impratio > 0, got sliding {self.sliding}, torsional {self.torsional}, "
                f"rolling {self.rolling}, impratio {self.impratio}"
            )
        if len(self.solref) != 2 or len(self.solimp) != 5:
            raise ValueError(f"expected solref of 2 and solimp of 5 numbers, got {self.solref} and {self.solimp}")

    @property
    def friction(self) -> tuple[float, float, float]:
        """MuJoCo geom friction (sliding, torsional, rolling)."""
        return (self.sliding, self.torsional, self.rolling)


@dataclass(frozen=True)
class JointSettings:
    """Joint dynamics used instead of the URDF's ``<dynamics>`` (SimLab's damping 3-10 and
    friction 5-12 N m would freeze fingers whose motors give under 0.7 N m).

    The values are the project's kinematic simulated hand's (``deploy/sim_hand.py``): a
    reflected motor inertia, light viscous damping and Coulomb friction.
    """

    armature: float = 1.0e-3  # kg m^2
    damping: float = 0.02  # N m s / rad
    frictionloss: float = 0.005  # N m


@dataclass(frozen=True)
class ActuatorSettings:
    """Joint position servos: the V4 driver's PD in SI units, plus gravity compensation.

    The driver's ``gains_pd.yaml`` gives kp 4000 duty counts / rad and kd 150-300 counts
    per rad/s; a V4 turns 1200 counts into 1 N m, so kp = 3.33 N m / rad.  The torque
    limits are the driver's per-joint duty limits over 1200 (index/middle/ring 375, 675,
    450, 285; thumb 525, 405, 270, 270 counts).  Gravity on the fingers is compensated
    through the actuators (as the deploy loop adds G(q)), inside the same limits.

    ``mode="torque"`` makes the actuators plain motors (``ctrl`` in N m) for a controller outside
    MuJoCo (the deploy loop's PD over CAN); kp, kd and the gravity compensation are then unused.

    Attributes: mode ``position`` | ``torque``; kp (N m / rad); kd (16,) N m s / rad;
    torque_limit (16,) N m, URDF joint order; gravity_compensation (position mode only).
    """

    mode: str = "position"
    kp: float = 4000.0 / 1200.0
    kd: tuple[float, ...] = tuple(c / 1200.0 for c in (150.0, 200.0, 150.0, 150.0) * 3 + (300.0, 200.0, 200.0, 150.0))
    torque_limit: tuple[float, ...] = tuple(c / 1200.0 for c in (375, 675, 450, 285) * 3 + (525, 405, 270, 270))
    gravity_compensation: bool = True

    def __post_init__(self) -> None:
        if len(self.kd) != 16 or len(self.torque_limit) != 16:
            raise ValueError(f"expected 16 kd and 16 torque limits, got {len(self.kd)} and {len(self.torque_limit)}")
        if self.mode not in ("position", "torque"):
            raise ValueError(f"expected actuator mode 'position' or 'torque', got {self.mode!r}")
        if self.kp <= 0 or min(self.torque_limit) <= 0:
            raise ValueError(f"expected kp > 0 and torque limits > 0, got kp {self.kp}, limits {self.torque_limit}")


@dataclass(frozen=True)
class GraspSettings:
    """How a start grasp gets its grasp force and settles.

    Attributes:
        squeeze_m: depth of the squeeze: each fingertip's position target lies this far
            inside the object along its start contact normal (turned with the commanded
            rotation while rotating).  Targets on the surface give no grasp force.
        close_s: the fingers close with gravity off (the object supported, as by a hand that
            passes it over) ...
        settle_s: ... then gravity acts for this long before the rotation starts; the pose
            at its end is the reference of every rotation measure.
        drop_distance_m: the object is dropped when its centre moved this far relative to the
            fingertip centroid (the grasp) from where it settled ...
        min_contacts: ... or when fewer fingertips than this touch it at the end.
    """

    squeeze_m: float = 0.002
    close_s: float = 0.1
    settle_s: float = 0.2
    drop_distance_m: float = 0.02
    min_contacts: int = 2

    def __post_init__(self) -> None:
        if self.squeeze_m < 0 or self.close_s < 0 or self.settle_s < 0 or self.drop_distance_m <= 0:
            raise ValueError(
                f"expected squeeze, close and settle times >= 0 and a drop distance > 0, got {self.squeeze_m}, "
                f"{self.close_s}, {self.settle_s}, {self.drop_distance_m}"
            )


@dataclass(frozen=True)
class PhysicsSettings:
    """Everything the physics needs (see :mod:`anfis_torch.sim`).

    Attributes:
        gravity: palm orientation name (:data:`PALM_ORIENTATIONS`) or a gravity 3-vector (m/s^2).
        object_mass_kg: mass of the free object (uniform density).
        timestep: physics step (s).
        integrator: ``implicitfast`` (servo damping integrated implicitly) or ``euler``, ``implicit``, ``rk4``.
        step_s: duration of one commanded 0.5 deg step (the targets move linearly over it).
        hold_s: after the last step the targets hold still this long before the final measure
            (a position-servoed finger lags a moving target by ``kd / kp`` times its speed, about
            1 deg at 25 deg/s; the deploy loop, too, waits for the fingers to reach a target).
        contact, joints, actuators, grasp: the parts above.
        grip: the grip regulator (:mod:`anfis_torch.grip`; ``enabled=False``: the fixed squeeze).
    """

    gravity: str | tuple[float, float, float] = "palm_up"
    object_mass_kg: float = 0.07
    timestep: float = 0.001
    integrator: str = "implicitfast"
    step_s: float = 0.02
    hold_s: float = 0.3
    contact: ContactSettings = field(default_factory=ContactSettings)
    joints: JointSettings = field(default_factory=JointSettings)
    actuators: ActuatorSettings = field(default_factory=ActuatorSettings)
    grasp: GraspSettings = field(default_factory=GraspSettings)
    grip: GripSettings = field(default_factory=GripSettings)

    def __post_init__(self) -> None:
        gravity_vector(self.gravity)  # checks the name
        if self.integrator not in ("implicitfast", "implicit", "euler", "rk4"):
            raise ValueError(f"expected integrator implicitfast, implicit, euler or rk4, got {self.integrator!r}")
        if not (self.timestep > 0 and self.step_s >= self.timestep and self.object_mass_kg > 0 and self.hold_s >= 0):
            raise ValueError(
                f"expected timestep > 0, step_s >= timestep and a positive mass, got {self.timestep}, {self.step_s}, "
                f"{self.object_mass_kg}"
            )

    @property
    def gravity_vector(self) -> tuple[float, float, float]:
        return gravity_vector(self.gravity)

    @property
    def steps_per_command(self) -> int:
        """Physics steps per commanded step."""
        return max(1, int(round(self.step_s / self.timestep)))

    def to_dict(self) -> dict:
        return asdict(self)

    def with_contact(self, **changes: Any) -> "PhysicsSettings":
        """A copy with contact settings changed, e.g. ``with_contact(sliding=0.7)``."""
        return replace(self, contact=replace(self.contact, **changes))

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None, ignore: tuple[str, ...] = ()) -> "PhysicsSettings":
        """From a (Hydra) mapping with the layout of ``configs/physics/default.yaml``.

        Keys in ``ignore`` (e.g. the evaluation's own) are skipped; any other unknown key is refused.
        """
        cfg = dict(cfg or {})
        parts = {"contact": ContactSettings, "joints": JointSettings, "actuators": ActuatorSettings, "grasp": GraspSettings,
                 "grip": GripSettings}
        own = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - own - set(ignore))
        if unknown:
            raise ValueError(f"expected physics keys among {sorted(own | set(ignore))}, got unknown {unknown}")
        kw: dict[str, Any] = {}
        for key, value in cfg.items():
            if key in ignore:
                continue
            if key in parts:
                kw[key] = _dataclass_from(parts[key], value)
            elif key == "gravity" and not isinstance(value, str):
                kw[key] = tuple(float(v) for v in value)
            else:
                kw[key] = value
        return cls(**kw)


def _dataclass_from(kind, value: Mapping[str, Any] | None):
    value = dict(value or {})
    names = {f.name for f in fields(kind)}
    unknown = sorted(set(value) - names)
    if unknown:
        raise ValueError(f"expected {kind.__name__} keys among {sorted(names)}, got unknown {unknown}")
    kw = {k: (tuple(v) if isinstance(v, (list, tuple)) or type(v).__name__ == "ListConfig" else v) for k, v in value.items()}
    return kind(**kw)

