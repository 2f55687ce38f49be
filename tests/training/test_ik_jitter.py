"""The data module's IK bank fits jittered fingertips as well (data.ik_jitter_copies)."""

import numpy as np
import torch

from .conftest import smoke_data


def _data(tmp_path, cache, copies):
    return smoke_data(tmp_path, cache, [f"data.ik_jitter_copies={copies}"])


def test_only_the_ik_bank_gets_the_jittered_rows(tmp_path, smoke_cache):
    plain, jittered = _data(tmp_path, smoke_cache, 0), _data(tmp_path, smoke_cache, 2)
    n = len(plain.train)
    assert plain.arrays["train"]["ik"][0].shape[0] == n
    x, y = jittered.arrays["train"]["ik"]
    assert n < x.shape[0] <= 3 * n
    torch.testing.assert_close(x[:n], plain.arrays["train"]["ik"][0])  # the rotation samples first, unchanged
    for name in plain.arrays["train"]:
        if name != "ik":
            assert jittered.arrays["train"][name][0].shape == plain.arrays["train"][name][0].shape
    for split in ("val", "test"):  # validation and the held-out object: the data alone
        if split in plain.arrays:
            torch.testing.assert_close(jittered.arrays[split]["ik"][0], plain.arrays[split]["ik"][0])
    # every extra row: the fingertip of its joints (system 4 f + j reads finger f)
    from anfis_torch.hand import AllegroHand

    q = y[n:].reshape(-1, 3, 4).double()
    tips = AllegroHand(dtype=torch.float64).fingertips_f(q)
    np.testing.assert_allclose(x[n:, ::4].double().numpy(), tips.numpy(), atol=1e-9)
