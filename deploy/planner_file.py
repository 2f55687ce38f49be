"""Load the exported planner file (``planner.pt``) and call it one step at a time.

The file is TorchScript, loaded with ``torch.jit.load`` alone (no training
code is imported).  Its contract::

    forward(fingertips: Tensor[B, F, 3], axis: int, sense: int)
        -> (fingertips_next: Tensor[B, F, 3], joints_next: Tensor[B, F, J])
    input_lower, input_upper: Tensor[F, 3]   # training input ranges

F = 3 fingers (f1 index, f2 thumb, f3 middle), J = 4 joints in URDF order
per finger, palm frame, metres and radians; axis 0/1/2 = X/Y/Z, sense ±1.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from deploy.safety import PlannerFault

__all__ = ["PlannerFileError", "LoadedPlanner", "load_planner"]


class PlannerFileError(PlannerFault):
    """The planner file is missing, not TorchScript, or does not obey the contract."""


class LoadedPlanner:
    """A loaded planner module with the friendly numpy call used by the loop.

    ``input_lower``, ``input_upper``: (F, 3) numpy copies of the training ranges.
    """

    def __init__(self, module: torch.jit.ScriptModule, source: str = "<module>") -> None:
        self.module = module
        self.source = source
        ranges = []
        for name in ("input_lower", "input_upper"):
            if not hasattr(module, name):
                raise PlannerFileError(f"expected attribute {name} (F=3, 3) on the planner {source}, got none")
            t = getattr(module, name)
            if not isinstance(t, torch.Tensor) or tuple(t.shape) != (3, 3):
                shape = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
                raise PlannerFileError(f"expected {name} of shape (3, 3) on the planner {source}, got {shape}")
            ranges.append(t.detach().to(torch.float64).cpu().numpy().copy())
        self.input_lower, self.input_upper = ranges
        if not np.all(self.input_upper >= self.input_lower):
            raise PlannerFileError(f"expected input_lower <= input_upper in {source}, got {self.input_lower} and {self.input_upper}")
        self.dtype = module.input_lower.dtype if module.input_lower.is_floating_point() else torch.float32

    def __call__(self, tips: np.ndarray, axis: int, sense: int) -> tuple[np.ndarray, np.ndarray]:
        """One planner step.  tips: (F, 3) -> (tips_next (F, 3), joints_next (F, J)), float64."""
        x = torch.from_numpy(np.ascontiguousarray(tips, dtype=np.float64)).to(self.dtype).unsqueeze(0)  # (1, F, 3)
        with torch.inference_mode():
            out = self.module(x, int(axis), int(sense))
        if not (isinstance(out, tuple) and len(out) == 2 and all(isinstance(o, torch.Tensor) for o in out)):
            raise PlannerFault(f"expected the planner to return (Tensor[B,3,3], Tensor[B,3,4]), got {type(out).__name__}")
        p, q = out
        if tuple(p.shape) != (1, 3, 3) or tuple(q.shape) != (1, 3, 4):
            raise PlannerFault(f"expected planner outputs of shapes (1, 3, 3) and (1, 3, 4), got {tuple(p.shape)} and {tuple(q.shape)}")
        return p[0].to(torch.float64).numpy(), q[0].to(torch.float64).numpy()

    def warm_up(self, axis: int, calls: int = 4) -> None:
        """Run the profiling executor's first calls now, not in the real-time loop."""
        x = (self.input_lower + self.input_upper) / 2.0  # (F, 3)
        for _ in range(calls):
            for sense in (1, -1):
                self(x, axis, sense)


def load_planner(path: str | Path) -> LoadedPlanner:
    """``torch.jit.load`` the planner file (CPU) and check its contract."""
    path = Path(path)
    if not path.is_file():
        raise PlannerFileError(f"expected a planner file at {path}, got no such file")
    try:
        module = torch.jit.load(str(path), map_location="cpu")
    except Exception as err:  # torch raises RuntimeError / ValueError variants
        raise PlannerFileError(f"expected a TorchScript planner in {path}, got {type(err).__name__}: {err}") from err
    module.eval()
    return LoadedPlanner(module, str(path))
