"""Write ``allegro_hand_right.urdf`` from the joint table of the Allegro V4 right hand.

Run from anywhere: ``python urdf/allegro_hand_right/make_urdf.py``. The file it
writes is committed; this script documents where every number comes from (see
README.md beside it) and regenerates the file byte for byte.
"""

from __future__ import annotations

from pathlib import Path

# name, parent, child, origin xyz (m), origin rpy (rad), axis, lower, upper, damping, friction
# Joint table of the Allegro Hand V4 (right), SimLab allegro_hand_ros_v4 @ b19b18e.
JOINTS = [
    ("joint_0.0", "palm_link", "link_0.0", (0.0, 0.0435, -0.001542), (-0.08726646255, 0.0, 0.0), (0, 0, 1), -0.47, 0.47, 3, 10),
    ("joint_1.0", "link_0.0", "link_1.0", (0.0, 0.0, 0.0164), (0.0, 0.0, 0.0), (0, 1, 0), -0.196, 1.61, 3, 5),
    ("joint_2.0", "link_1.0", "link_2.0", (0.0, 0.0, 0.054), (0.0, 0.0, 0.0), (0, 1, 0), -0.174, 1.709, 8, 10),
    ("joint_3.0", "link_2.0", "link_3.0", (0.0, 0.0, 0.0384), (0.0, 0.0, 0.0), (0, 1, 0), -0.227, 1.618, 10, 12),
    ("joint_4.0", "palm_link", "link_4.0", (0.0, 0.0, 0.0007), (0.0, 0.0, 0.0), (0, 0, 1), -0.47, 0.47, 3, 10),
    ("joint_5.0", "link_4.0", "link_5.0", (0.0, 0.0, 0.0164), (0.0, 0.0, 0.0), (0, 1, 0), -0.196, 1.61, 3, 5),
    ("joint_6.0", "link_5.0", "link_6.0", (0.0, 0.0, 0.054), (0.0, 0.0, 0.0), (0, 1, 0), -0.174, 1.709, 8, 10),
    ("joint_7.0", "link_6.0", "link_7.0", (0.0, 0.0, 0.0384), (0.0, 0.0, 0.0), (0, 1, 0), -0.227, 1.618, 10, 12),
    ("joint_8.0", "palm_link", "link_8.0", (0.0, -0.0435, -0.001542), (0.08726646255, 0.0, 0.0), (0, 0, 1), -0.47, 0.47, 3, 10),
    ("joint_9.0", "link_8.0", "link_9.0", (0.0, 0.0, 0.0164), (0.0, 0.0, 0.0), (0, 1, 0), -0.196, 1.61, 3, 5),
    ("joint_10.0", "link_9.0", "link_10.0", (0.0, 0.0, 0.054), (0.0, 0.0, 0.0), (0, 1, 0), -0.174, 1.709, 8, 10),
    ("joint_11.0", "link_10.0", "link_11.0", (0.0, 0.0, 0.0384), (0.0, 0.0, 0.0), (0, 1, 0), -0.227, 1.618, 10, 12),
    ("joint_12.0", "palm_link", "link_12.0", (-0.0182, 0.019333, -0.045987), (0.0, -1.65806278845, -1.5707963259), (-1, 0, 0), 0.263, 1.396, 3, 10),
    ("joint_13.0", "link_12.0", "link_13.0", (-0.027, 0.005, 0.0399), (0.0, 0.0, 0.0), (0, 0, 1), -0.105, 1.163, 3, 5),
    ("joint_14.0", "link_13.0", "link_14.0", (0.0, 0.0, 0.0177), (0.0, 0.0, 0.0), (0, 1, 0), -0.189, 1.644, 3, 10),
    ("joint_15.0", "link_14.0", "link_15.0", (0.0, 0.0, 0.0514), (0.0, 0.0, 0.0), (0, 1, 0), -0.162, 1.719, 3, 12),
]
EFFORT, VELOCITY = 15, 7  # as in the source URDF (placeholders there, not measured values)

# Fixed tip frames: centre of the r = 0.012 m fingertip sphere.
TIPS = [("link_3.0", 0.0267), ("link_7.0", 0.0267), ("link_11.0", 0.0267), ("link_15.0", 0.0423)]
TIP_RADIUS = 0.012

# Our own coarse collision shapes (not the source's): a box per phalanx along the
# link's +z with a nominal 20 mm x 28 mm cross-section, the palm as one box below
# palm_link, the fingertip spheres. Lengths are the joint-to-joint offsets above.
SECTION = (0.020, 0.028)
PALM_BOX = ((0.040, 0.110, 0.095), (-0.0095, 0.0, -0.0475))  # size, centre
# link -> length of its box along +z (distance to the next joint or to the tip-sphere centre)
LINK_LENGTH = {
    "link_0.0": 0.0164, "link_1.0": 0.054, "link_2.0": 0.0384, "link_3.0": 0.0267,
    "link_4.0": 0.0164, "link_5.0": 0.054, "link_6.0": 0.0384, "link_7.0": 0.0267,
    "link_8.0": 0.0164, "link_9.0": 0.054, "link_10.0": 0.0384, "link_11.0": 0.0267,
    "link_12.0": 0.0, "link_13.0": 0.0177, "link_14.0": 0.0514, "link_15.0": 0.0423,
}

# Link masses (kg): the SimLab description's values. Centres of mass and inertia
# tensors are ours: a uniform solid box of the collision shape of each link
# (CoM mid-phalanx), a solid sphere for the tips, the palm box for the palm. The
# source puts every CoM on the link's joint axis, which gives no gravity torque
# about the link's own joint; a mid-phalanx CoM is what a real finger has.
MASS = {
    "palm_link": 0.4154,
    "link_0.0": 0.0119, "link_1.0": 0.065, "link_2.0": 0.0355, "link_3.0": 0.0096,
    "link_4.0": 0.0119, "link_5.0": 0.065, "link_6.0": 0.0355, "link_7.0": 0.0096,
    "link_8.0": 0.0119, "link_9.0": 0.065, "link_10.0": 0.0355, "link_11.0": 0.0096,
    "link_12.0": 0.0176, "link_13.0": 0.0119, "link_14.0": 0.038, "link_15.0": 0.0388,
    "tip": 0.0168,
}
THUMB_BASE_BOX = 0.02  # link_12.0 has no length along +z: a 20 mm cube at its origin

HEADER = """<?xml version="1.0"?>
<!--
  Allegro Hand V4, right hand: kinematic description for anfis-torch.
  Written by make_urdf.py (same folder) from the joint table of the SimLab
  allegro_hand_ros_v4 description (commit b19b18e); see README.md for the
  provenance of every number, the frames and what differs from the source.
  Joint origins, axes, limits and dynamics: SimLab values, Copyright (c) 2016,
  SimLab, BSD-3-Clause. Link masses: SimLab values. Collision shapes, centres
  of mass and inertia tensors: ours (uniform solids of the collision shapes).
  No visuals.
-->
"""


def _f(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def _inertial(mass: float, com: tuple, diag: tuple) -> str:
    ixx, iyy, izz = diag
    return (
        "    <inertial>\n"
        f'      <origin xyz="{_f(com)}" rpy="0 0 0"/>\n'
        f'      <mass value="{mass}"/>\n'
        f'      <inertia ixx="{ixx:.6e}" ixy="0" ixz="0" iyy="{iyy:.6e}" iyz="0" izz="{izz:.6e}"/>\n'
        "    </inertial>\n"
    )


def _box_inertia(mass: float, size: tuple) -> tuple:
    """Principal inertia of a uniform solid box ``size = (x, y, z)`` about its centre."""
    x, y, z = size
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12)


def _box_link(name: str, length: float) -> str:
    mass = MASS[name]
    if length <= 0.0:
        c = THUMB_BASE_BOX
        return f'  <link name="{name}">\n' + _inertial(mass, (0, 0, 0), _box_inertia(mass, (c, c, c))) + "  </link>\n"
    sx, sy = SECTION
    return (
        f'  <link name="{name}">\n'
        + _inertial(mass, (0.0, 0.0, round(length / 2, 5)), _box_inertia(mass, (sx, sy, length)))
        + f"    <collision>\n"
        f'      <origin xyz="0 0 {length / 2:.5f}" rpy="0 0 0"/>\n'
        f'      <geometry><box size="{sx} {sy} {length}"/></geometry>\n'
        f"    </collision>\n"
        f"  </link>\n"
    )


def build() -> str:
    out = [HEADER, '<robot name="allegro_hand_right">\n']
    (px, py, pz), (cx, cy, cz) = PALM_BOX
    out.append(
        '  <link name="palm_link">\n'
        + _inertial(MASS["palm_link"], (cx, cy, cz), _box_inertia(MASS["palm_link"], (px, py, pz)))
        + "    <collision>\n"
        f'      <origin xyz="{cx} {cy} {cz}" rpy="0 0 0"/>\n'
        f'      <geometry><box size="{px} {py} {pz}"/></geometry>\n'
        "    </collision>\n"
        "  </link>\n"
    )
    for name, parent, child, xyz, rpy, axis, lo, hi, damping, friction in JOINTS:
        out.append(_box_link(child, LINK_LENGTH[child]))
        out.append(
            f'  <joint name="{name}" type="revolute">\n'
            f'    <parent link="{parent}"/>\n'
            f'    <child link="{child}"/>\n'
            f'    <origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/>\n'
            f'    <axis xyz="{" ".join(str(a) for a in axis)}"/>\n'
            f'    <limit lower="{lo}" upper="{hi}" effort="{EFFORT}" velocity="{VELOCITY}"/>\n'
            f'    <dynamics damping="{damping}" friction="{friction}"/>\n'
            f"  </joint>\n"
        )
    for link, offset in TIPS:
        tip = f"{link}_tip"
        i_tip = 0.4 * MASS["tip"] * TIP_RADIUS ** 2  # solid sphere
        out.append(
            f'  <link name="{tip}">\n'
            + _inertial(MASS["tip"], (0, 0, 0), (i_tip, i_tip, i_tip))
            + "    <collision>\n"
            '      <origin xyz="0 0 0" rpy="0 0 0"/>\n'
            f'      <geometry><sphere radius="{TIP_RADIUS}"/></geometry>\n'
            "    </collision>\n"
            "  </link>\n"
            f'  <joint name="{link.replace("link", "joint")}_tip" type="fixed">\n'
            f'    <parent link="{link}"/>\n'
            f'    <child link="{tip}"/>\n'
            f'    <origin xyz="0 0 {offset}" rpy="0 0 0"/>\n'
            "  </joint>\n"
        )
    out.append("</robot>\n")
    return "".join(out)


if __name__ == "__main__":
    path = Path(__file__).resolve().with_name("allegro_hand_right.urdf")
    path.write_text(build())
    print(f"wrote {path}")
