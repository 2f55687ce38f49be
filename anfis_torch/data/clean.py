"""Box-whisker outlier filter with linear interpolation inside each run (the paper's data preparation).

Every variable (each coordinate of P_k and P_k+1 and each joint of Q_k and Q_k+1
of every finger: 42 columns) is tested with the IQR rule: a value is an outlier
when it lies outside ``[Q1 - k IQR, Q3 + k IQR]`` (k = 1.5, the whiskers of a
box plot). The quartiles come from the whole data set (``scope="dataset"``, as
in the paper's box plot) or from each run alone (``scope="run"``). Outliers are
replaced by linear interpolation of the neighbouring non-outlier values of the
same run (sequence and sense) along the step index; at the ends of a run the
nearest non-outlier value is held. A run with no non-outlier value for a
variable keeps its values, and the report counts them as not replaced.

Shapes: N samples, F fingers, J joints.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..hand import FINGERS
from .dataset import Dataset

__all__ = ["CLEANING", "DEFAULT_CLEANING", "OutlierReport", "apply_cleaning", "clean_outliers", "variable_names"]

#: What a data set can be cleaned with: nothing, or box-whisker outlier replacement with
#: quartiles per run or over the whole data set.
CLEANING: tuple[str, ...] = ("none", "run", "dataset")
#: The one default everywhere (data module, cache, command line): our simulated samples
#: have no glitches; the IQR rule flags genuine extreme postures (the thumb's, mostly), and
#: replacing them breaks ``FK(q_k) = p_k`` in those rows, so the closed loop drifts.
DEFAULT_CLEANING: str = "none"

_FIELDS = (("p_k", "xyz"), ("p_next", "xyz"), ("q_k", ("q1", "q2", "q3", "q4")), ("q_next", ("q1", "q2", "q3", "q4")))


def variable_names() -> list[str]:
    """Names of the 42 variables, e.g. ``p_k.f1.x`` or ``q_next.f2.q3``, in column order."""
    return [f"{name}.{f}.{c}" for name, comps in _FIELDS for f in FINGERS for c in comps]


def _columns(ds: Dataset) -> np.ndarray:
    n = len(ds)
    return np.concatenate([getattr(ds, name).reshape(n, -1) for name, _ in _FIELDS], 1)  # (N, 42)


@dataclass(frozen=True)
class OutlierReport:
    """What :func:`clean_outliers` found and replaced.

    Attributes:
        k: whisker factor; scope: ``dataset`` or ``run``.
        replaced: variable name -> number of values replaced.
        not_replaced: variable name -> outliers left (their run had no non-outlier value).
        fences: variable name -> (low, high) for scope ``dataset`` (empty for ``run``).
        rows_changed: number of samples with at least one replaced value.
        per_object: object name -> values replaced.
    """

    k: float
    scope: str
    replaced: dict[str, int]
    not_replaced: dict[str, int]
    fences: dict[str, tuple[float, float]] = field(default_factory=dict)
    rows_changed: int = 0
    per_object: dict[str, int] = field(default_factory=dict)

    @property
    def total(self) -> int:
        return int(sum(self.replaced.values()))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["total"] = self.total
        return d

    def summary(self) -> str:
        nz = {k: v for k, v in self.replaced.items() if v}
        return (
            f"outliers (IQR k={self.k}, scope={self.scope}): {self.total} values replaced in "
            f"{self.rows_changed} samples; per object {self.per_object}; "
            f"per variable {nz if nz else 'none'}; left {sum(self.not_replaced.values())}"
        )


def _fences(x: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """x: (N, V) -> low (V,), high (V,)."""
    q1, q3 = np.percentile(x, [25.0, 75.0], axis=0)
    iqr = q3 - q1
    return q1 - k * iqr, q3 + k * iqr


def clean_outliers(ds: Dataset, scope: str, k: float = 1.5) -> tuple[Dataset, OutlierReport]:
    """Replace box-whisker outliers by linear interpolation within their run.

    Args:
        ds: the data set (left unchanged).
        k: whisker factor of the IQR rule.
        scope: ``"dataset"`` (quartiles over all samples) or ``"run"`` (quartiles per run).

    Returns:
        (cleaned copy, report). The copy's metadata gets ``cleaning`` = the report.
    """
    if scope not in ("dataset", "run"):
        raise ValueError(f"expected scope 'dataset' or 'run', got {scope!r}")
    if not k > 0:
        raise ValueError(f"expected k > 0, got {k}")
    names = variable_names()
    x = _columns(ds)  # (N, V)
    out = x.copy()
    outlier = np.zeros_like(x, dtype=bool)
    fences: dict[str, tuple[float, float]] = {}
    if scope == "dataset" and len(ds):
        lo, hi = _fences(x, k)
        outlier = (x < lo) | (x > hi)
        fences = {n: (float(a), float(b)) for n, a, b in zip(names, lo, hi)}
    left = np.zeros_like(x, dtype=bool)
    for rows in ds.runs():
        xr = x[rows]  # (T, V) in step order
        if scope == "run":
            lo, hi = _fences(xr, k)
            outlier[rows] = (xr < lo) | (xr > hi)
        bad = outlier[rows]
        if not bad.any():
            continue
        steps = ds.step[rows].astype(np.float64)
        for v in np.flatnonzero(bad.any(0)):
            good = ~bad[:, v]
            if not good.any():
                left[rows, v] = True
                continue
            fill = np.interp(steps[bad[:, v]], steps[good], xr[good, v])
            col = out[rows, v]
            col[bad[:, v]] = fill
            out[rows, v] = col
    replaced_mask = outlier & ~left
    n = len(ds)
    parts, start = {}, 0
    for name, _ in _FIELDS:
        shape = getattr(ds, name).shape
        width = int(np.prod(shape[1:]))
        parts[name] = out[:, start : start + width].reshape(shape)
        start += width
    per_object = {
        obj: int(replaced_mask[ds.object == i].sum()) for i, obj in enumerate(ds.object_names)
    }
    report = OutlierReport(
        k=float(k),
        scope=scope,
        replaced={nm: int(c) for nm, c in zip(names, replaced_mask.sum(0))},
        not_replaced={nm: int(c) for nm, c in zip(names, left.sum(0))},
        fences=fences,
        rows_changed=int(replaced_mask.any(1).sum()) if n else 0,
        per_object=per_object,
    )
    cleaned = ds.subset(np.arange(n))
    for name, arr in parts.items():
        setattr(cleaned, name, arr)
    cleaned.metadata["cleaning"] = report.to_dict()
    return cleaned, report


def apply_cleaning(ds: Dataset, clean: str) -> Dataset:
    """``ds`` cleaned as ``clean`` asks (one of :data:`CLEANING`); ``"none"`` returns it as is."""
    if clean not in CLEANING:
        raise ValueError(f"expected clean one of {CLEANING}, got {clean!r}")
    return ds if clean == "none" else clean_outliers(ds, scope=clean)[0]
