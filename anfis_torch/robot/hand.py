"""The Allegro right hand: URDF chains through pytorch-kinematics, fast batched FK, Jacobians and IK.

Shapes use the letters of DESIGN.md: B batch, F fingers (f1 index, f2 thumb,
f3 middle), J joints per finger (4). Joint vectors of the whole hand are
``(B, 16)`` in URDF order (index 0-3, middle 4-7, ring 8-11, thumb 12-15).
Positions are in metres in ``palm_link``; angles in rad.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytorch_kinematics as pk
import torch

from .ik import IKResult, IKSettings, solve_ik
from .kinematics import FingerParams, extract_finger_params, fk_jacobian_tensor, fk_numpy, fk_pose_tensor, fk_tensor

__all__ = [
    "ALL_FINGERS",
    "AllegroHand",
    "FINGERS",
    "FINGER_JOINTS",
    "FINGER_NAMES",
    "HOME_POSE",
    "N_JOINTS",
    "TIP_LINKS",
    "TIP_RADIUS",
    "URDF_PATH",
]

#: The project's URDF (the one place that names the file).
URDF_PATH: Path = Path(__file__).resolve().parents[2] / "urdf" / "allegro_hand_right" / "allegro_hand_right.urdf"

#: Fingers used by the planner, in the order of every F axis.
FINGERS: tuple[str, ...] = ("f1", "f2", "f3")
#: The planner fingers plus the unused ring finger.
ALL_FINGERS: tuple[str, ...] = ("f1", "f2", "f3", "ring")
#: Indices of each finger's joints in the 16-vector (URDF order).
FINGER_JOINTS: dict[str, tuple[int, ...]] = {
    "f1": (0, 1, 2, 3),
    "f2": (12, 13, 14, 15),
    "f3": (4, 5, 6, 7),
    "ring": (8, 9, 10, 11),
}
FINGER_NAMES: dict[str, str] = {"f1": "index", "f2": "thumb", "f3": "middle", "ring": "ring"}
TIP_LINKS: dict[str, str] = {"f1": "link_3.0_tip", "f2": "link_15.0_tip", "f3": "link_7.0_tip", "ring": "link_11.0_tip"}
N_JOINTS: int = 16
#: Radius of the fingertip spheres whose centres are the tip frames (m).
TIP_RADIUS: float = 0.012
#: Driver home pose (allegro_hand_parameters/initial_position.yaml), (16,) rad in URDF order.
HOME_POSE: tuple[float, ...] = tuple(
    math.radians(d) for d in (0, -10, 45, 45, 0, -10, 45, 45, 5, -5, 50, 45, 60, 25, 15, 45)
)

_JOINT_NAMES = tuple(f"joint_{i}.0" for i in range(N_JOINTS))


class AllegroHand:
    """Kinematics of the right Allegro hand for the three planner fingers.

    The URDF is parsed by pytorch-kinematics (one serial chain per finger, palm to
    tip-sphere centre); joint origins and axes are then extracted once into small
    tensors so that FK, Jacobians and IK of all fingers run as a few fused torch
    ops (``fk_tensor`` and friends), and as numpy for latency-bound single calls.

    Args:
        urdf_path: URDF file; default :data:`URDF_PATH`.
        dtype: dtype of every tensor the hand returns.
        device: device of every tensor.

    Attributes:
        lower, upper: (16,) joint limits.
        lower_f, upper_f: (F, J) limits of the planner fingers.
        q_rest_f: (F, J) rest posture of the IK null-space pull (mid-range).
        home: (16,) driver home pose; the ring finger is held there.
        params: FingerParams of the F planner fingers; ``params_all`` adds the ring.
        chains: finger name -> pytorch-kinematics SerialChain (float64, CPU).
    """

    def __init__(
        self,
        urdf_path: str | Path | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        self.urdf_path = Path(urdf_path) if urdf_path is not None else URDF_PATH
        if not self.urdf_path.is_file():
            raise FileNotFoundError(f"expected the Allegro URDF at {self.urdf_path}, found no file")
        urdf = self.urdf_path.read_bytes()
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.chains = {f: pk.build_serial_chain_from_urdf(urdf, TIP_LINKS[f]).to(dtype=torch.float64) for f in ALL_FINGERS}
        for f, chain in self.chains.items():
            names = tuple(chain.get_joint_parameter_names())
            expected = tuple(_JOINT_NAMES[i] for i in FINGER_JOINTS[f])
            if names != expected:
                raise ValueError(f"expected joints {expected} on the chain to {TIP_LINKS[f]}, got {names}")
        lower = torch.zeros(N_JOINTS, dtype=torch.float64)
        upper = torch.zeros(N_JOINTS, dtype=torch.float64)
        for f, chain in self.chains.items():
            idx = list(FINGER_JOINTS[f])
            lower[idx] = chain.low.to(torch.float64)
            upper[idx] = chain.high.to(torch.float64)
        kw = dict(dtype=dtype, device=self.device)
        self.lower = lower.to(**kw)
        self.upper = upper.to(**kw)
        self._idx_f = torch.tensor([FINGER_JOINTS[f] for f in FINGERS], device=self.device)  # (F, J)
        self.lower_f = self.lower[self._idx_f]  # (F, J)
        self.upper_f = self.upper[self._idx_f]
        self.q_rest_f = 0.5 * (self.lower_f + self.upper_f)  # (F, J)
        self.home = torch.tensor(HOME_POSE, **kw)  # (16,)
        self.params_all = extract_finger_params([self.chains[f] for f in ALL_FINGERS]).to(**kw)
        self.params = self.params_all.select(slice(0, len(FINGERS)))
        self._params_t = self.params.astuple()
        self._params_np = self.params.numpy()
        self._idx_np = np.asarray([FINGER_JOINTS[f] for f in FINGERS])  # (F, J)

    # ------------------------------------------------------------------ helpers
    def _as_q16(self, q16: torch.Tensor | np.ndarray | list) -> torch.Tensor:
        q = torch.as_tensor(q16, dtype=self.dtype, device=self.device)
        if q.dim() == 1:
            q = q[None]
        if q.dim() != 2 or q.shape[1] != N_JOINTS:
            raise ValueError(f"expected joint vectors of shape (B, {N_JOINTS}) or ({N_JOINTS},), got {tuple(q.shape)}")
        return q

    def _as_qf(self, qf: torch.Tensor | np.ndarray | list) -> torch.Tensor:
        q = torch.as_tensor(qf, dtype=self.dtype, device=self.device)
        if q.dim() == 2:
            q = q[None]
        if q.dim() != 3 or q.shape[1:] != (len(FINGERS), 4):
            raise ValueError(f"expected finger joints of shape (B, {len(FINGERS)}, 4) or ({len(FINGERS)}, 4), got {tuple(q.shape)}")
        return q

    def split(self, q16: torch.Tensor | np.ndarray) -> torch.Tensor:
        """(B, 16) or (16,) -> (B, F, J) joints of f1, f2, f3."""
        return self._as_q16(q16)[:, self._idx_f]  # (B, F, J)

    def merge(self, qf: torch.Tensor | np.ndarray, q16_rest: torch.Tensor | np.ndarray | None = None) -> torch.Tensor:
        """(B, F, J) finger joints into (B, 16); the other joints from ``q16_rest`` ((16,) or (B, 16), default home)."""
        qf = self._as_qf(qf)
        rest = self.home if q16_rest is None else torch.as_tensor(q16_rest, dtype=self.dtype, device=self.device)
        out = rest.expand(qf.shape[0], N_JOINTS).clone()  # (B, 16)
        out[:, self._idx_f.reshape(-1)] = qf.reshape(qf.shape[0], -1)
        return out

    # ------------------------------------------------------------------ kinematics
    def fingertips(self, q16: torch.Tensor | np.ndarray | list) -> torch.Tensor:
        """Tip-sphere centres of f1, f2, f3: (B, 16) or (16,) -> (B, F, 3)."""
        return self.fingertips_f(self.split(q16))

    def fingertips_f(self, qf: torch.Tensor | np.ndarray | list) -> torch.Tensor:
        """Tip-sphere centres from finger joints: (B, F, J) -> (B, F, 3)."""
        return fk_tensor(self._as_qf(qf), *self._params_t)

    def fingertips_all(self, q16: torch.Tensor | np.ndarray | list) -> torch.Tensor:
        """Tip-sphere centres of f1, f2, f3 and the ring finger: (B, 16) -> (B, 4, 3)."""
        q = self._as_q16(q16)
        idx = torch.tensor([FINGER_JOINTS[f] for f in ALL_FINGERS], device=self.device)
        return fk_tensor(q[:, idx], *self.params_all.astuple())

    def fingertips_numpy(self, q16: np.ndarray) -> np.ndarray:
        """float64 numpy fast path for latency-bound loops: (16,) or (B, 16) -> (F, 3) or (B, F, 3)."""
        q = np.asarray(q16, dtype=np.float64)
        single = q.ndim == 1
        if q.shape[-1] != N_JOINTS or q.ndim > 2:
            raise ValueError(f"expected joint vectors of shape (B, {N_JOINTS}) or ({N_JOINTS},), got {q.shape}")
        p = fk_numpy(q.reshape(-1, N_JOINTS)[:, self._idx_np], self._params_np)  # (B, F, 3)
        return p[0] if single else p

    def jacobian_f(self, qf: torch.Tensor | np.ndarray | list) -> torch.Tensor:
        """Position Jacobians d p / d q: (B, F, J) -> (B, F, 3, J) in m/rad."""
        return fk_jacobian_tensor(self._as_qf(qf), *self._params_t)[1]

    def fk_jacobian_f(self, qf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, F, J) -> tip positions (B, F, 3) and Jacobians (B, F, 3, J) in one pass."""
        return fk_jacobian_tensor(self._as_qf(qf), *self._params_t)

    def tip_pose_f(self, qf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, F, J) -> tip positions (B, F, 3) and tip-frame rotations (B, F, 3, 3) in the palm frame."""
        return fk_pose_tensor(self._as_qf(qf), *self._params_t)

    def fingertips_pk(self, q16: torch.Tensor | np.ndarray) -> torch.Tensor:
        """Reference FK through pytorch-kinematics (slow): (B, 16) -> (B, F, 3)."""
        q = self._as_q16(q16).to(dtype=torch.float64, device="cpu")
        tips = [self.chains[f].forward_kinematics(q[:, list(FINGER_JOINTS[f])]).get_matrix()[:, :3, 3] for f in FINGERS]
        return torch.stack(tips, 1).to(dtype=self.dtype, device=self.device)  # (B, F, 3)

    def jacobian_pk(self, qf: torch.Tensor) -> torch.Tensor:
        """Reference position Jacobians through pytorch-kinematics (slow): (B, F, J) -> (B, F, 3, J)."""
        q = self._as_qf(qf).to(dtype=torch.float64, device="cpu")
        jac = [self.chains[f].jacobian(q[:, i])[:, :3] for i, f in enumerate(FINGERS)]
        return torch.stack(jac, 1).to(dtype=self.dtype, device=self.device)

    # ------------------------------------------------------------------ limits and IK
    def limit_margin_f(self, qf: torch.Tensor) -> torch.Tensor:
        """Smallest distance of any joint to its limits, per finger: (B, F, J) -> (B, F) rad (< 0 outside)."""
        qf = self._as_qf(qf)
        return torch.minimum(qf - self.lower_f, self.upper_f - qf).amin(-1)

    def ik(
        self,
        target: torch.Tensor | np.ndarray,
        q0: torch.Tensor | np.ndarray | None = None,
        settings: IKSettings | None = None,
    ) -> IKResult:
        """Batched position-only IK of f1, f2, f3 with limits and the rest-posture null-space pull.

        Args:
            target: (B, F, 3) or (F, 3) tip targets in the palm frame (m).
            q0: (B, F, J) or (F, J) warm start; default the rest posture ``q_rest_f``.
            settings: tolerances and gains (default ``IKSettings()``).

        Returns:
            IKResult: q (B, F, J), p (B, F, 3), residual (B, F), converged (B, F), iterations.
        """
        t = torch.as_tensor(target, dtype=self.dtype, device=self.device)
        if t.dim() == 2:
            t = t[None]
        q_init = self.q_rest_f if q0 is None else torch.as_tensor(q0, dtype=self.dtype, device=self.device)
        return solve_ik(self.params, t, q_init, self.q_rest_f, self.lower_f, self.upper_f, settings or IKSettings())
