"""The one hand model: the Allegro right hand's URDF parsed once, one FK / Jacobian, one IK.

* :mod:`.fingers`: finger names, joint indices, the two finger orders, constants;
* :mod:`.chain`: the URDF -> :class:`ChainParams` (pytorch-kinematics' URDF reader) and
  the TorchScript-able FK / Jacobian / tip pose / gravity / inertia kernels;
* :mod:`.ik`: the damped-least-squares IK with the rest-posture null-space pull;
* :mod:`.model`: :class:`AllegroHand`, the batched friendly wrapper.

Training, data generation, the analytical planner, the physics model and the
deploy loop all use these; none has a kinematics of its own.

Shapes: B batch, F fingers (f1 index, f2 thumb, f3 middle), J joints per finger.
"""

from .chain import (
    ChainParams,
    HandDescription,
    fk,
    fk_jacobian,
    fk_pose,
    gravity_torques,
    joint_frames,
    mass_matrix_diagonal,
    potential_energy,
    read_urdf,
    select_fingers,
)
from .fingers import (
    ALL_FINGERS,
    FINGER_JOINTS,
    FINGER_NAMES,
    FINGERS,
    HOME_POSE,
    N_JOINTS,
    PLANNER_IN_URDF,
    RING,
    TIP_LINKS,
    TIP_RADIUS,
    URDF_FINGERS,
)
from .ik import IKOptions, IKResult, IKSettings, dls_ik, solve_ik
from .model import URDF_PATH, AllegroHand

__all__ = [
    "ALL_FINGERS",
    "AllegroHand",
    "ChainParams",
    "FINGERS",
    "FINGER_JOINTS",
    "FINGER_NAMES",
    "HOME_POSE",
    "HandDescription",
    "IKOptions",
    "IKResult",
    "IKSettings",
    "N_JOINTS",
    "PLANNER_IN_URDF",
    "RING",
    "TIP_LINKS",
    "TIP_RADIUS",
    "URDF_FINGERS",
    "URDF_PATH",
    "dls_ik",
    "fk",
    "fk_jacobian",
    "fk_pose",
    "gravity_torques",
    "joint_frames",
    "mass_matrix_diagonal",
    "potential_energy",
    "read_urdf",
    "select_fingers",
    "solve_ik",
]
