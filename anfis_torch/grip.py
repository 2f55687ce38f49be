"""Grip from proprioception: keep each fingertip on the object without sensing the object.

A position-servoed finger squeezes an object by a target that lies ``depth``
inside it along the contact normal: the finger stops at the surface and the PD
spring, compressed by about ``depth``, is the grasp force.  When the plan's
fingertips drift away from the object (a learned planner on an unseen object
opens the grasp by 3-5 mm over 30 deg), the compression and the force go to zero
and the object slips out.

The hand still knows where its fingertips are (joint encoders and forward
kinematics), and where the plan put them.  How far a fingertip has gone past its
planned position along the inward normal,

    s_f = (p_measured_f - p_planned_f) . u_f        (u_f = -n_f, into the object),

is how far the object's surface has moved away from the plan there (the spring's
compression is ``depth - s_f``).  :class:`GripRegulator` keeps each finger's
compression where the grasp settled it: at its first update it takes the fingers'
``s_f`` as their reference (a held grasp is a force balance, two fingers sit about
1 mm short of their plan and the thumb, opposing them, 0.8 mm past it), and then
moves each finger's depth a share ``gain`` of the way toward
``squeeze + s_f - s_f(reference)`` every control period, clipped to
``[squeeze, max_m]``: a finger the object moved away from gets a deeper target; one
that presses as it did keeps the nominal squeeze.  No tactile and no vision input:
the fingertips and the planner's own normals only.

Why against the settled reference: holding every finger's compression at the nominal
2 mm takes the grasp's position stiffness away (the regulator deepens the thumb,
which pushes the object on, which it follows; measured: the box's turn about Y fell
from 0.90 to 0.34-0.79 of the commanded angle over 10 deg); holding the *mean*
compression keeps the stiffness but does nothing where the plan opens one finger and
closes another, which is how a learned plan drifts.

Shapes: F fingers.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

__all__ = ["SQUEEZE_DAMPING", "GripRegulator", "GripSettings", "squeeze_direction"]

#: m: damping of the squeeze's least-squares step (the fingers' Jacobians' smallest singular values are ~5e-3 m/rad)
SQUEEZE_DAMPING = 1e-3


@dataclass(frozen=True)
class GripSettings:
    """The grip regulator's settings.

    Attributes:
        enabled: True: the regulator; False: the fixed squeeze (each target the nominal squeeze
            inside along the normal).
        max_m: largest depth (m); the smallest is the nominal squeeze.
        gain: share of the way to the wanted depth moved per update (0 < gain <= 1).
        period_s: time between updates (s); the Allegro's cycle is 3 ms.
    """

    enabled: bool = True
    max_m: float = 0.006
    gain: float = 0.3
    period_s: float = 0.005

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_m <= 0.02:
            raise ValueError(f"expected 0 <= max_m <= 20 mm, got max_m {self.max_m}")
        if not 0.0 < self.gain <= 1.0 or not self.period_s > 0:
            raise ValueError(f"expected 0 < gain <= 1 and period_s > 0, got gain {self.gain}, period_s {self.period_s}")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None, where: str = "grip") -> "GripSettings":
        """From a config mapping (``physics.grip``, ``control.grip``); null or missing keys keep their
        defaults, an unknown key is refused (``where`` names the mapping in the error)."""
        cfg = dict(cfg or {})
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - names)
        if unknown:
            raise ValueError(f"expected {where} keys among {sorted(names)}, got unknown {unknown}")
        return cls(**{k: v for k, v in cfg.items() if v is not None})


class GripRegulator:
    """Each finger's squeeze depth from the fingertips (see the module docstring).

    Args:
        n_fingers: F; squeeze_m: the nominal squeeze, the smallest depth (m); settings: the rest.

    Attributes:
        depth: (F,) current depths (m); reference: (F,) the first update's ``s_f`` (None before it).
    """

    def __init__(self, n_fingers: int, squeeze_m: float, settings: GripSettings) -> None:
        self.squeeze_m = float(squeeze_m)
        self.settings = settings
        self.depth = np.full(int(n_fingers), self.squeeze_m)
        self.reference: np.ndarray | None = None

    def update(self, measured: np.ndarray, planned: np.ndarray, inward: np.ndarray) -> np.ndarray:
        """One update: fingertips ``measured`` from the encoders and ``planned`` by the plan at this
        instant, ``inward`` unit directions into the object (all (F, 3)) -> the new depths (F,) (m)."""
        measured, planned, inward = (np.asarray(a, dtype=np.float64) for a in (measured, planned, inward))
        f = self.depth.shape[0]
        if measured.shape != (f, 3) or planned.shape != (f, 3) or inward.shape != (f, 3):
            raise ValueError(f"expected measured, planned and inward fingertips of shape ({f}, 3), got "
                             f"{measured.shape}, {planned.shape}, {inward.shape}")
        past = ((measured - planned) * inward).sum(-1)  # (F,) how far past the plan, into the object
        if self.reference is None:
            self.reference = past
        lo, hi = self.squeeze_m, max(self.squeeze_m, self.settings.max_m)
        want = np.clip(self.squeeze_m + past - self.reference, lo, hi)
        self.depth = np.clip(self.depth + self.settings.gain * (want - self.depth), lo, hi)
        return self.depth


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
