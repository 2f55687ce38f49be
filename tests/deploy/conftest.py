"""Fixtures for the deploy tests: no test may leave a CAN bus open.

Also the project hand model and a scripted stand-in planner saved with
``torch.jit.save`` and loaded back through the real loader.  Helpers to run
the loop against the simulated hand are in ``deploy_testing.py``.
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from deploy.kinematics import HandModel, load_hand_model
from deploy.planner_file import LoadedPlanner, load_planner


def open_buses(created: list[can.BusABC]) -> list[can.BusABC]:
    """The buses among ``created`` that were not shut down."""
    return [b for b in created if not getattr(b, "_is_shutdown", True)]


@pytest.fixture(autouse=True)
def no_bus_left_open(monkeypatch: pytest.MonkeyPatch):
    """Fail the test that leaves any ``can.BusABC`` it created open (then close it)."""
    created: list[can.BusABC] = []
    original = can.BusABC.__init__

    def tracking_init(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        original(self, *args, **kwargs)
        created.append(self)

    monkeypatch.setattr(can.BusABC, "__init__", tracking_init)
    yield created
    leaked = open_buses(created)
    for bus in leaked:
        bus.shutdown()
    if leaked:
        pytest.fail(f"expected every CAN bus closed at the end of the test, got {len(leaked)} open: {leaked}")


@pytest.fixture(scope="session")
def model() -> HandModel:
    return load_hand_model()


@pytest.fixture(scope="session")
def standin_path(tmp_path_factory: pytest.TempPathFactory, model: HandModel) -> Path:
    from deploy.standin_planner import save_standin_planner

    return save_standin_planner(tmp_path_factory.mktemp("planner") / "planner_standin.pt", model=model, max_deg=10.0)


@pytest.fixture(scope="session")
def standin(standin_path: Path) -> LoadedPlanner:
    return load_planner(standin_path)
