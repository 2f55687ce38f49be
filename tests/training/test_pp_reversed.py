"""The PP banks also fit the other sense's steps turned around (data.pp_reversed)."""

import numpy as np

from anfis_torch.planning import pp_origin

from .conftest import smoke_data


def _data(tmp_path, cache, reversed_steps):
    return smoke_data(tmp_path, cache, [f"data.pp_reversed={str(reversed_steps).lower()}", "data.ik_jitter_copies=0"])


def test_each_pp_bank_gets_the_other_senses_steps_read_backwards(tmp_path, smoke_cache):
    import torch

    plain, both = _data(tmp_path, smoke_cache, False), _data(tmp_path, smoke_cache, True)
    ds = plain.train
    for a, name in enumerate("xyz"):
        for s, own, other in ((1, f"pp_{name}_pos", f"pp_{name}_neg"), (-1, f"pp_{name}_neg", f"pp_{name}_pos")):
            x0, y0 = plain.arrays["train"][own]
            x, y = both.arrays["train"][own]
            n0, n1 = x0.shape[0], plain.arrays["train"][other][0].shape[0]
            assert x.shape[0] == n0 + n1 and n1 > 0
            torch.testing.assert_close(x[:n0], x0)  # its own steps first, unchanged
            torch.testing.assert_close(y[:n0], y0)
            # then the other sense's steps from P_k+1 back to P_k, written out: centroid frame, displacement
            m = (ds.axis == a) & (ds.sense == -s)
            p_next, p_k = ds.p_next[m], ds.p_k[m]
            rel = p_next - pp_origin(torch.as_tensor(p_next), "centroid").numpy()
            want_x = np.repeat(rel, 3, axis=1)  # system 3 f + c reads finger f
            torch.testing.assert_close(x[n0:], torch.as_tensor(want_x, dtype=x.dtype))
            torch.testing.assert_close(y[n0:], torch.as_tensor((p_k - p_next).reshape(-1, 9), dtype=y.dtype))
    for bank in ("ik", "normal"):  # the other banks keep the data as it is
        torch.testing.assert_close(both.arrays["train"][bank][0], plain.arrays["train"][bank][0])
