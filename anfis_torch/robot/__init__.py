"""The Allegro right hand (URDF via pytorch-kinematics), batched FK / Jacobians / IK, and the analytical planner.

Shapes: B batch, F fingers (f1 index, f2 thumb, f3 middle), J joints per finger.
"""

from .hand import (
    ALL_FINGERS,
    FINGER_JOINTS,
    FINGER_NAMES,
    FINGERS,
    HOME_POSE,
    N_JOINTS,
    TIP_LINKS,
    TIP_RADIUS,
    URDF_PATH,
    AllegroHand,
)
from .ik import IKResult, IKSettings, dls_ik_tensor, solve_ik
from .planner import AXES, AnalyticalPlanner, PlannerSettings, Rollout, StepResult, StopReason
from .kinematics import FingerParams, extract_finger_params, fk_jacobian_tensor, fk_numpy, fk_pose_tensor, fk_tensor

__all__ = [
    "ALL_FINGERS",
    "AXES",
    "AnalyticalPlanner",
    "PlannerSettings",
    "Rollout",
    "StepResult",
    "StopReason",
    "AllegroHand",
    "FINGERS",
    "FINGER_JOINTS",
    "FINGER_NAMES",
    "FingerParams",
    "HOME_POSE",
    "IKResult",
    "IKSettings",
    "N_JOINTS",
    "TIP_LINKS",
    "TIP_RADIUS",
    "URDF_PATH",
    "dls_ik_tensor",
    "extract_finger_params",
    "fk_jacobian_tensor",
    "fk_numpy",
    "fk_pose_tensor",
    "fk_tensor",
    "solve_ik",
]
