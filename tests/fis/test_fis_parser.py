"""The parser on malformed, hostile and generated input: FisFormatError with a line, or success."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from anfis_torch.fis import (FisFormatError, FisMF, FisRule, FisSystem, FisVariable, evalfis,
                             format_fis, from_fis, load_fis, parse_fis)

GOLDEN = Path(__file__).parent / "golden"
BASE = (GOLDEN / "trap_constant.fis").read_text()
TEXTS = [p.read_text() for p in sorted(GOLDEN.glob("*.fis"))]
SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def _line(text: str, needle: str) -> int:
    return text.split("\n").index(needle) + 1


@pytest.mark.parametrize("old, new, needle, match", [
    ("NumInputs=2", "NumInputs=two", "NumInputs=two", "expected an integer for NumInputs, got 'two'"),
    ("NumInputs=2", "NumInputs=3", "[Output1]", r"expected section \[Input3\], got '\[Output1\]'"),
    ("NumRules=4", "NumRules=5", None, "NumRules=5.*got 4 rule lines"),
    ("NumRules=4", "NumRules=3", "2 2, 4 (1) : 1", "NumRules=3.*got 4 rule lines"),
    ("Range=[0 10]", "Range=[0 1..0]", "Range=[0 1..0]", "expected a number"),
    ("Range=[0 10]", "Range=[10 0]", "Range=[10 0]", "min <= max"),
    ("Range=[0 10]", "Range=[0 Inf]", "Range=[0 Inf]", "expected a number"),
    ("Range=[0 10]", "Range=[0 1e999]", "Range=[0 1e999]", "finite"),
    ("Range=[0 10]", "Range=0 10", "Range=0 10", r"expected a vector"),
    ("MF2='high':'trapmf',[4 7 10 10]", "MF2='high':'trapmf',[4 7 10]", "MF2='high':'trapmf',[4 7 10]",
     "expected 4 parameters for trapmf"),
    ("MF2='high':'trapmf',[4 7 10 10]", "MF2='high:'trapmf',[4 7 10 10]",
     "MF2='high:'trapmf',[4 7 10 10]", "expected ':'"),
    ("MF2='high':'trapmf',[4 7 10 10]", "MF2='high", "MF2='high", "unterminated string"),
    ("MF2='high':'trapmf',[4 7 10 10]", "MF3='high':'trapmf',[4 7 10 10]",
     "MF3='high':'trapmf',[4 7 10 10]", "expected MF2="),
    ("Name='p'\nRange=[0 10]", "Range=[0 10]\nName='p'", "Range=[0 10]", "expected Name= as line 1"),
    ("AndMethod='prod'", "AndMethod='prod'\nAndMethod='min'", "AndMethod='min'", "duplicate key"),
    ("AndMethod='prod'", "AndMthod='prod'", "AndMthod='prod'", "unknown key"),
    ("1 2, 2 (1) : 1", "1 3, 2 (1) : 1", "1 3, 2 (1) : 1", "antecedent index 3 for input 2"),
    ("1 2, 2 (1) : 1", "1 2, 5 (1) : 1", "1 2, 5 (1) : 1", "consequent index 5"),
    ("1 2, 2 (1) : 1", "1 2 1, 2 (1) : 1", "1 2 1, 2 (1) : 1", "expected 2 antecedent indices"),
    ("1 2, 2 (1) : 1", "1 2, 2 (2) : 1", "1 2, 2 (2) : 1", r"weight in \[0, 1\]"),
    ("1 2, 2 (1) : 1", "1 2, 2 (1) : 3", "1 2, 2 (1) : 3", "connection 1"),
    ("1 2, 2 (1) : 1", "1 2 2 (1) : 1", "1 2 2 (1) : 1", "expected a rule"),
    ("1 2, 2 (1) : 1", "1.5 2, 2 (1) : 1", "1.5 2, 2 (1) : 1", "expected an integer"),
    ("[Rules]", "[Rulez]", "[Rulez]", r"expected section \[Rules\]"),
    ("[Input2]", "[Input2", "[Input2", "section header"),
])
def test_malformed_cases(old, new, needle, match):
    assert old in BASE
    text = BASE.replace(old, new, 1)
    with pytest.raises(FisFormatError, match=match) as info:
        parse_fis(text, "t.fis")
    line = _line(text, needle) if needle else len(text.split("\n"))
    assert info.value.line == line, str(info.value)
    assert str(info.value).startswith(f"t.fis, line {line}: ")


@pytest.mark.parametrize("text, line", [
    ("", 1), ("\n\n", 3), ("Name='x'\n", 1), ("[Input1]\n", 1), ("[System]\nType='sugeno'\n", 3),
    ("[System]\x00\n", 1), ("[System]\nNumInputs=999999999\nNumOutputs=1\nNumRules=0\nType='sugeno'\n", 6),
    ("[System]\nNumInputs=12345678901234\n", 2),
])
def test_degenerate_files(text, line):
    with pytest.raises(FisFormatError) as info:
        parse_fis(text)
    assert info.value.line == line, str(info.value)


def test_hostile_sizes_are_fast():
    cases = ["[System]\nName='" + "a" * 2_000_000,
             BASE.replace("1 2, 2 (1) : 1", "1 " * 300_000 + ", 2 (1) : 1"),
             BASE.replace("Range=[0 10]", "Range=[" + "1 " * 300_000 + "]"),
             BASE.replace("Range=[0 10]", "Range=[0 " + "9" * 100_000 + "]"),
             "[" * 1_000_000, "%" * 1_000_000 + "\n" + "(" * 1_000_000]
    for text in cases:
        t0 = time.perf_counter()
        with pytest.raises(FisFormatError) as info:
            parse_fis(text)
        assert time.perf_counter() - t0 < 2.0
        assert isinstance(info.value.line, int) and info.value.line >= 1
        assert len(str(info.value)) < 400  # the message quotes a shortened excerpt
    t0 = time.perf_counter()
    spaced = parse_fis(BASE.replace("NumRules=4", "NumRules=4" + "\n" * 500_000))  # blank lines: fine
    assert time.perf_counter() - t0 < 2.0 and spaced.rules[-1].line == 500_000 + 41


def test_quotes_comments_and_line_endings():
    text = BASE.replace("Name='p'", "Name='it''s p'").replace("[Input1]", "% a comment\n[Input1]")
    fis = parse_fis(text.replace("\n", "\r\n"))
    assert fis.inputs[0].name == "it's p"
    assert fis == parse_fis(text)
    # spaces around separators and commas in vectors are accepted
    loose = BASE.replace("MF1='low':'trapmf',[-2 0 3 6]", "MF1 = 'low' : 'trapmf' , [-2, 0, 3, 6]")
    assert parse_fis(loose) == parse_fis(BASE)


def test_load_fis_non_utf8(tmp_path):
    p = tmp_path / "latin.fis"
    p.write_bytes(BASE.replace("Name='p'", "Name='p\xe9'").encode("latin-1"))
    assert load_fis(p).inputs[0].name == "p\xe9"


def _only_fis_errors(text: str) -> None:
    """Parse, convert and evaluate: success, or FisFormatError with a line number."""
    try:
        fis = parse_fis(text, "h.fis")
    except FisFormatError as exc:
        assert isinstance(exc.line, int) and exc.line >= 1, repr(exc)
        return
    assert parse_fis(format_fis(fis)) == fis  # what parses also writes back
    try:
        from_fis(fis)
    except FisFormatError as exc:
        assert exc.line is None or exc.line >= 1
    try:
        evalfis(fis, np.zeros((2, len(fis.inputs))), out_of_range="ignore")
    except FisFormatError as exc:
        assert exc.line is None or exc.line >= 1


@settings(max_examples=150, **SETTINGS)
@given(st.text(alphabet=st.sampled_from(list("[]=',:()%.-+eE0123456789 \n\tSystemInputRules"
                                              "NameTypeNumMFs_abc")), max_size=300))
def test_random_text(text):
    _only_fis_errors(text)


@settings(max_examples=150, **SETTINGS)
@given(st.text(max_size=200))
def test_arbitrary_unicode(text):
    _only_fis_errors(text)


@st.composite
def mutated(draw):
    """A golden file with a few line-level or character-level edits."""
    lines = draw(st.sampled_from(TEXTS)).split("\n")
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete", "duplicate", "swap", "char", "insert", "truncate"]))
        k = draw(st.integers(0, len(lines) - 1))
        if kind == "delete" and len(lines) > 1:
            del lines[k]
        elif kind == "duplicate":
            lines.insert(k, lines[k])
        elif kind == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[k], lines[j] = lines[j], lines[k]
        elif kind == "char" and lines[k]:
            i = draw(st.integers(0, len(lines[k]) - 1))
            c = draw(st.sampled_from(list("0123456789-.eE[]'=:,() xX\x00")))
            lines[k] = lines[k][:i] + c + lines[k][i + 1:]
        elif kind == "insert":
            lines.insert(k, draw(st.text(max_size=30)))
        elif kind == "truncate":
            lines = lines[:k + 1]
            lines[-1] = lines[-1][: draw(st.integers(0, len(lines[-1])))]
    return "\n".join(lines)


@settings(max_examples=300, **SETTINGS)
@given(mutated())
def test_mutated_golden_files(text):
    _only_fis_errors(text)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
names = st.text(alphabet=st.characters(blacklist_characters="'", min_codepoint=32,
                                       blacklist_categories=("Cs", "Cc")), max_size=8)


@st.composite
def systems(draw):
    D = draw(st.integers(1, 3))
    mf_type = draw(st.sampled_from(["gbellmf", "gaussmf", "trimf", "trapmf"]))
    K = {"gbellmf": 3, "gaussmf": 2, "trimf": 3, "trapmf": 4}[mf_type]
    inputs = []
    for d in range(D):
        lo = draw(finite)
        hi = draw(finite.filter(lambda v: v >= lo))
        mfs = tuple(FisMF(draw(names), mf_type, tuple(draw(st.lists(finite, min_size=K, max_size=K))))
                    for _ in range(draw(st.integers(1, 3))))
        inputs.append(FisVariable(draw(names), (lo, hi), mfs))
    n_out = draw(st.integers(1, 4))
    out_mfs = tuple(FisMF(f"o{j}", t, tuple(draw(st.lists(finite, min_size=n, max_size=n))))
                    for j in range(n_out)
                    for t, n in [draw(st.sampled_from([("linear", D + 1), ("constant", 1)]))])
    rules = tuple(FisRule(tuple(draw(st.integers(-len(v.mfs), len(v.mfs))) for v in inputs),
                          (draw(st.integers(0, n_out)),), draw(st.floats(0, 1)), draw(st.sampled_from([1, 2])))
                  for _ in range(draw(st.integers(0, 5))))
    return FisSystem(name=draw(names), inputs=tuple(inputs),
                     outputs=(FisVariable("y", (-1.0, 1.0), out_mfs),), rules=rules)


@settings(max_examples=150, **SETTINGS)
@given(systems())
def test_generated_systems_round_trip_exactly(fis):
    text = format_fis(fis)
    back = parse_fis(text)
    assert back == fis  # every double exact at 17 digits
    assert format_fis(back) == text
