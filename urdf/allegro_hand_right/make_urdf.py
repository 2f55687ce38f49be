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

HEADER = """<?xml version="1.0"?>
<!--
  Allegro Hand V4, right hand: kinematic description for anfis-torch.
  Written by make_urdf.py (same folder) from the joint table of the SimLab
  allegro_hand_ros_v4 description (commit b19b18e); see README.md for the
  provenance of every number, the frames and what differs from the source.
  Joint origins, axes, limits and dynamics: SimLab values, Copyright (c) 2016,
  SimLab, BSD-3-Clause. Collision shapes: our own coarse approximation.
  No visuals, no inertials (kinematic use only).
-->
"""


def _f(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def _box_link(name: str, length: float) -> str:
    if length <= 0.0:
        return f'  <link name="{name}"/>\n'
    sx, sy = SECTION
    return (
        f'  <link name="{name}">\n'
        f"    <collision>\n"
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
        "    <collision>\n"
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
        out.append(
            f'  <link name="{tip}">\n'
            "    <collision>\n"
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
