"""Load the exported planner file (``planner.pt`` or ``planner.pt2``) and call it one step at a time.

Both files are loaded with torch alone (no training code is imported).  The
contract the loop sees is the same::

    planner.plan(tips (F, 3), axis, sense) -> Step(tips_next (F, 3), joints_next (F, J),
                                                   normals_next (F, 3) | None, reason: str)
    planner(tips, axis, sense) -> (tips_next, joints_next)            numpy float64
    planner.normals(tips (F, 3)) -> (F, 3) | None                     the object's contact normals
    input_lower, input_upper: (F, 3)                                  training input ranges

``reason`` is ``""`` where the planner's own checks (the analytical planner's
feasibility checks on its predictions: joint margins, the friction cone and the
fingertip cap about the learned normals, the predicted tip against FK of the
predicted joints, fingertip distances, the palm) accept the step, else the name
of the check that refused it (``joint_limit``, ``friction``, ...).  A planner file
written before those checks existed has no normals (``None``) and accepts every step.

F = 3 fingers (f1 index, f2 thumb, f3 middle), J = 4 joints in URDF order
per finger, palm frame, metres and radians; axis 0/1/2 = X/Y/Z, sense ±1.

* ``planner.pt``: TorchScript (``torch.jit.load``), ``forward(fingertips
  Tensor[B, F, 3], axis: int, sense: int) -> (Tensor[B, F, 3], Tensor[B, F, J])``,
  ``plan(fingertips, axis, sense) -> (Tensor[B, F, 3], Tensor[B, F, J], Tensor[B, F, 3],
  Tensor[B] int64)``, ``normals(fingertips) -> Tensor[B, F, 3]`` and the attributes
  ``input_lower`` / ``input_upper``; the reason codes are those of
  ``anfis_torch.planning.StopReason`` (:data:`STOP_NAMES` here).
* ``planner.pt2``: a ``torch.export`` archive, either the exported program
  (``torch.export.load``) or an AOTInductor package
  (``torch._inductor.aoti_load_package``).  Tensors only:
  ``forward(fingertips Tensor[B, F, 3], bank Tensor[] int64) -> (tips_next
  Tensor[B, F, 3], joints_next Tensor[B, F, J], normals_next Tensor[B, F, 3], reason
  Tensor[B] int64, in_range Tensor[B] bool, normals Tensor[B, F, 3])``, ``bank`` the
  index of ``<axis letter><sense sign>`` (e.g. ``"Z+"``) in the metadata's ``banks``;
  the metadata (``extra/anfis_planner.json``: format, banks, stop reason names,
  dtype, input ranges) is inside the archive.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

import numpy as np
import torch

from .safety import PlannerFault

__all__ = ["PlannerFileError", "LoadedPlanner", "AOTIProgram", "Step", "load_planner", "PT2_FORMAT", "STOP_NAMES"]

#: the ``planner.pt2`` metadata format this loader reads
PT2_FORMAT = "anfis-planner-pt2/2"
#: the planner's stop codes by value (``anfis_torch.planning.StopReason``; deploy does not import it)
STOP_NAMES = ("accepted", "max_angle", "ik_residual", "joint_limit", "friction", "degenerate", "collision", "palm",
              "fingertip_edge", "contact", "physics")
_METADATA = "extra/anfis_planner.json"
_AXES = "XYZ"


class PlannerFileError(PlannerFault):
    """The planner file is missing, not a planner file, or does not obey the contract."""


def _range_array(t: Any, name: str, source: str) -> np.ndarray:
    if isinstance(t, torch.Tensor):
        t = t.detach().to(torch.float64).cpu().numpy()
    a = np.array(t, dtype=np.float64) if t is not None else None
    if a is None or a.shape != (3, 3):
        got = "none" if a is None else a.shape
        raise PlannerFileError(f"expected {name} of shape (3, 3) on the planner {source}, got {got}")
    return a.copy()


class Step(NamedTuple):
    """One planner step: tips_next (F, 3), joints_next (F, J), normals_next (F, 3) or None, and
    ``reason``: ``""`` where the planner accepts the step, else the check that refused it."""

    tips: np.ndarray
    joints: np.ndarray
    normals: Optional[np.ndarray]
    reason: str


def _reason_name(code: int, names: Sequence[str], source: str) -> str:
    if code == 0:
        return ""
    if not 0 < code < len(names):
        raise PlannerFault(f"expected a stop code 0..{len(names) - 1} from the planner {source}, got {code}")
    return names[code]


class LoadedPlanner:
    """A loaded planner with the friendly numpy call used by the loop.

    Args:
        module: a TorchScript planner (``forward(x, axis, sense)``), or, with ``banks``
            given, an exported one (``forward(x, bank)``, three outputs).
        source: a name for error messages.
        banks: the PP bank order of an exported planner (``["X-", "X+", ...]``).
        input_lower, input_upper: (F, 3) ranges of an exported planner (a TorchScript
            module carries them as attributes).
        dtype: input dtype of an exported planner.

    ``input_lower``, ``input_upper``: (F, 3) numpy copies of the training ranges;
    ``kind``: ``"torchscript"``, ``"exported_program"`` or ``"aoti"``.
    """

    def __init__(self, module: Callable, source: str = "<module>", *, banks: Optional[Sequence[str]] = None,
                 input_lower: Any = None, input_upper: Any = None, dtype: Optional[torch.dtype] = None,
                 kind: Optional[str] = None, stop_names: Optional[Sequence[str]] = None) -> None:
        self.module = module
        self.stop_names = tuple(stop_names) if stop_names is not None else STOP_NAMES
        #: the file carries the planner's checks and normals (older TorchScript files do not)
        self.has_checks = banks is not None or hasattr(module, "plan")
        self.source = source
        self.banks = list(banks) if banks is not None else None
        self.kind = kind or ("torchscript" if banks is None else "exported_program")
        if self.banks is None:
            for name in ("input_lower", "input_upper"):
                if not hasattr(module, name):
                    raise PlannerFileError(f"expected attribute {name} (F=3, 3) on the planner {source}, got none")
            input_lower, input_upper = module.input_lower, module.input_upper
            ref = module.input_lower
            dtype = ref.dtype if isinstance(ref, torch.Tensor) and ref.is_floating_point() else torch.float32
        else:
            want = [f"{a}{s}" for a in _AXES for s in "-+"]
            if sorted(self.banks) != sorted(want):
                raise PlannerFileError(f"expected banks {want} in the planner {source}, got {self.banks}")
        self.input_lower = _range_array(input_lower, "input_lower", source)
        self.input_upper = _range_array(input_upper, "input_upper", source)
        if not np.all(self.input_upper >= self.input_lower):
            raise PlannerFileError(f"expected input_lower <= input_upper in {source}, got {self.input_lower} and {self.input_upper}")
        self.dtype = dtype or torch.float64
        self._keys = None if self.banks is None else {
            (a, s): torch.tensor(self.banks.index(f"{_AXES[a]}{'+' if s > 0 else '-'}"))
            for a in range(3) for s in (-1, 1)}

    def _input(self, tips: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(tips, dtype=np.float64)).to(self.dtype).unsqueeze(0)  # (1, F, 3)

    def _key(self, axis: int, sense: int) -> torch.Tensor:
        key = self._keys.get((int(axis), int(sense)))
        if key is None:
            raise PlannerFault(f"expected axis in (0, 1, 2) and sense in (-1, 1), got {axis} and {sense}")
        return key

    def plan(self, tips: np.ndarray, axis: int, sense: int) -> Step:
        """One planner step and its checks.  tips: (F, 3) -> :class:`Step` (float64 arrays)."""
        x = self._input(tips)
        with torch.inference_mode():
            if self._keys is not None:
                out = self.module(x, self._key(axis, sense))
                if not (isinstance(out, (tuple, list)) and len(out) == 6):
                    raise PlannerFault(f"expected the planner {self.source} to return 6 tensors, got "
                                       f"{type(out).__name__} of {len(out) if isinstance(out, (tuple, list)) else 1}")
                out = tuple(out[:4])
            elif self.has_checks:
                out = self.module.plan(x, int(axis), int(sense))
            else:
                p, q = self._pair(self.module(x, int(axis), int(sense)))
                return Step(p, q, None, "")
        if not (isinstance(out, tuple) and len(out) == 4 and all(isinstance(o, torch.Tensor) for o in out)):
            raise PlannerFault(f"expected the planner's plan to return 4 tensors, got {type(out).__name__}")
        p, q = self._pair(out[:2])
        n, code = out[2], out[3]
        if tuple(n.shape) != (1, 3, 3) or tuple(code.shape) != (1,):
            raise PlannerFault(f"expected normals (1, 3, 3) and a reason (1,), got {tuple(n.shape)} and {tuple(code.shape)}")
        return Step(p, q, n[0].to(torch.float64).numpy(), _reason_name(int(code[0]), self.stop_names, self.source))

    @staticmethod
    def _pair(out: Any) -> tuple[np.ndarray, np.ndarray]:
        if not (isinstance(out, tuple) and len(out) == 2 and all(isinstance(o, torch.Tensor) for o in out)):
            raise PlannerFault(f"expected the planner to return (Tensor[B,3,3], Tensor[B,3,4]), got {type(out).__name__}")
        p, q = out
        if tuple(p.shape) != (1, 3, 3) or tuple(q.shape) != (1, 3, 4):
            raise PlannerFault(f"expected planner outputs of shapes (1, 3, 3) and (1, 3, 4), got {tuple(p.shape)} and {tuple(q.shape)}")
        return p[0].to(torch.float64).numpy(), q[0].to(torch.float64).numpy()

    def __call__(self, tips: np.ndarray, axis: int, sense: int) -> tuple[np.ndarray, np.ndarray]:
        """One planner step without its checks.  tips: (F, 3) -> (tips_next (F, 3), joints_next (F, J)), float64."""
        step = self.plan(tips, axis, sense)
        return step.tips, step.joints

    def normals(self, tips: np.ndarray) -> Optional[np.ndarray]:
        """The held object's outward contact normals at ``tips`` (F, 3) -> (F, 3), or None
        when the file has none."""
        if not self.has_checks:
            return None
        x = self._input(tips)
        with torch.inference_mode():
            if self._keys is not None:
                n = self.module(x, self._keys[(0, 1)])[5]
            else:
                n = self.module.normals(x)
        if tuple(n.shape) != (1, 3, 3):
            raise PlannerFault(f"expected normals of shape (1, 3, 3), got {tuple(n.shape)}")
        return n[0].to(torch.float64).numpy()

    def warm_up(self, axis: int, calls: int = 4) -> None:
        """Run the first calls (TorchScript's profiling executor, allocator warm-up) now,
        not in the real-time loop."""
        x = (self.input_lower + self.input_upper) / 2.0  # (F, 3)
        for _ in range(calls):
            for sense in (1, -1):
                self(x, axis, sense)


def _pt2_metadata(path: Path) -> tuple[dict, bool]:
    """The planner metadata of a PT2 archive, and whether it holds AOTInductor code."""
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            meta_name = next((n for n in names if n.endswith(_METADATA)), None)
            if meta_name is None:
                raise PlannerFileError(f"expected {_METADATA} in the planner archive {path}, got none "
                                       "(not written by anfis-torch's export)")
            meta = json.loads(z.read(meta_name))
    except zipfile.BadZipFile as err:
        raise PlannerFileError(f"expected a torch.export archive (zip) in {path}, got {err}") from err
    if meta.get("format") != PT2_FORMAT:
        raise PlannerFileError(f"expected planner format {PT2_FORMAT!r} in {path}, got {meta.get('format')!r}")
    return meta, any("/data/aotinductor/" in n for n in names)


class AOTIProgram:
    """An AOTInductor planner package called with its flat tensor list.

    ``torch._inductor.aoti_load_package`` returns a module whose call flattens the arguments
    and rebuilds the outputs through pytrees, about 70 us of Python per call on a 2-core
    machine, half of the planner step.  The planner's signature is fixed (two tensors in,
    six out, :func:`anfis_torch.training.export.export_planner_pt2`), so the loop calls the
    package's runner with the list itself (``loader.run``); where a torch version has no such
    runner the package's own call is used.
    """

    def __init__(self, package: Callable) -> None:
        self.package = package
        self._run = getattr(getattr(package, "loader", None), "run", None)

    def __call__(self, fingertips: torch.Tensor, bank: torch.Tensor) -> Any:
        if self._run is None:
            return self.package(fingertips, bank)
        return tuple(self._run([fingertips, bank]))


def _load_pt2(path: Path) -> LoadedPlanner:
    meta, aoti = _pt2_metadata(path)
    try:
        if aoti:
            module = AOTIProgram(torch._inductor.aoti_load_package(str(path)))
        else:
            module = torch.export.load(str(path)).module()
    except Exception as err:  # torch raises several error types for a damaged archive
        raise PlannerFileError(f"expected a loadable torch.export planner in {path}, got {type(err).__name__}: {err}") from err
    dtype = getattr(torch, str(meta.get("dtype", "float64")), None)
    if not isinstance(dtype, torch.dtype):
        raise PlannerFileError(f"expected dtype float32 or float64 in {path}, got {meta.get('dtype')!r}")
    return LoadedPlanner(module, str(path), banks=meta.get("banks"), input_lower=meta.get("input_lower"),
                         input_upper=meta.get("input_upper"), dtype=dtype, kind="aoti" if aoti else "exported_program",
                         stop_names=meta.get("stop_reasons", STOP_NAMES))


def load_planner(path: str | Path) -> LoadedPlanner:
    """Load a planner file (CPU) and check its contract: ``.pt2`` through torch.export,
    anything else as TorchScript."""
    path = Path(path)
    if not path.is_file():
        raise PlannerFileError(f"expected a planner file at {path}, got no such file")
    if path.suffix == ".pt2":
        return _load_pt2(path)
    try:
        module = torch.jit.load(str(path), map_location="cpu")
    except Exception as err:  # torch raises RuntimeError / ValueError variants
        raise PlannerFileError(f"expected a TorchScript planner in {path}, got {type(err).__name__}: {err}") from err
    module.eval()
    return LoadedPlanner(module, str(path))
