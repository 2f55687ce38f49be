"""A numpy reference of MATLAB ``evalfis`` for Sugeno systems, independent of the torch model.

Semantics (MATLAB Fuzzy Logic Toolbox, legacy C engine and current docs):

- MF grades by MATLAB's formulas (``gbellmf``, ``gaussmf``, ``trimf``, ``trapmf``);
- rule strength = AND (``prod`` or ``min``) or OR (``max`` or ``probor``) over the
  rule's antecedents; index 0 = input not used (identity of the operator),
  negative index = NOT (``1 - mu``); times the rule weight;
- rule output = ``linear`` ``p . x + r`` or ``constant`` ``r``; a consequent index
  0 leaves the rule out of that output;
- ``wtaver``: ``sum w f / sum w``; ``wtsum``: ``sum w f``; where no rule fires
  (``sum w = 0``) the output is the midpoint of the output ``Range``;
- inputs outside ``Range`` are not clipped (MATLAB warns, and so do we unless
  ``out_of_range="ignore"``).
"""

from __future__ import annotations

import warnings
from typing import Callable, Dict, Union

import numpy as np

from .format import FisMF, FisSystem, FisUnsupportedError, PathLike, load_fis

__all__ = ["mf_value", "evalfis", "FisRangeWarning", "MF_FUNCTIONS"]


class FisRangeWarning(UserWarning):
    """An input value lies outside its variable's ``Range``."""


def _gbellmf(x: np.ndarray, p) -> np.ndarray:
    a, b, c = p
    t = ((x - c) / a) ** 2
    return 1.0 / (1.0 + t ** b)


def _gaussmf(x: np.ndarray, p) -> np.ndarray:
    sigma, c = p
    return np.exp(-((x - c) ** 2) / (2.0 * sigma ** 2))


def _trimf(x: np.ndarray, p) -> np.ndarray:
    a, b, c = p
    y = np.zeros_like(x)
    if a != b:
        m = (a < x) & (x < b)
        y[m] = (x[m] - a) / (b - a)
    if b != c:
        m = (b < x) & (x < c)
        y[m] = (c - x[m]) / (c - b)
    y[x == b] = 1.0
    return y


def _trapmf(x: np.ndarray, p) -> np.ndarray:
    a, b, c, d = p
    y1 = np.zeros_like(x)
    y1[x >= b] = 1.0
    y1[x < a] = 0.0
    if a != b:
        m = (a <= x) & (x < b)
        y1[m] = (x[m] - a) / (b - a)
    y2 = np.zeros_like(x)
    y2[x <= c] = 1.0
    y2[x > d] = 0.0
    if c != d:
        m = (c < x) & (x <= d)
        y2[m] = (d - x[m]) / (d - c)
    return np.minimum(y1, y2)


MF_FUNCTIONS: Dict[str, Callable[[np.ndarray, tuple], np.ndarray]] = {
    "gbellmf": _gbellmf, "gaussmf": _gaussmf, "trimf": _trimf, "trapmf": _trapmf,
}


def mf_value(mf: FisMF, x: np.ndarray, source: Union[str, None] = None) -> np.ndarray:
    """Grade of ``mf`` at ``x (B,)`` by MATLAB's formula -> ``(B,)``.

    Raises :class:`FisUnsupportedError` for other types, and for the parameter
    conditions MATLAB rejects (``a = 0`` of gbellmf, ``sigma = 0``, unordered trimf).
    """
    fn = MF_FUNCTIONS.get(mf.type)
    if fn is None:
        raise FisUnsupportedError(f"expected an MF of type {', '.join(sorted(MF_FUNCTIONS))}, got "
                                  f"{mf.type!r}", mf.line, source)
    p = mf.params
    if mf.type in ("gbellmf", "gaussmf") and p[0] == 0:
        raise FisUnsupportedError(f"illegal parameter of {mf.type} {mf.name!r}: width 0", mf.line, source)
    if mf.type == "trimf" and not p[0] <= p[1] <= p[2]:
        raise FisUnsupportedError(f"illegal parameters of trimf {mf.name!r}: expected a <= b <= c, "
                                  f"got {list(p)}", mf.line, source)
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        return fn(np.asarray(x, dtype=np.float64), p)


_AND = {"prod": np.prod, "min": np.min}
_OR = {"max": np.max, "probor": None}


def _probor(values: np.ndarray) -> np.ndarray:
    """``a + b - a b`` folded over axis 0: ``(K, B) -> (B,)``."""
    out = np.zeros(values.shape[1:])
    for v in values:
        out = out + v - out * v
    return out


def evalfis(fis: Union[FisSystem, PathLike], x, *, out_of_range: str = "warn") -> np.ndarray:
    """Evaluate a Sugeno ``.fis`` system like MATLAB ``evalfis(fis, x)``.

    Args:
        fis: a parsed :class:`FisSystem` or a path to a ``.fis`` file.
        x: ``(B, D)`` inputs (or ``(D,)`` for one row), array-like.
        out_of_range: ``"warn"`` (default, like MATLAB), ``"ignore"`` or ``"error"``
            for inputs outside their ``Range`` (never clipped).

    Returns:
        ``(B, O)`` float64 outputs (``O`` = NumOutputs).
    """
    if not isinstance(fis, FisSystem):
        fis = load_fis(fis)
    src = fis.source
    if fis.type.lower() != "sugeno":
        raise FisUnsupportedError(f"expected Type='sugeno', got {fis.type!r}", fis.key_lines.get("Type"), src)
    if fis.and_method not in _AND:
        raise FisUnsupportedError(f"expected AndMethod 'prod' or 'min', got {fis.and_method!r}",
                                  fis.key_lines.get("AndMethod"), src)
    if fis.or_method not in _OR and any(r.connection == 2 for r in fis.rules):
        raise FisUnsupportedError(f"expected OrMethod 'max' or 'probor' (the file has OR rules), "
                                  f"got {fis.or_method!r}",
                                  fis.key_lines.get("OrMethod"), src)
    if fis.defuzz_method not in ("wtaver", "wtsum"):
        raise FisUnsupportedError(f"expected DefuzzMethod 'wtaver' or 'wtsum', got "
                                  f"{fis.defuzz_method!r}", fis.key_lines.get("DefuzzMethod"), src)
    if out_of_range not in ("warn", "ignore", "error"):
        raise ValueError(f"expected out_of_range 'warn', 'ignore' or 'error', got {out_of_range!r}")
    D = len(fis.inputs)
    xa = np.asarray(x, dtype=np.float64)
    if xa.ndim == 1 and xa.shape[0] == D:
        xa = xa[None, :]  # (1, D)
    if xa.ndim != 2 or xa.shape[1] != D:
        raise ValueError(f"expected x of shape (B, {D}), got {tuple(xa.shape)}")
    if not np.isfinite(xa).all():
        raise ValueError("expected finite inputs, got NaN or inf")
    for d, var in enumerate(fis.inputs):
        outside = (xa[:, d] < var.range[0]) | (xa[:, d] > var.range[1])
        if outside.any() and out_of_range != "ignore":
            msg = (f"input {d + 1} ({var.name!r}) expects values in [{var.range[0]!r}, "
                   f"{var.range[1]!r}], got {float(xa[outside, d][0])!r}")
            if out_of_range == "error":
                raise ValueError(msg)
            warnings.warn(msg, FisRangeWarning, stacklevel=2)
    for o, var in enumerate(fis.outputs):
        for mf in var.mfs:
            if mf.type not in ("linear", "constant"):
                raise FisUnsupportedError(f"expected Sugeno output MFs 'linear' or 'constant', got "
                                          f"{mf.type!r}", mf.line, src)
    B = xa.shape[0]
    # grades[d][m]: (B,), computed once per MF
    grades = [[mf_value(mf, xa[:, d], src) for mf in var.mfs] for d, var in enumerate(fis.inputs)]
    num = np.zeros((B, len(fis.outputs)))
    den = np.zeros((B, len(fis.outputs)))
    for rule in fis.rules:
        used = []
        for d, i in enumerate(rule.antecedent):
            if i > 0:
                used.append(grades[d][i - 1])
            elif i < 0:
                used.append(1.0 - grades[d][-i - 1])
        if rule.connection == 1:
            w = _AND[fis.and_method](np.stack(used), axis=0) if used else np.ones(B)
        elif fis.or_method == "max":
            w = np.max(np.stack(used), axis=0) if used else np.zeros(B)
        else:
            w = _probor(np.stack(used)) if used else np.zeros(B)
        w = w * rule.weight  # (B,)
        for o, c in enumerate(rule.consequent):
            if c == 0:
                continue
            if c < 0:
                raise FisUnsupportedError("expected no NOT (negative) consequent in a Sugeno rule",
                                          rule.line, src)
            mf = fis.outputs[o].mfs[c - 1]
            if mf.type == "linear":
                f = xa @ np.asarray(mf.params[:-1]) + mf.params[-1]  # (B,)
            else:
                f = np.full(B, mf.params[0])
            num[:, o] += w * f
            den[:, o] += w
    mid = np.array([(v.range[0] + v.range[1]) / 2.0 for v in fis.outputs])  # (O,)
    if fis.defuzz_method == "wtsum":
        return np.where(den == 0, mid, num)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den == 0, mid, num / np.where(den == 0, 1.0, den))
