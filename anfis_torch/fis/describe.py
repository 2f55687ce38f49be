"""Readable dumps of systems and figures of their membership functions.

:func:`describe` prints a system as rules::

    R1: IF x is in1mf1 AND y is in2mf1 THEN q11 = 0.5·x - 1.25·y + 0.1

:func:`plot_mfs` draws the MFs of every input (optionally over a "before
training" version, dashed).  Both work on a bank system or on any parsed
``.fis`` (``describe_fis`` / ``plot_fis_mfs``), so the CLI can show files the
model could not load (don't-care and NOT antecedents, weights, OR rules).
Figures use matplotlib's Agg canvas directly (no pyplot, no global backend).
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Sequence, Union

import numpy as np

from ..io import atomic_write
from ..model import ANFIS
from .convert import to_fis
from .evaluate import MF_FUNCTIONS, mf_value
from .format import FisMF, FisSystem, PathLike

__all__ = ["describe", "describe_fis", "plot_mfs", "plot_fis_mfs", "MF_PARAM_NAMES"]

#: MATLAB parameter names per MF type.
MF_PARAM_NAMES = {"gbellmf": ("a", "b", "c"), "gaussmf": ("sigma", "c"), "trimf": ("a", "b", "c"),
                  "trapmf": ("a", "b", "c", "d"), "constant": ("r",)}


def _g(v: float, precision: int) -> str:
    return f"{v:.{precision}g}"


def _params(mf: FisMF, precision: int, n_inputs: int) -> str:
    if mf.type == "linear":
        names: Sequence[str] = [f"p{d + 1}" for d in range(n_inputs)] + ["r"]
    else:
        names = MF_PARAM_NAMES.get(mf.type, tuple(f"p{k + 1}" for k in range(len(mf.params))))
    return " ".join(f"{n}={_g(v, precision)}" for n, v in zip(names, mf.params))


def _linear(params: Sequence[float], inputs: Sequence[str], precision: int) -> str:
    """``p·x + q·y + r`` with signs folded in."""
    terms = [(c, f"·{n}") for c, n in zip(params[:-1], inputs)] + [(params[-1], "")]
    out = ""
    for k, (c, suffix) in enumerate(terms):
        mag = _g(abs(c), precision) + suffix
        neg = c < 0 or (c == 0 and np.signbit(c))
        if k == 0:
            out = ("-" if neg else "") + mag
        else:
            out += (" - " if neg else " + ") + mag
    return out


def describe_fis(fis: FisSystem, precision: int = 6) -> str:
    """Rules and MF parameters of any parsed ``.fis`` as text (``precision`` digits)."""
    in_names = [v.name for v in fis.inputs]
    lines: List[str] = [
        f"System {fis.name!r}: {fis.type}, {len(fis.inputs)} inputs, {len(fis.outputs)} output(s), "
        f"{len(fis.rules)} rules; AND {fis.and_method}, OR {fis.or_method}, defuzz {fis.defuzz_method}"]
    for d, var in enumerate(fis.inputs, start=1):
        lines.append(f"Input {d} {var.name!r}: range [{_g(var.range[0], precision)}, "
                     f"{_g(var.range[1], precision)}], {len(var.mfs)} MFs")
        for mf in var.mfs:
            lines.append(f"  {mf.name}: {mf.type} {_params(mf, precision, len(fis.inputs))}")
    for o, var in enumerate(fis.outputs, start=1):
        kinds = sorted({mf.type for mf in var.mfs})
        lines.append(f"Output {o} {var.name!r}: range [{_g(var.range[0], precision)}, "
                     f"{_g(var.range[1], precision)}], {len(var.mfs)} MFs ({', '.join(kinds)})")
    lines.append("Rules:")
    for k, rule in enumerate(fis.rules, start=1):
        conj = " AND " if rule.connection == 1 else " OR "
        parts = []
        for name, var, i in zip(in_names, fis.inputs, rule.antecedent):
            if i > 0:
                parts.append(f"{name} is {var.mfs[i - 1].name}")
            elif i < 0:
                parts.append(f"{name} is not {var.mfs[-i - 1].name}")
        cond = conj.join(parts) if parts else "always"
        thens = []
        for var, c in zip(fis.outputs, rule.consequent):
            if c == 0:
                continue
            mf = var.mfs[abs(c) - 1]
            if mf.type == "linear":
                thens.append(f"{var.name} = {_linear(mf.params, in_names, precision)}")
            elif mf.type == "constant":
                thens.append(f"{var.name} = {_g(mf.params[0], precision)}")
            else:
                thens.append(f"{var.name} is {'not ' if c < 0 else ''}{mf.name}")
        weight = "" if rule.weight == 1 else f"  (weight {_g(rule.weight, precision)})"
        lines.append(f"  R{k}: IF {cond} THEN {', '.join(thens) or 'nothing'}{weight}")
    return "\n".join(lines) + "\n"


def describe(model: ANFIS, system: int = 0, input_names: Optional[Sequence[str]] = None,
             output_name: str = "output", precision: int = 6) -> str:
    """Readable dump of system ``system`` of a bank: MF parameters ``(D, M, K)`` and ``R`` rules.

    Each rule reads ``IF x is in1mf2 AND ... THEN q11 = p·x + q·y + t·z + r``.
    """
    return describe_fis(to_fis(model, system, name=output_name, input_names=input_names,
                               output_name=output_name), precision)


def plot_fis_mfs(fis: FisSystem, path: Optional[PathLike] = None, before: Optional[FisSystem] = None,
                 points: int = 401, title: Optional[str] = None):
    """Figure of the input MFs of ``fis`` (one panel per input), ``before`` dashed.

    Returns the matplotlib ``Figure``; writes it to ``path`` (atomically, format
    from the suffix) if given.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if before is not None and [len(v.mfs) for v in before.inputs] != [len(v.mfs) for v in fis.inputs]:
        raise ValueError("expected 'before' with the same inputs and MF counts as the system, got "
                         f"{[len(v.mfs) for v in before.inputs]} vs {[len(v.mfs) for v in fis.inputs]}")
    n = max(len(fis.inputs), 1)
    fig = Figure(figsize=(6.4, 2.2 * n), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    for d, var in enumerate(fis.inputs):
        ax = axes[d]
        lo, hi = var.range
        pad = 0.05 * (hi - lo) if hi > lo else 1.0
        x = np.linspace(lo - pad, hi + pad, points)
        for m, mf in enumerate(var.mfs):
            colour = f"C{m % 10}"
            if mf.type in MF_FUNCTIONS:
                ax.plot(x, mf_value(mf, x, fis.source), color=colour, label=mf.name)
                if before is not None:
                    ax.plot(x, mf_value(before.inputs[d].mfs[m], x, before.source), color=colour,
                            linestyle="--", linewidth=1.0, alpha=0.7)
        ax.axvspan(lo, hi, color="0.92", zorder=0)
        ax.set_ylim(-0.02, 1.05)
        ax.set_xlim(x[0], x[-1])
        ax.set_ylabel("grade")
        ax.set_xlabel(var.name)
        ax.legend(loc="upper right", fontsize="small", ncol=min(len(var.mfs), 4) or 1)
    head = title if title is not None else f"{fis.name}: input MFs" + (
        " (dashed: before training)" if before is not None else "")
    fig.suptitle(head)
    if path is not None:
        fmt = Path(path).suffix.lstrip(".") or "png"
        atomic_write(path, lambda tmp: fig.savefig(tmp, format=fmt))
    return fig


def plot_mfs(model: ANFIS, system: int = 0, before: Optional[Union[ANFIS, FisSystem]] = None,
             path: Optional[PathLike] = None, input_names: Optional[Sequence[str]] = None,
             points: int = 401):
    """Figure of the MFs of each input of system ``system`` (premises ``(D, M, K)``).

    ``before``: the same bank before training (its system ``system`` is drawn
    dashed) or a :class:`FisSystem`.  Returns the ``Figure``; saves it to ``path``.
    """
    fis = to_fis(model, system, name=f"system {system}", input_names=input_names)
    ref = None
    if isinstance(before, ANFIS):
        ref = to_fis(before, system, input_names=input_names)
    elif before is not None:
        ref = before
    return plot_fis_mfs(fis, path, before=ref, points=points)
