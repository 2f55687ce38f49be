"""Readable dumps, MF figures and the anfis-fis command line."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from anfis_torch import ANFIS
from anfis_torch.fis import (describe, describe_fis, evalfis, load_fis, plot_mfs, read_bank,
                             write_fis)
from anfis_torch.fis.cli import main

GOLDEN = Path(__file__).parent / "golden"
PNG = b"\x89PNG\r\n\x1a\n"


def small_model():
    model = ANFIS(2, 3, 2, mf="gbell", order=1, dtype=torch.float64)
    with torch.no_grad():
        model.consequent.theta[0, 1] = torch.tensor([1.0, -2.0, 0.5, 3.0])  # rule 2 = (1, 1, 2)
        model.consequent.theta[0, 7] = torch.tensor([0.0, 0.25, -1.5, -0.125])
    return model


def test_describe_rule_lines():
    text = describe(small_model(), 0, ["x", "y", "z"], "q11")
    lines = text.splitlines()
    assert "  R2: IF x is in1mf1 AND y is in2mf1 AND z is in3mf2 THEN q11 = 1·x - 2·y + 0.5·z + 3" in lines
    assert "  R8: IF x is in1mf2 AND y is in2mf2 AND z is in3mf2 THEN q11 = 0·x + 0.25·y - 1.5·z - 0.125" \
        in lines
    assert "  in1mf1: gbellmf a=1 b=2 c=-1" in lines  # genfis default partition of [-1, 1]
    assert sum(ln.startswith("  R") for ln in lines) == 8
    other = describe(small_model(), 1, ["x", "y", "z"], "q12")
    assert "THEN q12 = 0·x + 0·y + 0·z + 0" in other


def test_describe_fis_features():
    text = describe_fis(load_fis(GOLDEN / "features.fis"))
    assert "R1: IF a is lo THEN y = 2" in text
    assert "R2: IF a is not lo AND b is hi THEN y = 1·a - 1·b + 0.5  (weight 0.5)" in text
    assert "R3: IF a is hi OR b is lo THEN y = -0.5" in text
    assert "R4: IF a is hi AND b is hi THEN nothing" in text


def test_plot_mfs_before_and_after(tmp_path):
    before = ANFIS(1, 2, 3, mf="gauss", dtype=torch.float64)
    after = ANFIS(1, 2, 3, mf="gauss", dtype=torch.float64)
    with torch.no_grad():
        after.membership.c.add_(0.2)
    fig = plot_mfs(after, 0, before=before, path=tmp_path / "figs" / "mfs.png", input_names=["u", "v"])
    axes = fig.get_axes()
    assert len(axes) == 2
    assert [len(ax.get_lines()) for ax in axes] == [6, 6]  # M solid + M dashed per input
    assert [ax.get_lines()[1].get_linestyle() for ax in axes] == ["--", "--"]
    assert (tmp_path / "figs" / "mfs.png").read_bytes()[:8] == PNG
    assert not list((tmp_path / "figs").glob(".*"))  # no temporary left


def test_cli_show(tmp_path, capsys):
    assert main(["show", str(GOLDEN / "gbell_linear.fis"), "--plot", str(tmp_path / "m.png")]) == 0
    out = capsys.readouterr().out
    assert "R8: IF x is in1mf2 AND y is in2mf2 AND z is in3mf2 THEN output = 0.3·x - 1.5·y + 2.5·z - 7" in out
    assert (tmp_path / "m.png").read_bytes()[:8] == PNG


def test_cli_eval(tmp_path, capsys):
    x = np.array([[0.5, 0.1], [3.0, 0.5], [9.0, 0.95]])
    inputs = tmp_path / "x.csv"
    with open(inputs, "w", newline="") as fh:  # header in the other order: matched by name
        w = csv.writer(fh)
        w.writerow(["q", "p"])
        w.writerows(x[:, ::-1].tolist())
    assert main(["eval", str(GOLDEN / "trap_constant.fis"), str(inputs), "--out",
                 str(tmp_path / "y.csv")]) == 0
    rows = list(csv.reader(open(tmp_path / "y.csv")))
    assert rows[0] == ["r"]
    np.testing.assert_array_equal([float(r[0]) for r in rows[1:]],
                                  evalfis(GOLDEN / "trap_constant.fis", x)[:, 0])
    # no header, to stdout; an input outside its range warns on stderr
    inputs.write_text("0.5,0.1\n11,0.5\n")
    capsys.readouterr()
    assert main(["eval", str(GOLDEN / "trap_constant.fis"), str(inputs)]) == 0
    res = capsys.readouterr()
    assert res.out.splitlines()[0] == "r" and len(res.out.splitlines()) == 3
    assert "warning: input 1 ('p') expects values in [0.0, 10.0], got 11.0" in res.err
    assert main(["eval", str(GOLDEN / "trap_constant.fis"), str(inputs), "--strict-range"]) == 2


def test_cli_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.fis"
    bad.write_text((GOLDEN / "trap_constant.fis").read_text().replace("NumMFs=2", "NumMFs=x", 1))
    assert main(["show", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("anfis-fis: error: ") and "line 17: expected an integer for NumMFs" in err[0]
    (tmp_path / "x.csv").write_text("1,2\n3,oops\n")
    assert main(["eval", str(GOLDEN / "trap_constant.fis"), str(tmp_path / "x.csv")]) == 2
    assert "line 2: expected a number, got 'oops'" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "nope"), str(tmp_path / "out")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "run").mkdir()
    assert main(["export", str(tmp_path / "run"), str(tmp_path / "out")]) == 2
    assert "banks.pt" in capsys.readouterr().err
    torch.save({"weights": 1}, tmp_path / "run" / "banks.pt")
    assert main(["export", str(tmp_path / "run"), str(tmp_path / "out")]) == 2
    assert "'banks' dict" in capsys.readouterr().err


def test_cli_export(tmp_path, capsys):
    model = small_model()
    torch.save({"banks": {"ik": {"config": {"n_systems": 2, "n_inputs": 3, "n_mfs": 2, "mf": "gbell",
                                            "order": 1},
                                 "state_dict": model.state_dict()}},
                "names": {"ik": {"systems": ["q11", "q12"], "inputs": ["x", "y", "z"]}}},
               tmp_path / "ckpt.pt")
    assert main(["export", str(tmp_path / "ckpt.pt"), str(tmp_path / "out")]) == 0
    assert "ik: 2 systems" in capsys.readouterr().out
    back = read_bank(tmp_path / "out" / "ik")
    x = torch.rand(50, 3, dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        assert (back(x) - model(x)).abs().max().item() <= 1e-12
    assert "THEN q11 = 1·x - 2·y + 0.5·z + 3" in describe_fis(load_fis(tmp_path / "out/ik/q11.fis"))


def test_python_m_entry_point(tmp_path):
    path = write_fis(small_model(), tmp_path / "f1_x.fis", output_name="f1_x")
    res = subprocess.run([sys.executable, "-m", "anfis_torch.fis", "show", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "THEN f1_x = 1·input1 - 2·input2 + 0.5·input3 + 3" in res.stdout
