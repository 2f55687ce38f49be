"""More samples for the IK bank from the hand alone: jittered fingertips and the IK's posture there.

ANFIS-IK maps a fingertip to the joints of the project IK's posture for it: hand
kinematics, the same for every object. The rotation sequences sample that map only
along thin curves (the fingertip paths of the training objects), and a first-order
Sugeno system fitted there extrapolates badly a few millimetres off them: on a
held-out object, samples within 2 mm of a training fingertip have an IK error of
about 1e-7 rad^2, those 2-10 mm away 2e-5 to 3e-4 rad^2 (the held-out sphere's
fold, whose grasps are the widest).

So the IK bank also learns from fingertips jittered around the training ones
(Gaussian, ``jitter_m`` per coordinate), each solved by the project IK warm-started at
the sample's own joints (:meth:`~anfis_torch.hand.AllegroHand.ik`, the settings of the
analytical planner that made the data, so the posture is the one its sequences carry);
rows where any finger misses its target by more than the IK's tolerance, or ends at a
joint limit, are dropped. No object is involved: nothing of the held-out object is
seen. The PP and normal banks keep the rotation samples alone (they depend on the
object).

Shapes: N samples, F fingers, J joints.
"""

from __future__ import annotations

import numpy as np
import torch

from ..hand import AllegroHand, IKSettings

__all__ = ["jittered_ik_samples"]


def jittered_ik_samples(hand: AllegroHand, p: np.ndarray, q: np.ndarray, copies: int, jitter_m: float,
                        seed: int, settings: IKSettings | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``copies`` jittered copies of the fingertips ``p (N, F, 3)`` with their IK joints.

    Args:
        hand: the hand model (f1, f2, f3 chains and limits).
        p, q: (N, F, 3) fingertips and (N, F, J) joints of training samples (the warm starts).
        copies: jittered copies per sample (0: none).
        jitter_m: standard deviation of the Gaussian offset of each coordinate (m).
        seed: the offsets' random seed.
        settings: IK settings (default: those of :class:`~anfis_torch.planning.AnalyticalSettings`).

    Returns:
        ``(p (M, F, 3), q (M, F, J))``, M <= N * copies: the reached fingertips (FK of the joints,
        within the IK tolerance of the jittered targets) and the joints.
    """
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (3, 3) or q.shape[:2] != p.shape[:2]:
        raise ValueError(f"expected p (N, 3, 3) and q (N, 3, J), got {p.shape} and {q.shape}")
    if copies < 0 or not jitter_m >= 0:
        raise ValueError(f"expected copies >= 0 and jitter_m >= 0, got {copies} and {jitter_m}")
    n_j = q.shape[2]
    if copies == 0 or len(p) == 0:
        return np.zeros((0, 3, 3)), np.zeros((0, 3, n_j))
    if settings is None:
        from ..planning import AnalyticalSettings  # the planner that made the data

        settings = AnalyticalSettings().ik
    rng = np.random.default_rng(seed)
    target = np.repeat(p, copies, 0) + rng.normal(0.0, jitter_m, (len(p) * copies, 3, 3))
    warm = np.repeat(q, copies, 0)
    with torch.no_grad():
        res = hand.ik(torch.as_tensor(target, dtype=hand.dtype), torch.as_tensor(warm, dtype=hand.dtype), settings)
    qs = res.q.double().cpu()
    lo, hi = hand.lower_f.double().cpu(), hand.upper_f.double().cpu()
    inside = ((qs > lo + 1e-9) & (qs < hi - 1e-9)).all(-1).all(-1)  # no joint stopped at a limit
    ok = ((res.residual.double().cpu() <= settings.tol).all(-1) & inside).numpy()
    return res.p.double().cpu().numpy()[ok], qs.numpy()[ok]
