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

With ``control.grip.enabled`` (the default) the depth is not fixed:
:class:`GripControl` runs the regulator of :mod:`anfis_torch.grip` on the measured
joints (the fingertips of the encoders against the fingertips of the command) and
deepens a finger's squeeze where the object's surface moved away from the plan since
the first planner step, as the physics check's ``physics.grip`` does.

Shapes: q16 (16,) URDF order; tips (F, 3) planner fingers f1, f2, f3.
"""

from __future__ import annotations

import numpy as np

from anfis_torch.grip import GripRegulator, GripSettings, squeeze_direction

from .kinematics import PLANNER_FINGERS, HandModel

__all__ = ["GripControl", "squeeze_basis", "squeeze_offset"]


def _inward(tips: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    """(F, 3) unit directions of the squeeze: against ``normals``, else toward the centroid of ``tips``."""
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
    return u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)


def squeeze_basis(model: HandModel, q16: np.ndarray, tips: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """Joint offsets (F, 16) per metre of squeeze of each planner finger at ``q16``: row ``f`` moves
    fingertip ``f`` into the object (against ``normals``, else toward the centroid of ``tips``) by one
    damped least-squares step of its position Jacobian (:func:`anfis_torch.grip.squeeze_direction`);
    zero outside the finger's joints."""
    u = _inward(tips, normals)
    _, jac = model.finger_jacobian(q16)  # (4, 3, J)
    dq = squeeze_direction(jac[list(PLANNER_FINGERS)], u)  # (F, J)
    out = np.zeros((len(PLANNER_FINGERS), 16))
    for k, f in enumerate(PLANNER_FINGERS):
        out[k, 4 * f : 4 * f + 4] = dq[k]
    return out


def squeeze_offset(model: HandModel, q16: np.ndarray, tips: np.ndarray, depth: float | np.ndarray,
                   normals: np.ndarray | None = None) -> np.ndarray:
    """Joint offsets (16,) that move each planner fingertip ``depth`` into the object: against
    the object's outward contact ``normals`` when given, else toward the centroid of ``tips``.

    One damped least-squares step of each finger's position Jacobian at ``q16``
    (:func:`squeeze_basis`): for a squeeze of a few millimetres it sets the grasp force, it does
    not place the tip.  The ring finger's offsets are zero.

    Args:
        model: hand model; q16: (16,) joints the offset applies to; tips: (F, 3) the planner's
            fingertips (their centroid is the squeeze's aim); depth: metres, one for all fingers
            or (F,) each (0: no offset); normals: (F, 3) outward unit normals of the object at the
            contacts (the planner's).
    """
    depth = np.broadcast_to(np.asarray(depth, dtype=float), (len(PLANNER_FINGERS),))
    if not np.any(depth > 0.0):
        _inward(tips, normals)  # the same checks of the inputs
        return np.zeros(16)
    return depth @ squeeze_basis(model, q16, tips, normals)


class GripControl:
    """The deploy loop's squeeze offsets: a fixed depth, or the grip regulator's per finger.

    :meth:`step` at each planner step (new targets, fingertips, normals) and :meth:`cycle` every
    control cycle return the PD offsets (16,); with the regulator off, :meth:`cycle` never changes
    them.

    Args:
        model: hand model; squeeze_m: the nominal depth (m, 0: no squeeze and no regulator);
        grip: the regulator's settings; period_s: the loop's cycle (s).
    """

    def __init__(self, model: HandModel, squeeze_m: float, grip: GripSettings, period_s: float) -> None:
        self.model = model
        self.squeeze_m = float(squeeze_m)
        self.active = grip.enabled and self.squeeze_m > 0.0
        self.every = max(1, int(round(grip.period_s / period_s)))
        self.regulator = GripRegulator(len(PLANNER_FINGERS), self.squeeze_m, grip)
        self._n = 0
        self._steps = 0
        self._basis = np.zeros((len(PLANNER_FINGERS), 16))  # (F, 16) of the last step
        self._inward = np.zeros((len(PLANNER_FINGERS), 3))
        self.offsets = np.zeros(16)

    @property
    def depth(self) -> np.ndarray:
        """(F,) each finger's squeeze depth (m)."""
        return self.regulator.depth

    def step(self, goal16: np.ndarray, tips: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
        """The offsets at new planner targets ``goal16`` (16,) with the planner's ``tips`` (F, 3) and
        outward ``normals`` (F, 3) or None (toward the centroid)."""
        self._steps += 1
        if self.squeeze_m <= 0.0:
            return self.offsets  # zeros
        self._basis = squeeze_basis(self.model, goal16, tips, normals)
        self._inward = _inward(tips, normals)
        self.offsets = self.depth @ self._basis
        return self.offsets

    def cycle(self, q16: np.ndarray, cmd16: np.ndarray) -> np.ndarray:
        """One control cycle: measured joints ``q16`` and the command ``cmd16`` (16,, without the
        squeeze) -> the offsets (16,), updated every ``grip.period_s`` once the plan moves (the grasp
        settled at the first targets, :meth:`step`'s first call, is the regulator's reference)."""
        self._n += 1
        if not self.active or self._steps < 2 or self._n % self.every:
            return self.offsets
        # (F, 3) each: from the encoders, and where the command puts them
        measured, planned = self.model.fingertips_many(np.stack([q16, cmd16]))
        self.regulator.update(measured, planned, self._inward)
        self.offsets = self.depth @ self._basis  # the step's Jacobian steps, the new depths
        return self.offsets
