"""MuJoCo physics: the Allegro hand (project URDF, palm fixed) holding a free data-set object.

* :mod:`.settings` -- contact model, joints, servos, grasp, palm orientation (config values);
* :mod:`.scene` -- the MuJoCo model built from the URDF with ``mjSpec``, and its state;
* :mod:`.grasp` -- start grasps from the data set, the squeeze (grasp force), settling;
* :mod:`.measure` -- object rotation from its quaternion, fingertip contacts, slip;
* :mod:`.rollout` -- executes a planner's joint trajectory and measures the object;
* :mod:`.evaluation` -- many planned rotations from data-set grasps, summarised for the report;
* :mod:`.stop` -- the analytical planner's physics stop: a data-set run ends before the object is lost
  (imported on its own: it needs the data package's settings).

Shapes: F fingers (f1 index, f2 thumb, f3 middle), J joints per finger, T steps.
"""

from .evaluation import AXIS_NAMES, PlannedRotation, dataset_object, run_plans, summarize
from .grasp import SettledGrasp, StartGrasp, contact_normals, hand_q16, settle, squeeze_joints
from .measure import SlipMeter, finger_contacts, link_contacts, twist_swing_deg
from .rollout import PhysicsRollout, RotationResult
from .scene import HandObjectScene
from .settings import (
    PALM_ORIENTATIONS,
    ActuatorSettings,
    ContactSettings,
    GraspSettings,
    JointSettings,
    PhysicsSettings,
    gravity_vector,
)

__all__ = [
    "AXIS_NAMES",
    "ActuatorSettings",
    "ContactSettings",
    "GraspSettings",
    "HandObjectScene",
    "JointSettings",
    "PALM_ORIENTATIONS",
    "PhysicsRollout",
    "PhysicsSettings",
    "PlannedRotation",
    "RotationResult",
    "SettledGrasp",
    "SlipMeter",
    "StartGrasp",
    "contact_normals",
    "dataset_object",
    "finger_contacts",
    "link_contacts",
    "gravity_vector",
    "hand_q16",
    "run_plans",
    "settle",
    "squeeze_joints",
    "summarize",
    "twist_swing_deg",
]
