"""Training pipeline: Lightning driver, data module, evaluation, report, export."""

from .datamodule import BANK_NAMES, RotationDataModule, bank_arrays, bank_name, cached_dataset
from .evaluation import closed_loop, one_step_errors
from .export import export_planner, save_banks
from .module import HybridANFISModule
from .pipeline import LoadedRun, build_planner, load_run, run

__all__ = [
    "BANK_NAMES", "RotationDataModule", "HybridANFISModule", "bank_arrays", "bank_name", "cached_dataset",
    "closed_loop", "one_step_errors", "export_planner", "save_banks",
    "build_planner", "load_run", "LoadedRun", "run",
]
