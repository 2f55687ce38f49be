"""Grasp force without object knowledge: the squeeze toward the grasp centroid.

Position targets exactly on an object's surface give no grasp force: the
object slides out.  The deploy loop knows the planner's fingertips, not the
object, so its squeeze moves every planner fingertip ``depth`` against the
object's contact normal *as the planner learned it* (the planner file's ANFIS-N
bank; recomputed at every planner step, so it turns with the grasp), or, with a
planner file without normals or ``squeeze_along: centroid``, toward the centroid
of the planner's fingertips.  The offset acts in the PD term only: tracking and the
planner's "reached" test compare the measured joints with the planner's own
targets, which a finger blocked by the object meets.

On flat faces a squeeze toward the centroid also pushes along the face and
uses up friction; along the learned normals it pushes where the physics check in
``anfis_torch.sim`` pushes.

Shapes: q16 (16,) URDF order; tips (F, 3) planner fingers f1, f2, f3.
"""

from __future__ import annotations

import numpy as np

from anfis_torch.grip import squeeze_direction

from .kinematics import PLANNER_FINGERS, HandModel

__all__ = ["squeeze_offset"]


def squeeze_offset(model: HandModel, q16: np.ndarray, tips: np.ndarray, depth: float,
                   normals: np.ndarray | None = None) -> np.ndarray:
    """Joint offsets (16,) that move each planner fingertip ``depth`` into the object: against
    the object's outward contact ``normals`` when given, else toward the centroid of ``tips``.

    One damped least-squares step of each finger's position Jacobian at ``q16``: for a 2 mm
    squeeze it sets the grasp force, it does not place the tip (the error of the linear step is a
    fraction of a millimetre).  The ring finger's offsets are zero.

    Args:
        model: hand model; q16: (16,) joints the offset applies to; tips: (F, 3) the planner's
            fingertips (their centroid is the squeeze's aim); depth: metres (0: no offset);
            normals: (F, 3) outward unit normals of the object at the contacts (the planner's).
    """
    out = np.zeros(16)
    if depth <= 0.0:
        return out
    tips = np.asarray(tips, dtype=float)
    if tips.shape != (len(PLANNER_FINGERS), 3):
        raise ValueError(f"expected planner fingertips of shape ({len(PLANNER_FINGERS)}, 3), got {tips.shape}")
    if normals is not None:
        normals = np.asarray(normals, dtype=float)
        if normals.shape != tips.shape or not np.all(np.isfinite(normals)):
            raise ValueError(f"expected finite contact normals of shape {tips.shape}, got {normals.shape}")
        u = -normals  # (F, 3) into the object
    else:
        u = tips.mean(0) - tips  # (F, 3) toward the centroid
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    _, jac = model.finger_jacobian(q16)  # (4, 3, J)
    jf = jac[list(PLANNER_FINGERS)]  # (F, 3, J)
    dq = depth * squeeze_direction(jf, u)  # (F, J)
    for k, f in enumerate(PLANNER_FINGERS):
        out[4 * f : 4 * f + 4] = dq[k]
    return out
