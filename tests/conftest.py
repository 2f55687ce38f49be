"""Shared test fixtures and skip helpers."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _seed_and_threads():
    """Every test starts from the same seed; one intra-op thread keeps timings and
    reductions deterministic on the 2-core CI machine."""
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def default_dataset():
    """The default data set (seed 0), generated once per session in memory (about 25 s), read only:
    the data tests check it, the physics tests take their grasps from it."""
    from anfis_torch.data.generator import generate_dataset

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return generate_dataset(seed=0)
    finally:
        torch.set_num_threads(threads)
