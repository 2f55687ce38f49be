"""The deploy side's view of the one hand model: numpy joint vectors in, numpy out.

The kinematics, gravity and IK are :mod:`anfis_torch.hand` (the URDF parsed once
by pytorch-kinematics' reader, one FK / Jacobian / gravity kernel, one IK); this
module only adapts them to what the loop and the simulated hand handle every
cycle: one ``(16,)`` joint vector in URDF order. FK, Jacobians and gravity run
the hand model's kernels on numpy arrays (its ``*_numpy`` entry points: at
batch 1 a torch call costs several times the arithmetic, see
``benchmarks/bench_deploy.py``). Fingers are in the driver's (CAN) order
0 index, 1 middle, 2 ring, 3 thumb (joints ``4 f .. 4 f + 3``). The planner's
fingers F = (f1 index, f2 thumb, f3 middle) are :data:`PLANNER_FINGERS` in that
order. ``anfis_torch.hand`` is not training code: deploy imports it, and still
never imports Lightning, Hydra or the training pipeline.

Shapes: ``q (16,)`` joint angles in URDF order; ``(4, J)`` per CAN finger,
``J = 4``; fingertips ``(4, 3)`` or, for the planner, ``(F, 3)`` with F = 3.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from anfis_torch.hand import PLANNER_IN_URDF, RING, TIP_LINKS, URDF_FINGERS, URDF_PATH, AllegroHand, IKSettings
from anfis_torch.hand.chain import fk_jacobian_numpy, fk_numpy, gravity_torques_numpy, params_numpy

__all__ = [
    "DEFAULT_URDF",
    "TIP_LINKS",
    "PLANNER_FINGERS",
    "RING_FINGER",
    "HandModel",
    "load_hand_model",
]

#: The project URDF.
DEFAULT_URDF: Path = URDF_PATH
#: Tip frames (tip-sphere centres) of the CAN fingers 0..3.
TIP_LINKS: tuple[str, ...] = tuple(TIP_LINKS[f] for f in URDF_FINGERS)  # type: ignore[assignment]
#: CAN finger index of the planner's f1 (index), f2 (thumb), f3 (middle).
PLANNER_FINGERS: tuple[int, int, int] = PLANNER_IN_URDF
#: The ring finger: not used by the planner, held in a fixed pose.
RING_FINGER: int = RING

#: IK for the deploy side's start poses and stand-in paths: converged to 1e-9 rad steps.
_IK = IKSettings(tol=1e-7, step_tol=1e-9, max_iters=500)


class HandModel:
    """The hand model with numpy ``(16,)`` joint vectors, for the loop and the simulated hand.

    Args:
        urdf: URDF path or XML text.
        source: name of the URDF in messages (default: the path).

    Attributes:
        hand: the :class:`anfis_torch.hand.AllegroHand` behind it (float64, CPU).
        joint_names: 16 names in URDF order; lower, upper: (16,) limits (rad).
        masses: (4, J) lumped link masses (kg), CAN finger order.
    """

    def __init__(self, urdf: str | Path, source: str | None = None) -> None:
        self.hand = AllegroHand(urdf, dtype=torch.float64)
        self.source = source or str(self.hand.urdf_path)
        self.joint_names = self.hand.joint_names
        self.lower = self.hand.lower.numpy().copy()
        self.upper = self.hand.upper.numpy().copy()
        self.masses = self.hand.masses.numpy().copy()
        self._chain = params_numpy(self.hand.chain_urdf)  # (4 fingers, URDF order), numpy
        self._planner = list(PLANNER_FINGERS)

    @staticmethod
    def _a(q: np.ndarray) -> np.ndarray:
        a = np.asarray(q, dtype=np.float64)
        if a.shape != (16,):
            raise ValueError(f"expected a joint vector of shape (16,), got {a.shape}")
        return a

    @classmethod
    def _q(cls, q: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(cls._a(q))

    def fingertips_all(self, q: np.ndarray) -> np.ndarray:
        """Tip-sphere centres of the four CAN fingers in the palm frame.  q: (16,) -> (4, 3)"""
        return fk_numpy(self._a(q).reshape(1, 4, 4), self._chain)[0]

    def fingertips(self, q: np.ndarray) -> np.ndarray:
        """Planner fingertips f1 index, f2 thumb, f3 middle.  q: (16,) -> (F, 3)"""
        return self.fingertips_all(q)[self._planner]

    def fingertips_many(self, q: np.ndarray) -> np.ndarray:
        """Planner fingertips of several joint vectors in one pass.  q: (B, 16) -> (B, F, 3)"""
        a = np.asarray(q, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 16:
            raise ValueError(f"expected joint vectors of shape (B, 16), got {a.shape}")
        return fk_numpy(a.reshape(-1, 4, 4), self._chain)[:, self._planner]

    def finger_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip positions and position Jacobians of the CAN fingers.  q: (16,) -> ((4, 3), (4, 3, J))"""
        p, jac = fk_jacobian_numpy(self._a(q).reshape(1, 4, 4), self._chain)
        return p[0], jac[0]

    def solve_fingertips(self, q0: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, float]:
        """The project's IK for the planner fingers, warm-started at ``q0``, inside the limits.

        The redundant joint of each finger is resolved toward the rest posture, so the
        posture depends on the targets only, not on ``q0``.

        Args:
            q0: (16,) start; the ring finger keeps its value.
            targets: (F, 3) tip targets for f1, f2, f3.

        Returns:
            q (16,), the largest residual (m).
        """
        q0t = self._q(q0)
        t = np.asarray(targets, dtype=np.float64)
        if t.shape != (3, 3):
            raise ValueError(f"expected targets of shape (3, 3) for f1, f2, f3, got {t.shape}")
        sol = self.hand.ik(torch.from_numpy(t), q0=self.hand.split(q0t), settings=_IK)
        q = self.hand.merge(sol.q, q0t)[0].numpy()
        return q, float(sol.residual.max())

    def gravity_torques(self, q: np.ndarray, gravity: np.ndarray) -> np.ndarray:
        """Joint torques that hold the fingers against ``gravity`` (3,) m/s^2, palm frame.  q: (16,) -> (16,)

        The simulated hand applies ``-G(q)``; the controller adds ``+G(q)``.
        """
        return gravity_torques_numpy(self._a(q).reshape(1, 4, 4), self._chain, gravity).reshape(16)

    def potential_energy(self, q: np.ndarray, gravity: np.ndarray) -> float:
        """V(q) (J); its gradient is :meth:`gravity_torques`."""
        with torch.inference_mode():
            return float(self.hand.potential_energy(self._q(q), gravity)[0])

    def mass_matrix_diagonal(self, q: np.ndarray) -> np.ndarray:
        """Diagonal of each finger's joint-space inertia M(q), kg m^2.  q: (16,) -> (16,)"""
        with torch.inference_mode():
            return self.hand.mass_matrix_diagonal(self._q(q))[0].numpy()


def load_hand_model(urdf_path: str | Path | None = None) -> HandModel:
    """The hand model of the project URDF (default :data:`DEFAULT_URDF`) or of another URDF file."""
    path = Path(urdf_path) if urdf_path is not None else DEFAULT_URDF
    if not path.is_file():
        raise FileNotFoundError(f"expected the Allegro URDF at {path}, got no such file")
    return HandModel(path, source=str(path))
