"""Conversion between :class:`~anfis_torch.model.ANFIS` systems and MATLAB ``.fis`` systems.

What maps onto an anfis-torch bank (anything else raises
:class:`~anfis_torch.fis.format.FisUnsupportedError` with the line number):

- ``Type='sugeno'``, one output, ``AndMethod='prod'``, ``DefuzzMethod='wtaver'``
  (``OrMethod``, ``ImpMethod`` and ``AggMethod`` do not change a Sugeno
  ``wtaver`` system whose rules are all AND);
- every input with the same number ``M`` of MFs, all of one type among
  ``gbellmf``, ``gaussmf``, ``trimf``, ``trapmf`` (the model shares ``M`` and the
  MF type across inputs);
- output MFs ``linear`` ``[p_1 ... p_D r]`` or ``constant`` ``[r]`` (a mix becomes
  first order, a constant ``r`` being ``[0 ... 0 r]``);
- rules: the full grid of ``M**D`` AND rules in any order, each antecedent
  combination once, no "don't care" (0) or NOT (negative) indices, one common
  weight (a common weight cancels in ``wtaver``); several rules may share an
  output MF.

The torch model returns 0 where no rule fires, MATLAB the midpoint of the output
``Range``; the writer therefore writes a symmetric output range ``[-m m]``,
where ``m`` bounds ``|f_r(x)|`` over the input box, which also covers every output.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..membership import MF_TYPES
from ..model import ANFIS
from .format import (FisMF, FisRule, FisSystem, FisUnsupportedError, FisVariable, PathLike,
                     load_fis, save_fis)

__all__ = ["MATLAB_TO_MF", "to_fis", "from_fis", "read_fis", "write_fis", "output_bound"]

#: MATLAB MF type -> anfis-torch ``mf`` name.
MATLAB_TO_MF: Dict[str, str] = {cls.matlab_name: short for short, cls in MF_TYPES.items()}


def _system_index(model: ANFIS, system: int) -> int:
    if not isinstance(system, int) or not 0 <= system < model.n_systems:
        raise IndexError(f"expected system in [0, {model.n_systems}), got {system!r}")
    return system


def output_bound(theta: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """``max_r max_{x in box} |f_r(x)|`` for ``theta (R, P)`` and the box ``lo, hi (D,)``.

    The output of a ``wtaver`` system is a convex combination of the ``f_r``, so
    ``[-m, m]`` contains every output on the box.
    """
    if theta.shape[1] == 1:
        return float(np.abs(theta[:, 0]).max())
    reach = np.maximum(np.abs(lo), np.abs(hi))  # (D,)
    return float((np.abs(theta[:, :-1]) @ reach + np.abs(theta[:, -1])).max())


def to_fis(model: ANFIS, system: int = 0, *, name: str = "anfis",
           input_names: Optional[Sequence[str]] = None, output_name: str = "output",
           output_range: Optional[Tuple[float, float]] = None) -> FisSystem:
    """System ``system`` of a bank as a MATLAB Sugeno system (genfis names and methods).

    Input ``Range`` = the model's ``input_lower/upper[system]`` (the data range).
    Output ``Range`` = ``output_range`` if given, else the symmetric bound of
    :func:`output_bound` (so that "no rule fires" gives 0 in MATLAB as here).
    MF parameters are ``model.membership.stacked()[system] (D, M, K)`` in MATLAB
    order; rule ``r`` is ``model.rules.index[r] + 1`` with output MF ``r + 1``.
    """
    s = _system_index(model, system)
    D, M, R = model.n_inputs, model.n_mfs, model.n_rules
    names = [f"input{d + 1}" for d in range(D)] if input_names is None else list(input_names)
    if len(names) != D:
        raise ValueError(f"expected {D} input names, got {len(names)}: {names!r}")
    mf_type = model.membership.matlab_name
    params = model.membership.stacked()[s].detach().cpu().to(torch.float64).numpy()  # (D, M, K)
    theta = model.consequent.theta[s].detach().cpu().to(torch.float64).numpy()  # (R, P)
    lo = model.input_lower[s].detach().cpu().to(torch.float64).numpy()  # (D,)
    hi = model.input_upper[s].detach().cpu().to(torch.float64).numpy()
    for arr, what in ((params, "MF parameters"), (theta, "consequents"), (lo, "input_lower"),
                      (hi, "input_upper")):
        if not np.isfinite(arr).all():
            raise ValueError(f"expected finite {what} in system {s}, got non-finite values")
    inputs = []
    for d in range(D):
        mfs = tuple(FisMF(f"in{d + 1}mf{m + 1}", mf_type, tuple(float(v) for v in params[d, m]))
                    for m in range(M))
        lo_d, hi_d = float(lo[d]), float(hi[d])
        if hi_d <= lo_d:  # MATLAB needs min < max: widen a degenerate range by one ulp each way
            lo_d, hi_d = math.nextafter(min(lo_d, hi_d), -math.inf), math.nextafter(max(lo_d, hi_d), math.inf)
        inputs.append(FisVariable(names[d], (lo_d, hi_d), mfs))
    if output_range is None:
        bound = output_bound(theta, lo, hi)
        bound = bound if bound > 0 and math.isfinite(bound) else 1.0
        out_range = (-bound, bound)
    else:
        out_range = (float(output_range[0]), float(output_range[1]))
    out_type = "linear" if model.order == 1 else "constant"
    out_mfs = tuple(FisMF(f"out1mf{r + 1}", out_type, tuple(float(v) for v in theta[r]))
                    for r in range(R))
    index = model.rules.index.cpu().tolist()  # (R, D)
    rules = tuple(FisRule(tuple(i + 1 for i in index[r]), (r + 1,), 1.0, 1) for r in range(R))
    return FisSystem(name=name, inputs=tuple(inputs),
                     outputs=(FisVariable(output_name, out_range, out_mfs),), rules=rules)


def write_fis(model: ANFIS, path: PathLike, system: int = 0, *, name: Optional[str] = None,
              input_names: Optional[Sequence[str]] = None, output_name: str = "output",
              output_range: Optional[Tuple[float, float]] = None, digits: int = 17) -> Path:
    """Write system ``system`` of ``model`` to ``path`` (atomically) as MATLAB ``.fis``.

    ``name`` defaults to the file stem.  Returns the path.  See :func:`to_fis`.
    """
    p = Path(path)
    fis = to_fis(model, system, name=p.stem if name is None else name, input_names=input_names,
                 output_name=output_name, output_range=output_range)
    return save_fis(fis, p, digits)


class _Structure(NamedTuple):
    n_inputs: int
    n_mfs: int
    mf: str
    order: int
    params: np.ndarray  # (D, M, K)
    theta: np.ndarray  # (R, P)
    lo: np.ndarray  # (D,)
    hi: np.ndarray  # (D,)


def _unsupported(fis: FisSystem, reason: str, line: Optional[int]) -> FisUnsupportedError:
    return FisUnsupportedError(reason, line, fis.source)


def _analyse(fis: FisSystem) -> _Structure:
    """Check that ``fis`` maps onto an anfis-torch system and extract its arrays."""
    kl = fis.key_lines
    if fis.type.lower() != "sugeno":
        raise _unsupported(fis, f"expected Type='sugeno' (anfis-torch models are Sugeno systems), "
                                f"got {fis.type!r}", kl.get("Type"))
    if len(fis.outputs) != 1:
        raise _unsupported(fis, f"expected one output (anfis-torch systems are MISO; export one "
                                f"file per output), got NumOutputs={len(fis.outputs)}",
                           kl.get("NumOutputs"))
    if fis.and_method != "prod":
        raise _unsupported(fis, f"expected AndMethod='prod' (the product T-norm of ANFIS), got "
                                f"{fis.and_method!r}", kl.get("AndMethod"))
    if fis.defuzz_method != "wtaver":
        raise _unsupported(fis, f"expected DefuzzMethod='wtaver', got {fis.defuzz_method!r}",
                           kl.get("DefuzzMethod"))
    D = len(fis.inputs)
    if D < 1:
        raise _unsupported(fis, "expected at least one input, got NumInputs=0", kl.get("NumInputs"))
    first = fis.inputs[0]
    M = len(first.mfs)
    if M < 1:
        raise _unsupported(fis, f"expected at least one MF for input 1 ({first.name!r}), got 0",
                           first.line)
    mf_type = first.mfs[0].type
    if mf_type not in MATLAB_TO_MF:
        raise _unsupported(fis, f"expected input MFs of type {', '.join(sorted(MATLAB_TO_MF))}, got "
                                f"{mf_type!r}", first.mfs[0].line)
    for k, var in enumerate(fis.inputs, start=1):
        if len(var.mfs) != M:
            raise _unsupported(fis, "anfis-torch models need the same number of MFs on every input: "
                                    f"input 1 ({first.name!r}) has {M}, input {k} ({var.name!r}) "
                                    f"has {len(var.mfs)}", var.line)
        for mf in var.mfs:
            if mf.type != mf_type:
                raise _unsupported(fis, "anfis-torch models need one MF type for all inputs: "
                                        f"input 1 MF 1 is {mf_type!r}, MF {mf.name!r} of input {k} "
                                        f"is {mf.type!r}", mf.line)
    params = np.array([[mf.params for mf in var.mfs] for var in fis.inputs], dtype=np.float64)
    if mf_type in ("gbellmf", "gaussmf"):
        # MATLAB uses only the square of a (gbell) and sigma (gauss): the sign is irrelevant.
        zero = np.argwhere(params[..., 0] == 0)
        if zero.size:
            d, m = (int(i) for i in zero[0])
            raise _unsupported(fis, f"expected a nonzero width (first parameter) of {mf_type}, "
                                    "got 0", fis.inputs[d].mfs[m].line)
        params[..., 0] = np.abs(params[..., 0])
    else:
        unsorted = np.argwhere((np.diff(params, axis=-1) < 0).any(-1))
        if unsorted.size:
            d, m = (int(i) for i in unsorted[0])
            raise _unsupported(fis, f"expected ordered breakpoints for {mf_type}, got "
                                    f"{list(params[d, m])}", fis.inputs[d].mfs[m].line)

    out = fis.outputs[0]
    types = {mf.type for mf in out.mfs}
    bad = [mf for mf in out.mfs if mf.type not in ("linear", "constant")]
    if bad:
        raise _unsupported(fis, f"expected output MFs 'linear' or 'constant' (Sugeno), got "
                                f"{bad[0].type!r}", bad[0].line)
    order = 1 if "linear" in types else 0
    P = D + 1 if order == 1 else 1
    out_theta = np.zeros((len(out.mfs), P))
    for j, mf in enumerate(out.mfs):
        if mf.type == "linear":
            out_theta[j] = mf.params
        else:
            out_theta[j, -1] = mf.params[0]

    R = M ** D
    if len(fis.rules) != R:
        line = fis.rules[R].line if len(fis.rules) > R else kl.get("NumRules")
        raise _unsupported(fis, f"expected the full grid of M**D = {M}**{D} = {R} rules, got "
                                f"{len(fis.rules)}", line)
    theta = np.zeros((R, P))
    seen: Dict[int, int] = {}
    weight = fis.rules[0].weight if fis.rules else 1.0
    for rule in fis.rules:
        if any(i == 0 for i in rule.antecedent):
            raise _unsupported(fis, "expected every input in every rule (grid partition), got a "
                                    "'don't care' index 0", rule.line)
        if any(i < 0 for i in rule.antecedent):
            raise _unsupported(fis, "expected no NOT (negative) antecedents, got one", rule.line)
        if rule.connection != 1 and D > 1:
            raise _unsupported(fis, "expected AND rules (connection 1), got OR (2)", rule.line)
        if rule.weight != weight or weight <= 0:
            raise _unsupported(fis, f"expected one common positive rule weight (rule 1 has "
                                    f"{weight!r}), got {rule.weight!r}", rule.line)
        c = rule.consequent[0]
        if c <= 0:
            raise _unsupported(fis, f"expected a consequent index in 1..{len(out.mfs)}, got {c}",
                               rule.line)
        k = 0
        for i in rule.antecedent:
            k = k * M + (i - 1)  # mixed radix, last input fastest (MATLAB order)
        if k in seen:
            raise _unsupported(fis, f"duplicate rule {' '.join(map(str, rule.antecedent))} (first on "
                                    f"line {seen[k]})", rule.line)
        seen[k] = rule.line if rule.line is not None else 0
        theta[k] = out_theta[c - 1]
    lo = np.array([v.range[0] for v in fis.inputs])
    hi = np.array([v.range[1] for v in fis.inputs])
    return _Structure(D, M, MATLAB_TO_MF[mf_type], order, params, theta, lo, hi)


def _describe(st: _Structure) -> str:
    return f"D={st.n_inputs} inputs, M={st.n_mfs} {st.mf} MFs, order {st.order}"


def from_fis(systems: Union[FisSystem, Sequence[FisSystem]], *, dtype: torch.dtype = torch.float64,
             device: Union[torch.device, str, None] = None, eps: Optional[float] = None) -> ANFIS:
    """One batched bank from ``S`` ``.fis`` systems of the same structure.

    Args:
        systems: one :class:`FisSystem` or a sequence of ``S``; all need the same
            ``D``, ``M`` and MF type (a mix of zero and first order becomes first order).
        dtype, device: of the model.
        eps: normalisation guard of the model; default the smallest normal
            number of ``dtype``, so that (like MATLAB) any positive total firing
            strength is normalised.

    Returns:
        ``ANFIS`` with ``S`` systems; ``input_lower/upper (S, D)`` = the input ranges.
    """
    items = [systems] if isinstance(systems, FisSystem) else list(systems)
    if not items:
        raise ValueError("expected at least one .fis system, got none")
    structs = [_analyse(f) for f in items]
    ref = structs[0]
    for f, st in zip(items[1:], structs[1:]):
        if (st.n_inputs, st.n_mfs, st.mf) != (ref.n_inputs, ref.n_mfs, ref.mf):
            raise FisUnsupportedError(
                f"expected the structure of the first system of the bank ({_describe(ref)}), got "
                f"{_describe(st)}", None, f.source)
    order = max(st.order for st in structs)
    S, D, M = len(items), ref.n_inputs, ref.n_mfs
    model = ANFIS(S, D, M, mf=ref.mf, order=order,
                  eps=torch.finfo(dtype).tiny if eps is None else eps, dtype=dtype, device=device)
    values = torch.as_tensor(np.stack([st.params for st in structs]), dtype=dtype,
                             device=model.input_lower.device)  # (S, D, M, K)
    model.membership.load_stacked_(values)
    changed = (model.membership.stacked() != values).any(-1)  # (S, D, M)
    if bool(changed.any()):
        s, d, m = (int(i) for i in changed.nonzero()[0])
        mf = items[s].inputs[d].mfs[m]
        raise FisUnsupportedError(
            f"MF parameters {list(mf.params)} of {mf.type} {mf.name!r} are outside what the model "
            f"allows (it would change them to {model.membership.stacked()[s, d, m].tolist()})",
            mf.line, items[s].source)
    P = model.consequent.n_params
    theta = np.zeros((S, ref.n_mfs ** D, P))  # (S, R, P)
    for s, st in enumerate(structs):
        theta[s, :, -st.theta.shape[1]:] = st.theta
    with torch.no_grad():
        model.consequent.theta.copy_(torch.as_tensor(theta, dtype=dtype))
    model.set_ranges_(torch.as_tensor(np.stack([st.lo for st in structs]), dtype=dtype),
                      torch.as_tensor(np.stack([st.hi for st in structs]), dtype=dtype))
    return model


def read_fis(path: PathLike, *, dtype: torch.dtype = torch.float64,
             device: Union[torch.device, str, None] = None) -> ANFIS:
    """A MATLAB ``.fis`` file as an ``ANFIS`` bank of one system (``S = 1``)."""
    return from_fis(load_fis(path), dtype=dtype, device=device)

