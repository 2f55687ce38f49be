"""Writing a run's artefacts atomically: the TorchScript planner and the bank checkpoint."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Mapping

import torch

from ..io import atomic_write
from ..model import ANFIS
from ..planning import ANFISPlanner

__all__ = ["export_planner", "save_banks"]


def export_planner(planner: ANFISPlanner, path: Path) -> torch.jit.ScriptModule:
    """Script, freeze (parameters become constants: fewer ops per call) and save.

    The file loads with ``torch.jit.load`` alone; ``forward``, ``in_range``,
    ``input_lower`` and ``input_upper`` are kept.
    """
    scripted = torch.jit.script(planner.eval())
    frozen = torch.jit.freeze(scripted, preserved_attrs=["in_range", "input_lower", "input_upper"])
    atomic_write(path, lambda p: torch.jit.save(frozen, str(p)))
    return frozen


def save_banks(banks: Mapping[str, ANFIS], names: Mapping[str, Dict[str, list]], path: Path) -> None:
    """The bank checkpoint read by ``anfis-fis export`` (see :mod:`anfis_torch.fis.bank`)."""
    payload = {
        "banks": {name: {"config": {"n_systems": b.n_systems, "n_inputs": b.n_inputs, "n_mfs": b.n_mfs,
                                    "mf": b.mf_type, "order": b.order, "eps": b.eps},
                         "state_dict": {k: v.detach().cpu() for k, v in b.state_dict().items()}}
                  for name, b in banks.items()},
        "names": dict(names),
    }
    atomic_write(path, lambda p: torch.save(payload, str(p)))
