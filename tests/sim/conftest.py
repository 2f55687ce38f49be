"""Fixtures of the physics tests: the default data set (seed 0, generated once, in memory) and the hand."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="session")
def dataset():
    from anfis_torch.data.generator import generate_dataset

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return generate_dataset(seed=0)
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def hand():
    from anfis_torch.hand import AllegroHand

    return AllegroHand(dtype=torch.float64)
