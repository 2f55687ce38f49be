"""A scripted stand-in for the exported planner, for dry runs and tests.

It is *not* the learned ANFIS planner: it rotates the three fingertips rigidly
about the chosen axis through their centroid, in steps of 0.5°, along a path
precomputed from one grasp (damped-least-squares IK on the URDF chains,
warm-started step by step, inside the joint limits).  At run time it snaps
its input to the nearest point of that path and returns the next point, so it
is kinematically consistent (FK of the returned joints equals the returned
fingertips) and fast (one distance table, no iterations).

It obeys the planner file contract of ``planner.pt``::

    forward(fingertips: Tensor[B, F, 3], axis: int, sense: int)
        -> (fingertips_next: Tensor[B, F, 3], joints_next: Tensor[B, F, J])
    input_lower, input_upper: Tensor[F, 3]

F = 3 fingers (f1 index, f2 thumb, f3 middle), J = 4, palm frame, metres and
radians; axis 0/1/2 = X/Y/Z, sense ±1.

Build one: ``python -m deploy.standin_planner --out planner_standin.pt``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from deploy.kinematics import PLANNER_FINGERS, HandModel, load_hand_model
from deploy.sim_hand import DEFAULT_POSE_DEG

__all__ = ["StandInPlanner", "build_standin_planner", "save_standin_planner", "rotation_path", "main"]

STEP_DEG = 0.5


class StandInPlanner(torch.nn.Module):
    """Table planner. tips: (3 axes, T, F, 3), joints: (3, T, F, J), valid: (3, 2) first/last valid row."""

    def __init__(
        self,
        tips: torch.Tensor,
        joints: torch.Tensor,
        valid: torch.Tensor,
        input_lower: torch.Tensor,
        input_upper: torch.Tensor,
        reach_deg: torch.Tensor,
    ) -> None:
        super().__init__()
        self.register_buffer("tips", tips)
        self.register_buffer("joints", joints)
        self.register_buffer("valid", valid)
        self.register_buffer("input_lower", input_lower)
        self.register_buffer("input_upper", input_upper)
        self.register_buffer("reach_deg", reach_deg)

    def forward(self, fingertips: torch.Tensor, axis: int, sense: int) -> tuple[torch.Tensor, torch.Tensor]:
        if fingertips.dim() != 3 or fingertips.size(1) != 3 or fingertips.size(2) != 3:
            raise ValueError("expected fingertips of shape (B, 3, 3)")
        if axis < 0 or axis > 2:
            raise ValueError("expected axis 0, 1 or 2")
        if sense != 1 and sense != -1:
            raise ValueError("expected sense +1 or -1")
        tab = self.tips[axis].to(fingertips.dtype)  # (T, F, 3)
        d = (fingertips.unsqueeze(1) - tab.unsqueeze(0)).pow(2).sum(dim=(2, 3))  # (B, T)
        i = d.argmin(dim=1)  # (B,)
        j = torch.clamp(i + sense, int(self.valid[axis, 0]), int(self.valid[axis, 1]))  # (B,)
        return tab[j], self.joints[axis][j].to(fingertips.dtype)  # (B, F, 3), (B, F, J)


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    if axis == 0:
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == 1:
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotation_path(
    model: HandModel, q0: np.ndarray, axis: int, max_deg: float, step_deg: float = STEP_DEG, tol: float = 1e-7
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Tips and joints along a rigid rotation of the grasp of ``q0`` (16,) about ``axis``.

    Returns tips (T, F, 3), joints (T, F, J) for angles from -reach_neg to
    +reach_pos in ``step_deg`` steps (ascending), and the two reaches in degrees:
    the path stops where IK leaves ``tol`` or the joint limits.
    """
    fingers = list(PLANNER_FINGERS)
    p0 = model.fingertips(q0)  # (F, 3)
    c = p0.mean(axis=0)
    n = int(round(max_deg / step_deg))
    sides: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for sense in (1, -1):
        q = q0.copy()
        rows: list[tuple[np.ndarray, np.ndarray]] = []
        for k in range(1, n + 1):
            target = (p0 - c) @ _rot(axis, math.radians(sense * k * step_deg)).T + c  # (F, 3)
            q_new, err = model.solve_fingertips(q, target)
            if err > tol:
                break
            q = q_new
            rows.append((target, np.stack([q[4 * f : 4 * f + 4] for f in fingers])))
        sides[sense] = rows
    neg = sides[-1][::-1]
    q0_rows = (p0, np.stack([q0[4 * f : 4 * f + 4] for f in fingers]))
    rows = neg + [q0_rows] + sides[1]
    tips = np.stack([r[0] for r in rows])
    joints = np.stack([r[1] for r in rows])
    return tips, joints, len(sides[-1]) * step_deg, len(sides[1]) * step_deg


def build_standin_planner(
    model: HandModel | None = None,
    q0: Sequence[float] | None = None,
    max_deg: float = 30.0,
    margin: float = 0.005,
) -> StandInPlanner:
    """Stand-in planner for the grasp of ``q0`` (16 rad; default the simulated hand's start pose).

    The training input ranges it reports are the box around its path, ``margin`` m wider.
    """
    model = model or load_hand_model()
    q0a = np.radians(np.asarray(DEFAULT_POSE_DEG, float)) if q0 is None else np.asarray(q0, float)
    if q0a.shape != (16,):
        raise ValueError(f"expected a start pose of shape (16,), got {q0a.shape}")
    paths = [rotation_path(model, q0a, a, max_deg) for a in range(3)]
    T = max(p[0].shape[0] for p in paths)
    tips = np.zeros((3, T, 3, 3))
    joints = np.zeros((3, T, 3, 4))
    valid = np.zeros((3, 2), dtype=np.int64)
    reach = np.zeros((3, 2))
    for a, (pt, pj, rn, rp) in enumerate(paths):
        t = pt.shape[0]
        tips[a, :t], joints[a, :t] = pt, pj
        tips[a, t:], joints[a, t:] = pt[-1], pj[-1]  # pad with the last row
        valid[a] = (0, t - 1)
        reach[a] = (rn, rp)
    all_tips = np.concatenate([p[0] for p in paths])  # (ΣT, F, 3)
    lower = all_tips.min(axis=0) - margin  # (F, 3)
    upper = all_tips.max(axis=0) + margin
    f64 = torch.float64
    return StandInPlanner(
        torch.tensor(tips, dtype=f64),
        torch.tensor(joints, dtype=f64),
        torch.tensor(valid),
        torch.tensor(lower, dtype=f64),
        torch.tensor(upper, dtype=f64),
        torch.tensor(reach, dtype=f64),
    )


def save_standin_planner(path: str | Path, **kwargs) -> Path:
    """Script the stand-in and ``torch.jit.save`` it to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scripted = torch.jit.script(build_standin_planner(**kwargs))
    tmp = path.with_name(path.name + ".tmp")
    torch.jit.save(scripted, str(tmp))
    tmp.replace(path)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m deploy.standin_planner", description="Write a scripted stand-in planner.pt")
    ap.add_argument("--out", default="planner_standin.pt")
    ap.add_argument("--urdf", default=None)
    ap.add_argument("--max-deg", type=float, default=30.0)
    args = ap.parse_args(argv)
    model = load_hand_model(args.urdf)
    path = save_standin_planner(args.out, model=model, max_deg=args.max_deg)
    reach = torch.jit.load(str(path)).reach_deg
    print(f"wrote {path}; reach per axis (deg, -/+): {reach.tolist()}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
