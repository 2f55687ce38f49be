"""What the object did: rotation from its quaternion, fingertip contacts, slip.

* Rotation about a palm axis ``a`` from the object's quaternion: the relative
  rotation ``R R_ref^T`` (palm frame) split into the twist about ``a`` and the
  swing off it (:mod:`anfis_torch.geometry`).
* A fingertip touches the object when MuJoCo has an active contact between the
  object and a geom of that finger.
* A finger's *link* touches the object when a geom of that finger other than its
  fingertip capsule does (a phalanx pressing on the object: a contact neither
  planner models).
* Slip of a finger: the time integral of the tangential relative velocity of the
  two materials at its contact points, ``int |(I - n n^T)(v_obj(c) - v_finger(c))| dt``
  (mean over the finger's contact points at each step).  Rolling moves the
  contact point over both surfaces but leaves the material velocities at it
  equal, so rolling is not slip; sliding is.

Shapes: F fingers (f1, f2, f3).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..geometry import swing_angle, twist_angle
from ..hand import FINGERS

__all__ = ["SlipMeter", "finger_contacts", "finger_of_geom", "link_contacts", "quat_matrix", "twist_swing_deg"]

_NF = len(FINGERS)


def quat_matrix(quat: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z) to rotation matrices: (..., 4) -> (..., 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(quat, dtype=np.float64), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def twist_swing_deg(quat: np.ndarray, quat_ref: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotation of ``quat`` relative to ``quat_ref`` (palm frame) about palm axis ``axis``, and off it.

    The relative rotation ``R R_ref^T`` split by :func:`anfis_torch.geometry.twist_angle` and
    :func:`~anfis_torch.geometry.swing_angle` (the project's one swing-twist implementation).

    Args:
        quat: (..., 4) orientations (w, x, y, z); quat_ref: (4,) or (..., 4) reference; axis: 0, 1, 2 (X, Y, Z).

    Returns:
        twist (...,) signed degrees about the axis, in (-180, 180]; swing (...,) degrees >= 0 off the axis.
    """
    if axis not in (0, 1, 2):
        raise ValueError(f"expected axis 0, 1 or 2 (X, Y, Z), got {axis}")
    rel = torch.from_numpy(quat_matrix(quat) @ np.swapaxes(quat_matrix(quat_ref), -1, -2))  # (..., 3, 3)
    return (np.degrees(twist_angle(rel, axis).numpy()), np.degrees(swing_angle(rel, axis).numpy()))


def finger_of_geom(scene) -> np.ndarray:
    """(ngeom,) index 0..2 of the finger (f1, f2, f3) a geom belongs to; -1 for the object, palm, ring."""
    out = scene.index.finger_of_body[np.asarray(scene.model.geom_bodyid)].copy()
    if scene.object_geom >= 0:
        out[scene.object_geom] = -1
    return out


def _active_finger_contacts(data, finger_of: np.ndarray) -> tuple[np.ndarray, np.ndarray, object]:
    """Active fingertip-object contacts of the last forward pass: first efc rows (K,), fingers (K,), the contacts.

    The hand collides only with the object, so every contact of a finger geom is one with the object.
    """
    con = data.contact
    adr = con.efc_address  # (K,) first constraint row, -1 when inactive
    finger = finger_of[con.geom].max(1)  # (K,) the finger's index (the object's entry is -1)
    keep = (adr >= 0) & (finger >= 0)
    return adr[keep], finger[keep], (con, keep)


def finger_contacts(scene) -> np.ndarray:
    """(F,) bool: the finger touches the object (at the scene's last forward pass)."""
    out = np.zeros(_NF, dtype=bool)
    if scene.data.ncon:
        out[_active_finger_contacts(scene.data, finger_of_geom(scene))[1]] = True
    return out


def _tip_geoms(scene) -> np.ndarray:
    """(ngeom,) bool: the geom is a fingertip capsule."""
    out = np.zeros(scene.model.ngeom, dtype=bool)
    tips = np.asarray(scene.index.tip_geom)
    out[tips[tips >= 0]] = True
    return out


def link_contacts(scene) -> np.ndarray:
    """(F,) bool: a geom of the finger other than its fingertip capsule touches the object (at the
    scene's last forward pass)."""
    out = np.zeros(_NF, dtype=bool)
    if scene.data.ncon:
        _, finger, (con, keep) = _active_finger_contacts(scene.data, finger_of_geom(scene))
        not_tip = ~_tip_geoms(scene)[con.geom[keep]].any(1)  # (K,) neither geom a fingertip
        out[finger[not_tip]] = True
    return out


class SlipMeter:
    """Integrates each finger's tangential relative velocity at its object contacts (m).

    Call :meth:`step` after every ``mj_step``: the contacts and constraint
    velocities then both belong to the state the step started from.  The
    tangential relative velocity of a contact is read from MuJoCo's constraint
    velocities ``efc_vel = J qvel`` in the contact frame: elliptic cones have one
    row per tangent direction; pyramidal cones a pair of edges ``n +- mu_i t_i``
    per direction, whose difference is ``2 mu_i v_t_i``.  A handful of contacts
    per step: plain Python floats beat numpy's per-call overhead here.
    """

    def __init__(self, scene) -> None:
        self.scene = scene
        self.finger_of_geom = finger_of_geom(scene).tolist()
        self.is_tip_geom = _tip_geoms(scene).tolist()
        self.link_touching = [False] * _NF  # the last step's link contacts (F,)
        self.dt = float(scene.model.opt.timestep)
        self.elliptic = scene.model.opt.cone == 1  # fixed for the meter's life: one rollout
        self._slip = [0.0] * _NF

    @property
    def slip(self) -> np.ndarray:
        """(F,) slip so far (m)."""
        return np.asarray(self._slip)

    def reset(self) -> None:
        self._slip = [0.0] * _NF

    def step(self) -> list[bool]:
        """Add this step's slip; returns the F contact flags of the step (any geom of the finger;
        :attr:`link_touching` holds those of its links other than the fingertip)."""
        d = self.scene.data
        touching = [False] * _NF
        link = self.link_touching = [False] * _NF
        n = d.ncon
        if n == 0:
            return touching
        con = d.contact
        geom, adr = con.geom.tolist(), con.efc_address.tolist()
        ev = d.efc_vel
        mu = None if self.elliptic else con.friction
        fog = self.finger_of_geom
        total, count = [0.0] * _NF, [0] * _NF
        for i in range(n):
            a = adr[i]
            g1, g2 = geom[i]
            g = g1 if fog[g1] >= 0 else g2  # the finger's geom; the object's entry is -1
            f = fog[g]
            if a < 0 or f < 0:
                continue
            if not self.is_tip_geom[g]:
                link[f] = True
            if mu is None:  # elliptic: rows normal, t1, t2, ...
                v1, v2 = ev[a + 1], ev[a + 2]
            else:  # pyramidal: rows (n + mu1 t1, n - mu1 t1, n + mu2 t2, n - mu2 t2, ...)
                v1 = (ev[a] - ev[a + 1]) / (2.0 * mu[i, 0])
                v2 = (ev[a + 2] - ev[a + 3]) / (2.0 * mu[i, 1])
            total[f] += math.hypot(v1, v2)
            count[f] += 1
        dt, slip = self.dt, self._slip
        for f in range(_NF):
            if count[f]:
                slip[f] += dt * total[f] / count[f]
                touching[f] = True
        return touching
