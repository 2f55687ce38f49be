"""Grip from proprioception: keep each fingertip pressing on the object without sensing the object.

A position-servoed finger squeezes an object by a target that lies ``depth``
inside it along the contact normal: the finger stops at the surface and the PD
spring, compressed by about ``depth``, is the grasp force.  When the plan's
fingertips drift away from the object (a learned planner on an unseen object
opens the grasp by 3-5 mm over 30 deg), the compression and the force go to zero
and the object slips out; where the plan presses into the object the force grows.

The hand still knows where its fingertips are (joint encoders and forward
kinematics), and where the plan put them.  How far a fingertip has gone past its
planned position along the inward normal,

    s_f = (p_measured_f - p_planned_f) . u_f        (u_f = -n_f, into the object),

is how far the object's surface has moved away from the plan there; the target's
depth ``s_f + hold`` keeps the spring compressed by ``hold`` whatever the drift.
:func:`grip_depth` moves each finger's depth a share ``gain`` of the way toward
that at every control period, clipped to ``[squeeze, max_m]`` (never below the
nominal squeeze, never past a bound where a finger that lost the object would
push on into the palm).  No tactile and no vision input: the fingertips and the
planner's own normals only.

It trades rotation for grip: fewer drops, and where the object must spin about a
contact normal more normal force means more torsional friction and less turn
(measured over the folds in ``docs/folds.md``, "Grip from proprioception").  Off by
default (``GripSettings.enabled``).

Shapes: F fingers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SQUEEZE_DAMPING", "GripSettings", "grip_depth", "squeeze_direction"]

#: m: damping of the squeeze's least-squares step (the fingers' Jacobians' smallest singular values are ~5e-3 m/rad)
SQUEEZE_DAMPING = 1e-3


@dataclass(frozen=True)
class GripSettings:
    """The grip regulator's settings.

    Attributes:
        enabled: False: the fixed squeeze (each target the nominal squeeze inside along the normal).
        hold_m: spring compression to keep (m).
        max_m: largest depth (m); the smallest is the nominal squeeze.
        gain: share of the way to the wanted depth moved per control period (0 < gain <= 1).
        period_s: control period (s); the Allegro's cycle is 3 ms.
    """

    enabled: bool = False
    hold_m: float = 0.002
    max_m: float = 0.006
    gain: float = 0.3
    period_s: float = 0.005

    def __post_init__(self) -> None:
        if not (0.0 <= self.max_m <= 0.02) or self.hold_m < 0:
            raise ValueError(f"expected 0 <= max_m <= 20 mm and hold_m >= 0, got max_m {self.max_m}, hold_m {self.hold_m}")
        if not 0.0 < self.gain <= 1.0 or not self.period_s > 0:
            raise ValueError(f"expected 0 < gain <= 1 and period_s > 0, got gain {self.gain}, period_s {self.period_s}")


def grip_depth(depth: np.ndarray, measured: np.ndarray, planned: np.ndarray, inward: np.ndarray,
               squeeze_m: float, settings: GripSettings) -> np.ndarray:
    """One control period of the regulator: the new squeeze depth of each finger.

    Args:
        depth: (F,) current depths (m); measured: (F, 3) fingertips from the joint encoders;
            planned: (F, 3) the plan's fingertips at this instant; inward: (F, 3) unit
            directions into the object (minus the planner's outward contact normals);
        squeeze_m: the nominal squeeze, the smallest depth (m).

    Returns:
        (F,) depths (m), in ``[squeeze_m, max(squeeze_m, max_m)]``.
    """
    depth = np.asarray(depth, dtype=np.float64)
    measured, planned, inward = (np.asarray(a, dtype=np.float64) for a in (measured, planned, inward))
    f = depth.shape[0]
    if depth.shape != (f,) or measured.shape != (f, 3) or planned.shape != (f, 3) or inward.shape != (f, 3):
        raise ValueError(f"expected depth (F,) and measured, planned, inward (F, 3), got {depth.shape}, "
                         f"{measured.shape}, {planned.shape}, {inward.shape}")
    past = ((measured - planned) * inward).sum(-1)  # (F,) how far past the plan, into the object
    hi = max(squeeze_m, settings.max_m)
    want = np.clip(past + settings.hold_m, squeeze_m, hi)
    return np.clip(depth + settings.gain * (want - depth), squeeze_m, hi)


def squeeze_direction(jac: np.ndarray, inward: np.ndarray, damping: float = SQUEEZE_DAMPING) -> np.ndarray:
    """Joint offsets per metre of squeeze: one damped least-squares step of each finger's position
    Jacobian toward ``inward``, ``J^T (J J^T + damping^2 I)^-1 u``.

    For a squeeze of a few millimetres it sets the grasp force, it does not place the tip (the
    linear step's error is a fraction of a millimetre).

    Args:
        jac: (..., F, 3, J) position Jacobians (m/rad); inward: (..., F, 3) unit directions.

    Returns:
        (..., F, J) rad per metre.
    """
    jac = np.asarray(jac, dtype=np.float64)
    u = np.asarray(inward, dtype=np.float64)
    if jac.ndim < 3 or jac.shape[-2] != 3 or u.shape != jac.shape[:-1]:
        raise ValueError(f"expected jac (..., F, 3, J) and inward (..., F, 3), got {jac.shape} and {u.shape}")
    jt = np.swapaxes(jac, -1, -2)  # (..., F, J, 3)
    a = jac @ jt + damping**2 * np.eye(3)  # (..., F, 3, 3)
    return (jt @ np.linalg.solve(a, u[..., None]))[..., 0]
