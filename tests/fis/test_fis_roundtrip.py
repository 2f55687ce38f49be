"""Model -> .fis -> model round trips, banks, ranges and the writer's layout."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

from anfis_torch import ANFIS
from anfis_torch.fis import (FisUnsupportedError, bank_files, evalfis, export_banks, format_range,
                             from_fis, load_banks_checkpoint, load_fis, read_bank,
                             read_fis, to_fis, write_bank, write_fis)


def trained_like(S, D, M, mf, order, seed, dtype=torch.float64):
    """A bank initialised from data, then perturbed as training would (seeded)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(300, S, D, generator=g, dtype=dtype) * 3 - 1  # (B, S, D)
    model = ANFIS(S, D, M, mf=mf, order=order, dtype=dtype).init_from_data(x)
    with torch.no_grad():
        for p in model.premise_parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=g, dtype=dtype))
        model.project_()
        model.consequent.theta.copy_(torch.randn(model.consequent.theta.shape, generator=g,
                                                 dtype=dtype))
    return model, x


@pytest.mark.parametrize("mf", ["gbell", "gauss", "tri", "trap"])
@pytest.mark.parametrize("order", [1, 0])
@pytest.mark.parametrize("D, M", [(3, 2), (2, 3)])
def test_bank_round_trip_float64(tmp_path, mf, order, D, M):
    model, x = trained_like(3, D, M, mf, order, seed=7 * D + M)
    paths = write_bank(model, tmp_path / "bank", ["f1_x", "f1_y", "f1_z"],
                       input_names=["x", "y", "z"][:D])
    back = read_bank(tmp_path / "bank")
    assert (back.n_systems, back.n_inputs, back.n_mfs, back.mf_type, back.order) == \
        (3, D, M, mf, order)
    assert torch.equal(back.membership.stacked(), model.membership.stacked())
    assert torch.equal(back.consequent.theta, model.consequent.theta)
    assert torch.equal(back.input_lower, model.input_lower)
    assert torch.equal(back.input_upper, model.input_upper)
    with torch.no_grad():
        y, y_back = model(x), back(x)  # (B, S)
    assert (y - y_back).abs().max().item() <= 1e-12
    # MATLAB semantics of the written files agree with the model
    for s, p in enumerate(paths):
        y_matlab = evalfis(p, x[:, s].numpy(), out_of_range="error")[:, 0]  # (B,)
        np.testing.assert_allclose(y_matlab, y[:, s].numpy(), rtol=0, atol=1e-12)


def test_single_file_round_trip_and_system_choice(tmp_path):
    model, x = trained_like(4, 3, 2, "gbell", 1, seed=3)
    path = write_fis(model, tmp_path / "q12.fis", system=2, input_names=["x", "y", "z"],
                     output_name="q12")
    one = read_fis(path)
    assert one.n_systems == 1
    with torch.no_grad():
        assert (one(x[:, 2])[:, 0] - model(x)[:, 2]).abs().max().item() <= 1e-12
    fis = load_fis(path)
    assert fis.name == "q12" and fis.outputs[0].name == "q12"
    assert [v.name for v in fis.inputs] == ["x", "y", "z"]
    with pytest.raises(IndexError, match=r"expected system in \[0, 4\), got 4"):
        to_fis(model, 4)


def test_float32_model_round_trips_exactly(tmp_path):
    model, x = trained_like(2, 3, 2, "gauss", 1, seed=5, dtype=torch.float32)
    write_bank(model, tmp_path, ["a", "b"])
    back = read_bank(tmp_path, dtype=torch.float32)
    assert torch.equal(back.membership.stacked(), model.membership.stacked())
    assert torch.equal(back.consequent.theta, model.consequent.theta)
    back64 = read_bank(tmp_path)
    assert torch.equal(back64.membership.stacked(), model.membership.stacked().double())


def test_several_files_load_into_one_bank(tmp_path):
    paths = []
    models = []
    for k in range(3):
        m, x = trained_like(1, 2, 3, "tri", 1, seed=20 + k)
        models.append((m, x))
        paths.append(write_fis(m, tmp_path / f"sys{k}.fis", input_names=["u", "v"]))
    bank = read_bank(paths[::-1])  # explicit order is kept
    with torch.no_grad():
        for s, (m, x) in enumerate(models[::-1]):
            out = bank(x[:, 0].unsqueeze(1).expand(-1, 3, -1))[:, s]  # (B, S, D) -> (B,)
            assert (out - m(x[:, 0])[:, 0]).abs().max().item() <= 1e-12
    # a folder without index.json: files sorted by name
    assert [p.name for p in bank_files(tmp_path)] == ["sys0.fis", "sys1.fis", "sys2.fis"]
    # a file of another structure is refused, naming it
    other, _ = trained_like(1, 2, 2, "tri", 1, seed=1)
    odd = write_fis(other, tmp_path / "odd.fis")
    with pytest.raises(FisUnsupportedError, match=r"odd\.fis.*expected the structure.*M=3.*got.*M=2"):
        read_bank([paths[0], odd])


def test_zero_and_first_order_files_mix_into_first_order(tmp_path):
    lin, x = trained_like(1, 2, 2, "gbell", 1, seed=1)
    con, _ = trained_like(1, 2, 2, "gbell", 0, seed=2)
    p1 = write_fis(lin, tmp_path / "lin.fis")
    p0 = write_fis(con, tmp_path / "con.fis")
    bank = read_bank([p1, p0])
    assert bank.order == 1
    xs = x[:, 0]  # (B, D)
    with torch.no_grad():
        y = bank(xs)  # (B, 2)
    np.testing.assert_allclose(y[:, 1].numpy(), evalfis(p0, xs.numpy(), out_of_range="ignore")[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(y[:, 1].numpy(), con(xs)[:, 0].detach().numpy(), rtol=0, atol=1e-12)


def test_index_file(tmp_path):
    model, _ = trained_like(2, 3, 2, "trap", 0, seed=4)
    write_bank(model, tmp_path, ["q11", "q12"], input_names=["x", "y", "z"], bank="ik")
    index = json.loads((tmp_path / "index.json").read_text())
    assert index["bank"] == "ik" and index["n_systems"] == 2 and index["mf"] == "trapmf"
    assert index["order"] == 0 and index["inputs"] == ["x", "y", "z"]
    assert [e["file"] for e in index["systems"]] == ["q11.fis", "q12.fis"]
    # the index order wins over file names
    index["systems"].reverse()
    (tmp_path / "index.json").write_text(json.dumps(index))
    assert [p.name for p in bank_files(tmp_path)] == ["q12.fis", "q11.fis"]
    with pytest.raises(ValueError, match="letters, digits"):
        write_bank(model, tmp_path / "bad", ["../evil", "ok"])


def test_ranges_cover_the_data_even_with_few_digits(tmp_path):
    model, x = trained_like(1, 3, 2, "gbell", 1, seed=9)
    lo, hi = x.amin(0)[0].tolist(), x.amax(0)[0].tolist()
    for digits in (17, 6, 3):
        fis = load_fis(write_fis(model, tmp_path / f"d{digits}.fis", digits=digits))
        for d, var in enumerate(fis.inputs):
            assert var.range[0] <= lo[d] and var.range[1] >= hi[d]
    assert format_range(0.123456789, 0.987654321, 3) == "[0.123 0.988]"
    assert format_range(-0.987654321, -0.123456789, 3) == "[-0.988 -0.123]"
    assert format_range(1.5, 2.5, 3) == "[1.5 2.5]"


def test_output_range_symmetric_and_covers_outputs(tmp_path):
    model, x = trained_like(1, 2, 3, "gauss", 1, seed=11)
    fis = to_fis(model)
    lo, hi = fis.outputs[0].range
    assert lo == -hi and hi > 0
    with torch.no_grad():
        y = model(x[:, 0])  # (B, 1)
    assert y.min().item() >= lo and y.max().item() <= hi
    custom = to_fis(model, output_range=(-3.0, 7.0))
    assert custom.outputs[0].range == (-3.0, 7.0)


def test_writer_layout_is_writefis(tmp_path):
    model, _ = trained_like(1, 3, 2, "gbell", 1, seed=2)
    text = write_fis(model, tmp_path / "f1_x.fis", input_names=["x", "y", "z"],
                     output_name="f1_x").read_text()
    lines = text.split("\n")
    assert lines[:12] == ["[System]", "Name='f1_x'", "Type='sugeno'", "Version=2.0", "NumInputs=3",
                          "NumOutputs=1", "NumRules=8", "AndMethod='prod'", "OrMethod='probor'",
                          "ImpMethod='prod'", "AggMethod='sum'", "DefuzzMethod='wtaver'"]
    headers = [ln for ln in lines if ln.startswith("[")]
    assert headers == ["[System]", "[Input1]", "[Input2]", "[Input3]", "[Output1]", "[Rules]"]
    for h in headers[1:]:  # a blank line before every section
        assert lines[lines.index(h) - 1] == ""
    k = lines.index("[Input2]")
    assert lines[k + 1] == "Name='y'" and lines[k + 2].startswith("Range=[")
    assert lines[k + 3] == "NumMFs=2"
    assert re.fullmatch(r"MF1='in2mf1':'gbellmf',\[\S+ \S+ \S+\]", lines[k + 4])
    o = lines.index("[Output1]")
    assert re.fullmatch(r"MF8='out1mf8':'linear',\[\S+ \S+ \S+ \S+\]", lines[o + 11])
    rules = lines[lines.index("[Rules]") + 1:-1]
    assert rules[0] == "1 1 1, 1 (1) : 1" and rules[1] == "1 1 2, 2 (1) : 1"
    assert rules[-1] == "2 2 2, 8 (1) : 1" and text.endswith("\n")
    # 17 significant digits: every number parses back to the same double
    a = model.membership.a[0, 0, 0].item()
    assert repr(float("%.17g" % a)) == repr(a) and ("%.17g" % a) in text


def test_names_matlab_cannot_read_are_refused(tmp_path):
    model, _ = trained_like(1, 2, 2, "gbell", 1, seed=2)
    with pytest.raises(ValueError, match="quotes"):
        write_fis(model, tmp_path / "a.fis", input_names=["it's", "y"])
    with pytest.raises(ValueError, match="expected 2 input names, got 1"):
        write_fis(model, tmp_path / "a.fis", input_names=["x"])
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_export_banks_and_checkpoint(tmp_path):
    pp, x = trained_like(3, 3, 2, "gbell", 1, seed=1)
    ik, _ = trained_like(4, 3, 2, "gauss", 0, seed=2)
    ckpt = {"banks": {name: {"config": {"n_systems": m.n_systems, "n_inputs": m.n_inputs,
                                        "n_mfs": m.n_mfs, "mf": m.mf_type, "order": m.order},
                             "state_dict": m.state_dict()} for name, m in (("pp", pp), ("ik", ik))},
            "names": {"pp": {"systems": ["f1_x", "f1_y", "f1_z"], "inputs": ["x", "y", "z"]},
                      "ik": ["q11", "q12", "q13", "q14"]}}
    (tmp_path / "run").mkdir()
    torch.save(ckpt, tmp_path / "run" / "banks.pt")
    banks, names = load_banks_checkpoint(tmp_path / "run")
    written = export_banks(banks, tmp_path / "out", names)
    assert [p.name for p in written["pp"]] == ["f1_x.fis", "f1_y.fis", "f1_z.fis"]
    assert [p.name for p in written["ik"]] == ["q11.fis", "q12.fis", "q13.fis", "q14.fis"]
    top = json.loads((tmp_path / "out" / "index.json").read_text())
    assert top["banks"] == {"pp": "pp/index.json", "ik": "ik/index.json"}
    with torch.no_grad():
        for name, m in (("pp", pp), ("ik", ik)):
            back = read_bank(tmp_path / "out" / name)
            assert (back(x[:, 0]) - m(x[:, 0])).abs().max().item() <= 1e-12  # (B, D) -> (B, S)
    assert [v.name for v in load_fis(written["pp"][0]).inputs] == ["x", "y", "z"]


def test_from_fis_refuses_parameters_the_model_would_change():
    model, _ = trained_like(1, 1, 2, "gbell", 1, seed=2)
    fis = to_fis(model)
    bad = fis.inputs[0].mfs[0]
    from dataclasses import replace
    bad = replace(bad, params=(bad.params[0], 1e-3, bad.params[2]))  # b below the model's min_b
    broken = replace(fis, inputs=(replace(fis.inputs[0], mfs=(bad,) + fis.inputs[0].mfs[1:]),))
    with pytest.raises(FisUnsupportedError, match="outside what the model allows"):
        from_fis(broken)
    # a negative gbell width is the same function in MATLAB: accepted as |a|
    neg = replace(fis.inputs[0].mfs[0], params=(-fis.inputs[0].mfs[0].params[0],)
                  + fis.inputs[0].mfs[0].params[1:])
    flipped = replace(fis, inputs=(replace(fis.inputs[0], mfs=(neg,) + fis.inputs[0].mfs[1:]),))
    m2 = from_fis(flipped)
    assert torch.equal(m2.membership.stacked(), model.membership.stacked())


def test_degenerate_range_is_widened_for_matlab():
    model, _ = trained_like(1, 2, 2, "gbell", 1, seed=2)
    model.set_ranges_(torch.tensor([[0.5, -1.0]], dtype=torch.float64),
                      torch.tensor([[0.5, 1.0]], dtype=torch.float64))
    lo, hi = to_fis(model).inputs[0].range
    assert lo < 0.5 < hi and hi - lo < 1e-15
