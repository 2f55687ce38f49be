"""The autouse fixture fails a test that leaves a CAN bus open."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import can

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def test_buses_are_tracked(no_bus_left_open):
    bus = can.Bus(interface="virtual", channel="fixture-check")
    assert no_bus_left_open[-1] is bus and not bus._is_shutdown
    bus.shutdown()


def test_a_leaking_test_fails(tmp_path):
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_leak.py").write_text(
        "import can\n"
        "def test_leaks():\n"
        "    can.Bus(interface='virtual', channel='leak')\n"
        "def test_closes():\n"
        "    can.Bus(interface='virtual', channel='ok').shutdown()\n"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "expected every CAN bus closed at the end of the test, got 1 open" in p.stdout
    assert "ERROR test_leak.py::test_leaks" in p.stdout and "1 error" in p.stdout  # test_closes is fine
