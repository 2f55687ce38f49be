"""The torch.export planner file (planner.pt2) through the deploy loader: contract and clear refusals."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
import torch

from anfis_torch import ANFIS
from anfis_torch.hand import AllegroHand
from anfis_torch.planning import ANFISPlanner, Feasibility, StopReason
from anfis_torch.training.export import PLANNER_FORMAT, STOP_NAMES, export_planner_pt2
from deploy.planner_file import PT2_FORMAT, STOP_NAMES as DEPLOY_STOP_NAMES, AOTIProgram, PlannerFileError, load_planner

#: the new path needs no warning filters (pyproject's filter the TorchScript deprecations)
no_deprecations = pytest.mark.filterwarnings("error::DeprecationWarning")


def _planner(dtype=torch.float64) -> ANFISPlanner:
    def bank(s, seed):
        g = torch.Generator().manual_seed(seed)
        b = ANFIS(s, 3, 2, dtype=dtype)
        b.init_from_data(torch.rand(50, s, 3, generator=g, dtype=dtype) * 0.1)
        with torch.no_grad():
            b.consequent.theta.copy_(torch.randn(b.consequent.theta.shape, generator=g, dtype=dtype) * 0.01)
        return b

    lo, hi = torch.zeros(3, 3, dtype=dtype), torch.full((3, 3), 0.1, dtype=dtype)
    return ANFISPlanner([bank(9, k) for k in range(6)], bank(12, 99), True, lo, hi, pp_frame="centroid",
                        normal_bank=bank(9, 7), feasibility=Feasibility(AllegroHand(dtype=dtype), dtype=dtype))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """``get(dtype) -> (planner, planner.pt2 path)``: each dtype's planner exported once per module."""
    files = {}

    def get(dtype=torch.float64):
        if dtype not in files:
            planner = _planner(dtype)
            path = tmp_path_factory.mktemp("pt2") / "planner.pt2"
            export_planner_pt2(planner, path)
            files[dtype] = (planner, path)
        return files[dtype]

    return get


@no_deprecations
def test_formats_agree():
    assert PT2_FORMAT == PLANNER_FORMAT  # deploy cannot import the exporter: one constant each
    assert tuple(DEPLOY_STOP_NAMES) == tuple(STOP_NAMES) == tuple(r.label for r in sorted(StopReason))


@no_deprecations
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_loaded_pt2_equals_the_planner(exported, dtype):
    planner, path = exported(dtype)
    loaded = load_planner(path)
    assert loaded.kind == "exported_program" and loaded.dtype == dtype
    np.testing.assert_array_equal(loaded.input_upper, planner.input_upper.double().numpy())
    tips = np.random.default_rng(0).uniform(0.0, 0.1, (3, 3))
    tol = 1e-12 if dtype == torch.float64 else 1e-6
    for axis in range(3):
        for sense in (-1, 1):
            p, q = loaded(tips, axis, sense)
            with torch.no_grad():
                want_p, want_q = planner(torch.as_tensor(tips, dtype=dtype).unsqueeze(0), axis, sense)
            np.testing.assert_allclose(p, want_p[0].double().numpy(), atol=tol, rtol=0)
            np.testing.assert_allclose(q, want_q[0].double().numpy(), atol=tol, rtol=0)
            step = loaded.plan(tips, axis, sense)
            with torch.no_grad():
                _, _, want_n, want_r = planner.plan(torch.as_tensor(tips, dtype=dtype).unsqueeze(0), axis, sense)
            np.testing.assert_allclose(step.normals, want_n[0].double().numpy(), atol=tol, rtol=0)
            assert step.reason == ("" if int(want_r[0]) == 0 else StopReason(int(want_r[0])).label)
            with torch.no_grad():
                want_n0 = planner.normals(torch.as_tensor(tips, dtype=dtype).unsqueeze(0))[0].double().numpy()
            np.testing.assert_allclose(loaded.normals(tips), want_n0, atol=tol, rtol=0)
    with pytest.raises(Exception, match="expected axis"):
        loaded(tips, 3, 1)
    loaded.warm_up(0)


@no_deprecations
def test_batch_is_dynamic(exported):
    """Any batch, forward (Z+, bank 5) and backward (Z-, bank 4: the inverse step under torch.cond)."""
    planner, path = exported()
    module = load_planner(path).module
    for b, bank in ((1, 5), (3, 5), (17, 5), (1, 4), (3, 4), (17, 4)):
        p = torch.rand(b, 3, 3, dtype=torch.float64) * 0.12
        nxt, q, normal, reason, inside, normal_in = module(p, torch.tensor(bank))
        with torch.no_grad():
            want = planner.plan(p, 2, 1 if bank == 5 else -1)
        torch.testing.assert_close(nxt, want[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(q, want[1], atol=1e-12, rtol=0)
        torch.testing.assert_close(normal, want[2], atol=1e-12, rtol=0)
        assert reason.tolist() == want[3].tolist()
        assert inside.tolist() == planner.in_range(p).tolist()
        torch.testing.assert_close(normal_in, planner.normals(p), atol=1e-12, rtol=0)


@no_deprecations
def test_refusals_name_what_was_expected(tmp_path, exported):
    junk = tmp_path / "junk.pt2"
    junk.write_bytes(b"not a zip")
    with pytest.raises(PlannerFileError, match="expected a torch.export archive"):
        load_planner(junk)
    ep = torch.export.export(torch.nn.Linear(3, 3).double(), (torch.rand(1, 3, dtype=torch.float64),))
    torch.export.save(ep, str(tmp_path / "other.pt2"))
    with pytest.raises(PlannerFileError, match="expected extra/anfis_planner.json"):
        load_planner(tmp_path / "other.pt2")
    with zipfile.ZipFile(exported()[1]) as z:
        items = {n: z.read(n) for n in z.namelist()}
    with zipfile.ZipFile(tmp_path / "old.pt2", "w") as z:
        for n, data in items.items():
            if n.endswith("extra/anfis_planner.json"):
                meta = json.loads(data)
                meta["format"] = "anfis-planner-pt2/0"
                data = json.dumps(meta).encode()
            z.writestr(n, data)
    with pytest.raises(PlannerFileError, match="expected planner format 'anfis-planner-pt2/2'"):
        load_planner(tmp_path / "old.pt2")


@pytest.mark.slow  # no error filter: torch's own Inductor import still uses torch.jit.script_method
def test_aoti_package_equals_the_planner(tmp_path):
    """AOTInductor packaging (about 40 s of C++ compilation on 2 cores)."""
    planner = _planner()
    export_planner_pt2(planner, tmp_path / "planner.pt2", aoti=True)
    loaded = load_planner(tmp_path / "planner.pt2")
    assert loaded.kind == "aoti"
    tips = np.random.default_rng(1).uniform(0.0, 0.1, (3, 3))
    for axis, sense in ((0, -1), (1, 1), (2, 1)):
        p, q = loaded(tips, axis, sense)
        with torch.no_grad():
            want_p, want_q = planner(torch.as_tensor(tips).unsqueeze(0), axis, sense)
        np.testing.assert_allclose(p, want_p[0].numpy(), atol=1e-12, rtol=0)
        np.testing.assert_allclose(q, want_q[0].numpy(), atol=1e-12, rtol=0)
    # the loop calls the package's runner with the flat tensor list (no pytree pass per step): the
    # same outputs as the package's own call, at batch 1 and 3
    assert isinstance(loaded.module, AOTIProgram) and loaded.module._run is not None
    for b in (1, 3):
        x = torch.rand(b, 3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(b)) * 0.1
        flat, own = loaded.module(x, torch.tensor(4)), loaded.module.package(x, torch.tensor(4))
        assert len(flat) == len(own) == 6
        for a, w in zip(flat, own):
            assert torch.equal(a, w)
        with torch.no_grad():
            want = planner.plan(x, 2, -1)
        for a, w in zip(flat[:3], want[:3]):
            torch.testing.assert_close(a, w, atol=1e-12, rtol=0)
        assert flat[3].tolist() == want[3].tolist()
