"""Names, joint indices and constants of the Allegro right hand's fingers.

Two finger orders are in use, and every array says which it has:

* **planner order** F = (f1 index, f2 thumb, f3 middle): the tripod of the
  planner, the data set and the planner file (:data:`FINGERS`);
* **URDF order** = the hand's CAN order (index, middle, ring, thumb), joints
  ``4 f .. 4 f + 3`` of the 16-vector (:data:`URDF_FINGERS`); the deploy side
  and the simulators speak it.

Joint vectors of the whole hand are ``(16,)`` or ``(B, 16)`` in URDF order.
"""

from __future__ import annotations

import math

__all__ = [
    "ALL_FINGERS",
    "FINGERS",
    "FINGER_JOINTS",
    "FINGER_NAMES",
    "HOME_POSE",
    "J",
    "N_JOINTS",
    "PLANNER_IN_URDF",
    "RING",
    "TIP_LINKS",
    "TIP_RADIUS",
    "URDF_FINGERS",
]

#: Fingers used by the planner, in the order of every F axis.
FINGERS: tuple[str, ...] = ("f1", "f2", "f3")
#: The planner fingers plus the unused ring finger.
ALL_FINGERS: tuple[str, ...] = ("f1", "f2", "f3", "ring")
#: The four fingers in URDF (and CAN) order: index, middle, ring, thumb.
URDF_FINGERS: tuple[str, ...] = ("f1", "f3", "ring", "f2")
#: Position of each planner finger f1, f2, f3 in :data:`URDF_FINGERS` (CAN finger numbers).
PLANNER_IN_URDF: tuple[int, int, int] = (0, 3, 1)
#: CAN finger number of the ring finger (not used by the planner).
RING: int = 2
#: Joints per finger.
J: int = 4
#: Joints of the hand.
N_JOINTS: int = 16
#: Indices of each finger's joints in the 16-vector (URDF order).
FINGER_JOINTS: dict[str, tuple[int, ...]] = {
    "f1": (0, 1, 2, 3),
    "f2": (12, 13, 14, 15),
    "f3": (4, 5, 6, 7),
    "ring": (8, 9, 10, 11),
}
FINGER_NAMES: dict[str, str] = {"f1": "index", "f2": "thumb", "f3": "middle", "ring": "ring"}
#: Tip frames: the centres of the fingertip spheres.
TIP_LINKS: dict[str, str] = {"f1": "link_3.0_tip", "f2": "link_15.0_tip", "f3": "link_7.0_tip", "ring": "link_11.0_tip"}
#: Radius of the fingertip spheres whose centres are the tip frames (m).
TIP_RADIUS: float = 0.012
#: Driver home pose (``initial_position.yaml`` of the V4 driver), (16,) rad in URDF order.
HOME_POSE: tuple[float, ...] = tuple(
    math.radians(d) for d in (0, -10, 45, 45, 0, -10, 45, 45, 5, -5, 50, 45, 60, 25, 15, 45)
)
