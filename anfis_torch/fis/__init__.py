"""MATLAB ``.fis`` interoperability and readable models.

Read and write MATLAB Fuzzy Logic Toolbox ``.fis`` files for Sugeno systems
(``gbellmf``/``gaussmf``/``trimf``/``trapmf`` inputs, ``linear``/``constant``
outputs, grid rules, ``prod``/``wtaver``), evaluate them with MATLAB
``evalfis`` semantics (:func:`evalfis`, numpy, independent of the torch model),
dump them as readable rules and plot their membership functions.

Shapes: a bank has ``S`` systems of ``D`` inputs with ``M`` MFs each,
``R = M**D`` rules and ``P`` consequent parameters per rule; one ``.fis`` holds
one system.

Quick use::

    from anfis_torch.fis import write_fis, read_fis, write_bank, read_bank, evalfis, describe
    write_fis(model, "f1_x.fis", system=0, input_names=["x", "y", "z"], output_name="f1_x")
    one = read_fis("f1_x.fis")                 # ANFIS with S = 1, float64
    bank = read_bank("export/pp")              # S systems from a folder (index.json order)
    y = evalfis("f1_x.fis", x)                 # x (B, D) -> (B, 1), MATLAB semantics
    print(describe(model, 0, ["x", "y", "z"], "f1_x"))

Checkpoint format for ``anfis-fis export``: see :mod:`anfis_torch.fis.bank`.
"""

from .bank import (INDEX_FILE, bank_files, export_banks, find_checkpoint, load_banks_checkpoint,
                   read_bank, write_bank)
from .convert import MATLAB_TO_MF, from_fis, output_bound, read_fis, to_fis, write_fis
from .describe import describe, describe_fis, plot_fis_mfs, plot_mfs
from .evaluate import FisRangeWarning, evalfis, mf_value
from .format import (FisError, FisFormatError, FisMF, FisRule, FisSystem, FisUnsupportedError,
                     FisVariable, format_fis, format_number, format_range, load_fis, parse_fis,
                     save_fis)

__all__ = [
    "FisError", "FisFormatError", "FisUnsupportedError", "FisRangeWarning",
    "FisMF", "FisVariable", "FisRule", "FisSystem",
    "parse_fis", "load_fis", "format_fis", "save_fis", "format_number", "format_range",
    "MATLAB_TO_MF", "to_fis", "from_fis", "read_fis", "write_fis", "output_bound",
    "INDEX_FILE", "write_bank", "read_bank", "bank_files", "export_banks",
    "load_banks_checkpoint", "find_checkpoint",
    "evalfis", "mf_value",
    "describe", "describe_fis", "plot_mfs", "plot_fis_mfs",
]
