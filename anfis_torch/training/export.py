"""Writing a run's artefacts atomically: the planner files and the bank checkpoint.

Two planner files, the same planner:

* ``planner.pt`` (:func:`export_planner`): TorchScript, ``forward(fingertips,
  axis: int, sense: int)`` and ``in_range``; deprecated by torch 2.13, kept for
  the loaders that exist;
* ``planner.pt2`` (:func:`export_planner_pt2`): ``torch.export``.  An exported
  program takes tensors only, so its form is :class:`PlannerProgram`::

      forward(fingertips: Tensor[B, F, 3], bank: Tensor[] int64)
          -> (fingertips_next: Tensor[B, F, 3], joints_next: Tensor[B, F, J],
              in_range: Tensor[B] bool)

  with ``bank = 2 * axis + (sense > 0)``, the order of ``banks`` in the file's
  metadata (``X-, X+, Y-, Y+, Z-, Z+``), and ``in_range`` as the third output.
  The metadata (``extra/anfis_planner.json`` in the archive: format, banks,
  dtype, ``input_lower`` / ``input_upper``) travels inside the file.  By default
  the file is the exported program (``torch.export.save``, a few seconds to
  write, loaded with ``torch.export.load``); with ``aoti=True`` it is an
  AOTInductor package instead (compiled C++, the fastest step: about 6x TorchScript's,
  about 40 s to compile on a 2-core machine), loaded with
  ``torch._inductor.aoti_load_package``.  ``deploy.planner_file.load_planner``
  reads both.
"""

from __future__ import annotations

import io
import json
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Dict, Mapping, Tuple

import torch
from torch import Tensor, nn

from ..io import atomic_write
from ..model import ANFIS
from ..planning import PP_KEYS, ANFISPlanner, StopReason

__all__ = ["PlannerExportError", "check_planner", "export_planner", "PlannerProgram", "PLANNER_FORMAT",
           "export_planner_pt2", "save_banks"]

#: the ``format`` field of a ``planner.pt2``'s metadata (bump when the program's signature changes)
PLANNER_FORMAT = "anfis-planner-pt2/2"
METADATA_NAME = "anfis_planner.json"
#: names of the planner's stop codes, by code (the ``reason`` output; 0 = feasible)
STOP_NAMES = [r.label for r in sorted(StopReason)]


class PlannerExportError(ValueError):
    """The trained planner is not fit to be written: NaN/inf parameters or outputs."""


@torch.no_grad()
def check_planner(planner: ANFISPlanner, probes: Mapping[tuple, Tensor]) -> None:
    """Raise :class:`PlannerExportError` unless every parameter and every output on ``probes`` is finite.

    probes: ``{(axis, sense): fingertips (B, F, 3)}``, e.g. the training inputs of each PP bank.
    The planner's inference forms are rebuilt from its banks first
    (:meth:`~anfis_torch.planning.ANFISPlanner.rebuild_inference_`).
    """
    planner.rebuild_inference_()
    for name, t in planner.state_dict().items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise PlannerExportError(f"refusing to write the planner: expected finite parameters, got "
                                     f"{int((~torch.isfinite(t)).sum())} NaN/inf values in {name}")
    for (axis, sense), tips in probes.items():
        if not len(tips):
            continue
        nxt, q = planner(tips.to(planner.input_lower.dtype), axis, sense)
        bad = ~(torch.isfinite(nxt).flatten(1).all(1) & torch.isfinite(q).flatten(1).all(1))  # (B,)
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise PlannerExportError(
                f"refusing to write the planner: expected finite outputs, got NaN/inf for {int(bad.sum())} of "
                f"{len(tips)} inputs of axis {'XYZ'[axis]} sense {sense:+d} (first: fingertips "
                f"{tips[i].tolist()} -> joints {q[i].tolist()})")


def export_planner(planner: ANFISPlanner, path: Path, probes: Mapping[tuple, Tensor] | None = None
                   ) -> torch.jit.ScriptModule:
    """Script, freeze (parameters become constants: fewer ops per call) and save.

    The file loads with ``torch.jit.load`` alone; ``forward``, ``plan``, ``normals``,
    ``in_range``, ``input_lower`` and ``input_upper`` are kept.  With ``probes`` (see
    :func:`check_planner`) nothing is written for a planner that gives NaN.
    """
    if probes is not None:
        check_planner(planner, probes)
    else:
        planner.rebuild_inference_()
    scripted = torch.jit.script(planner.eval())
    frozen = torch.jit.freeze(scripted, preserved_attrs=["plan", "normals", "in_range", "input_lower", "input_upper"])
    atomic_write(path, lambda p: torch.jit.save(frozen, str(p)))
    return frozen


class PlannerProgram(nn.Module):
    """The export form of an :class:`ANFISPlanner`: one step, its checks and the range check as tensors.

    ``forward(fingertips (B, F, 3), bank () int64) -> (fingertips_next (B, F, 3),
    joints_next (B, F, J), normals_next (B, F, 3), reason (B,) int64, in_range (B,) bool,
    normals (B, F, 3))``: :meth:`ANFISPlanner.plan` with the bank as a tensor (``bank`` as in
    :func:`anfis_torch.planning.pp_key`), then the range check and the contact normals of the
    input (the deploy loop's squeeze before the first step).
    """

    def __init__(self, planner: ANFISPlanner) -> None:
        super().__init__()
        self.planner = planner

    def forward(self, fingertips: Tensor, bank: Tensor) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        nxt, joints, normal, reason, normal_in = self.planner.plan_bank(fingertips, bank)
        return nxt, joints, normal, reason, self.planner.in_range(fingertips), normal_in


def export_planner_pt2(planner: ANFISPlanner, path: Path, aoti: bool = False) -> torch.export.ExportedProgram:
    """``torch.export`` the planner (dynamic batch) and write ``path`` atomically.

    ``aoti=False``: the exported program (``torch.export.save``); ``True``: an AOTInductor
    package of it.  Returns the exported program.
    """
    planner = planner.eval()
    planner.rebuild_inference_()
    lo, hi = planner.input_lower, planner.input_upper
    example = (lo + (hi - lo) * torch.linspace(0.25, 0.75, 2, dtype=lo.dtype).view(2, 1, 1),  # (2, F, 3)
               torch.tensor(0))
    batch = torch.export.Dim("batch", min=1, max=1 << 20)
    with torch.no_grad():
        program = torch.export.export(PlannerProgram(planner), example, dynamic_shapes=({0: batch}, None))
    meta = json.dumps({
        "format": PLANNER_FORMAT,
        "kind": "aoti" if aoti else "exported_program",
        "signature": "forward(fingertips[B,3,3], bank[] int64) -> (fingertips_next[B,3,3], "
                     "joints_next[B,3,4], normals_next[B,3,3], reason[B] int64, in_range[B] bool, "
                     "normals[B,3,3]); bank = banks.index(axis letter + sense sign); reason 0: feasible, "
                     "else stop_reasons[reason]",
        "stop_reasons": STOP_NAMES,
        "banks": list(PP_KEYS),
        "dtype": str(lo.dtype).replace("torch.", ""),
        "input_lower": lo.tolist(),
        "input_upper": hi.tolist(),
    }, indent=1)

    def write(tmp: Path) -> None:
        if not aoti:  # through a buffer: torch wants archive names ending in .pt2, tmp's ends in .tmp
            buf = io.BytesIO()
            torch.export.save(program, buf, extra_files={METADATA_NAME: meta})
            tmp.write_bytes(buf.getvalue())
            return
        with tempfile.TemporaryDirectory() as work:  # the packager wants a name ending in .pt2
            package = Path(work) / "planner.pt2"
            torch._inductor.aoti_compile_and_package(program, package_path=str(package))
            with zipfile.ZipFile(package, "a") as z:
                root = z.namelist()[0].split("/", 1)[0]  # the archive's root folder
                z.writestr(f"{root}/extra/{METADATA_NAME}", meta)
            shutil.copyfile(package, tmp)

    atomic_write(Path(path), write)
    return program


def save_banks(banks: Mapping[str, ANFIS], names: Mapping[str, Dict[str, list]], path: Path) -> None:
    """The bank checkpoint read by ``anfis-fis export`` (see :mod:`anfis_torch.fis.bank`)."""
    payload = {
        "banks": {name: {"config": b.config(),
                         "state_dict": {k: v.detach().cpu() for k, v in b.state_dict().items()}}
                  for name, b in banks.items()},
        "names": dict(names),
    }
    atomic_write(path, lambda p: torch.save(payload, str(p)))
