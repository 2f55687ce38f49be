"""Fixtures of the physics tests: the default data set (seed 0, generated once per session, in memory;
``tests/conftest.py``) and the hand."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="session")
def dataset(default_dataset):
    return default_dataset


@pytest.fixture(scope="session")
def hand():
    from anfis_torch.hand import AllegroHand

    return AllegroHand(dtype=torch.float64)
