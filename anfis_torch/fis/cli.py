"""``anfis-fis``: export trained banks to MATLAB ``.fis``, show and evaluate ``.fis`` files.

Usage::

    anfis-fis export RUN_DIR_OR_CHECKPOINT OUT_DIR [--digits 17]
    anfis-fis show FILE.fis [--plot out.png] [--precision 6]
    anfis-fis eval FILE.fis INPUTS.csv [--out y.csv] [--strict-range]

(also ``python -m anfis_torch.fis ...``).  ``INPUTS.csv`` has ``D`` numeric
columns; an optional header row either names the inputs (columns are then
matched to the file's input names) or is skipped if it is not numeric.
Errors print one line ``anfis-fis: error: ...`` and exit with status 2.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
import warnings
from pathlib import Path
from typing import Optional, Sequence, TextIO

import numpy as np

from .bank import export_banks, load_banks_checkpoint
from .describe import describe_fis, plot_fis_mfs
from .evaluate import FisRangeWarning, evalfis
from ..io import write_text
from .format import FisError, FisSystem, format_number, load_fis

__all__ = ["main", "build_parser", "read_inputs_csv"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``anfis-fis``."""
    p = argparse.ArgumentParser(prog="anfis-fis", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("export", help="export a trained run's banks to .fis folders")
    e.add_argument("run", help="run directory (holding banks.pt or checkpoints/banks.pt) or checkpoint")
    e.add_argument("out_dir", help="output folder; one sub-folder per bank")
    e.add_argument("--digits", type=int, default=17, help="significant digits (default 17: exact)")
    s = sub.add_parser("show", help="print the rules of a .fis (and plot its MFs)")
    s.add_argument("fis", help="a .fis file")
    s.add_argument("--plot", metavar="OUT.png", help="write a figure of the input MFs")
    s.add_argument("--precision", type=int, default=6, help="digits in the dump (default 6)")
    v = sub.add_parser("eval", help="evaluate a .fis on a CSV of inputs (MATLAB evalfis)")
    v.add_argument("fis", help="a .fis file")
    v.add_argument("inputs", help="CSV with one column per input")
    v.add_argument("--out", metavar="Y.csv", help="write outputs here instead of stdout")
    v.add_argument("--strict-range", action="store_true",
                   help="fail on inputs outside the input ranges (default: warn)")
    return p


def _is_number(cell: str) -> bool:
    try:
        float(cell)
        return True
    except ValueError:
        return False


def read_inputs_csv(path: str, fis: FisSystem) -> np.ndarray:
    """Rows of ``path`` as ``x (B, D)`` for ``fis``; header handling as in the module docstring."""
    names = [v.name for v in fis.inputs]
    D = len(names)
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [(k, [c.strip() for c in row]) for k, row in enumerate(csv.reader(fh), start=1)
                if any(c.strip() for c in row)]
    order = list(range(D))
    if rows and not all(_is_number(c) for c in rows[0][1]):
        header = rows.pop(0)[1]
        if sorted(header) == sorted(names) and len(set(header)) == D:
            order = [header.index(n) for n in names]
    data = np.empty((len(rows), D))
    for b, (line, row) in enumerate(rows):
        if len(row) != D:
            raise FisError(f"{path}, line {line}: expected {D} columns ({', '.join(names)}), "
                           f"got {len(row)}")
        for d in range(D):
            cell = row[order[d]]
            try:
                data[b, d] = float(cell)
            except ValueError:
                raise FisError(f"{path}, line {line}: expected a number, got {cell!r}") from None
    return data


def _export(args: argparse.Namespace, out: TextIO) -> int:
    banks, names = load_banks_checkpoint(args.run)
    written = export_banks(banks, args.out_dir, names, digits=args.digits)
    for bank, paths in written.items():
        print(f"{bank}: {len(paths)} systems -> {Path(args.out_dir) / bank}", file=out)
        for p in paths:
            print(f"  {p}", file=out)
    return 0


def _show(args: argparse.Namespace, out: TextIO) -> int:
    fis = load_fis(args.fis)
    out.write(describe_fis(fis, args.precision))
    if args.plot:
        plot_fis_mfs(fis, args.plot)
        print(f"MF figure written to {args.plot}", file=out)
    return 0


def _eval(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    fis = load_fis(args.fis)
    x = read_inputs_csv(args.inputs, fis)  # (B, D)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FisRangeWarning)
        y = evalfis(fis, x, out_of_range="error" if args.strict_range else "warn")  # (B, O)
    for w in caught[:5]:
        print(f"anfis-fis: warning: {w.message}", file=err)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([v.name for v in fis.outputs])
    for row in y:
        writer.writerow([format_number(v) for v in row])
    if args.out:
        write_text(args.out, buf.getvalue())
        print(f"{len(y)} rows written to {args.out}", file=out)
    else:
        out.write(buf.getvalue())
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``anfis-fis``; returns the exit status (0 ok, 2 error)."""
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    out, err = sys.stdout, sys.stderr
    try:
        if args.command == "export":
            return _export(args, out)
        if args.command == "show":
            return _show(args, out)
        return _eval(args, out, err)
    except (FisError, OSError, ValueError) as exc:
        print(f"anfis-fis: error: {exc}", file=err)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

