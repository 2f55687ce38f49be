"""The run's streamed files: on disk as the run goes, readable after ``kill -9``, bounded memory."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from deploy.recorder import CSV_HEADER, RunRecorder
from deploy.stats import DecimatedTrace, Histogram

REPO = Path(__file__).resolve().parents[2]


def _msg(i: int) -> can.Message:
    return can.Message(arbitration_id=0x080 + 4 * (i % 4), data=bytes([i % 256] * 8), is_extended_id=False,
                       timestamp=1000.0 + 0.001 * i)


@pytest.mark.parametrize("log", ["can.asc", "can.blf"])
def test_frames_and_rows_reach_the_disk_at_each_flush(tmp_path, log):
    r = RunRecorder(tmp_path, can_log=log, flush_s=0.5)
    t0 = time.monotonic()
    for i in range(400):
        r.on_message_received(_msg(i))
        if i % 4 == 3:
            r.row(i * 0.001, np.full(16, i), np.full(16, -i), np.full(16, 0.5))
            r.service(now=t0 + 0.1)  # formatted, not yet due
    assert (tmp_path / "joints.csv").read_text().count("\n") == 1  # the header only
    r.service(now=t0 + 0.6)  # due: everything formatted to the writer thread, one write each file
    assert r.sync()
    rows = np.loadtxt(tmp_path / "joints.csv", delimiter=",", skiprows=1)
    assert rows.shape == (100, 49) and rows[-1, 1] == 399 and rows[-1, 17] == -399
    reader = can.ASCReader if log.endswith(".asc") else can.BLFReader
    got = list(reader(str(tmp_path / log)))  # readable before the writer's stop (as after a kill)
    assert len(got) >= (400 if log.endswith(".asc") else 300)
    r.close()
    r.close()  # idempotent
    got = list(reader(str(tmp_path / log)))
    assert [bytes(m.data) for m in got] == [bytes(_msg(i).data) for i in range(400)]
    assert (tmp_path / "joints.csv").read_text().splitlines()[0].split(",") == list(CSV_HEADER)


def test_trace_is_bounded_and_decimated():
    tr = DecimatedTrace(2, capacity=8)
    for i in range(40):
        tr.add(np.array([i, -i]))
    assert len(tr.rows) <= 8 and tr.seen == 40 and tr.stride == 8
    assert list(tr.rows[:, 0]) == list(range(0, 40, tr.stride))  # evenly spaced, in order


def test_histogram_percentiles_to_the_bin():
    h = Histogram(bin_s=1e-5, max_s=0.01)
    x = np.random.default_rng(0).exponential(0.001, 20000)
    for v in x:
        h.add(float(v))
    for q in (50, 90, 99, 99.9):  # the order statistic (nearest rank), up to its bin's upper edge
        want = np.percentile(x, q, method="inverted_cdf")
        assert 0.0 <= h.percentile(q) - want <= 1.0001e-5, (q, h.percentile(q), want)
    assert h.max == pytest.approx(x.max()) and h.n == 20000 and h.mean == pytest.approx(x.mean())
    assert 0.0 <= h.percentile(100) - x.max() <= 1e-5
    h.add(0.5)  # beyond the bins: the values themselves
    assert h.percentile(100) == 0.5 and h.max == 0.5


def _wait_for_rows(csv: Path, n: int, timeout: float, proc: subprocess.Popen) -> int:
    end = time.monotonic() + timeout
    rows = 0
    while time.monotonic() < end and proc.poll() is None:
        if csv.exists():
            rows = csv.read_text().count("\n") - 1
            if rows >= n:
                return rows
        time.sleep(0.1)
    return rows


def test_kill_9_mid_run_leaves_a_readable_can_log_and_csv(standin_path, tmp_path):
    """The deploy process is killed mid-run: both files read back whole (complete lines), hold all but
    about the last flush, and the simulated hand's process goes away with its parent."""
    run_dir = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-m", "deploy.run", f"planner={standin_path}", "angle=5", "cycles=100",
                          f"hydra.run.dir={run_dir}", "safety.silent_ms=500", "safety.max_gap_ms=300",
                          "safety.overrun_ms=300", "safety.max_latency_ms=80", "safety.latency_probe_s=0.1"],
                         cwd=REPO, env=env, stdout=open(tmp_path / "out.txt", "w"), stderr=subprocess.STDOUT)
    try:
        rows = _wait_for_rows(run_dir / "joints.csv", 600, 90, p)  # about 2 s of the run on disk
        assert p.poll() is None, f"expected the run to go on, it ended: {(tmp_path / 'out.txt').read_text()[-2000:]}"
        assert rows >= 600, f"expected the joint log to grow on disk during the run, got {rows} rows"
        time.sleep(0.7)
        killed_at_rows = (run_dir / "joints.csv").read_text().count("\n") - 1
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    csv = np.loadtxt(run_dir / "joints.csv", delimiter=",", skiprows=1)  # every line complete
    assert csv.ndim == 2 and csv.shape[1] == 49 and csv.shape[0] >= killed_at_rows
    assert np.all(np.diff(csv[:, 0]) > 0)
    msgs = list(can.ASCReader(str(run_dir / "can.asc")))
    assert len(msgs) > 4 * csv.shape[0]  # 4 position frames in and 4 torque frames out per row
    assert {m.arbitration_id for m in msgs} >= {0x080, 0x084, 0x088, 0x08C, 0x180, 0x184, 0x188, 0x18C}
    assert not (run_dir / "summary.json").exists()  # nothing pretends the run ended
    # the hand's process sees its stdin close and stops: no orphan left behind
    m = re.search(r"pid (\d+),", (run_dir / "sim_hand.log").read_text())
    assert m, "expected the hand node to log its pid"
    child = int(m.group(1))
    end = time.monotonic() + 10
    while time.monotonic() < end and _alive(child):
        time.sleep(0.1)
    assert not _alive(child), f"expected the simulated hand's process {child} to stop with its parent"


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _parts(path: Path) -> list[Path]:
    """The file's parts, oldest first (``<stem>.<n><suffix>`` ... ``<stem>.1<suffix>``, then the file)."""
    older = sorted(path.parent.glob(f"{path.stem}.*{path.suffix}"), key=lambda p: -int(p.name.split(".")[-2]))
    return older + [path]


@pytest.mark.parametrize("keep", [None, 2, 0])
def test_rotation_keeps_the_newest_parts_each_with_its_header(tmp_path, keep):
    max_mb = 0.02  # 20 kB: a part every few flushes
    r = RunRecorder(tmp_path, can_log="can.asc", flush_s=0.5, max_file_mb=max_mb, keep_files=keep)
    t0 = time.monotonic()
    n_flush, per_flush = 40, 16  # 16 cycles of 4 frames and one row each per flush
    i = 0
    for k in range(n_flush):
        for _ in range(per_flush):
            for _ in range(4):
                r.on_message_received(_msg(i))
                i += 1
            r.row(i * 0.001, np.full(16, i), np.full(16, -i), np.full(16, 0.5))
        r.service(now=t0 + 0.6 * (k + 1))  # each call due: one write per file, then the size check
    r.close()
    for name, header, lines in (("joints.csv", ",".join(CSV_HEADER), per_flush), ("can.asc", "date ", 4 * per_flush)):
        parts = _parts(tmp_path / name)
        older = len(parts) - 1
        info = r.parts[name]
        assert info["older_parts"] == older
        if keep is not None:
            assert older == keep and info["deleted"] > 0
        else:
            assert info["deleted"] == 0 and older >= 3
        for p in parts:
            text = p.read_text()
            assert text.startswith(header), p.name
            # an older part was closed at the first flush that took it to the cap, not before
            one_flush = lines * max(len(line) + 1 for line in text.splitlines())
            size = p.stat().st_size
            assert size < max_mb * 1e6 + one_flush, (p.name, size)
            assert p == parts[-1] or size >= max_mb * 1e6, (p.name, size)
    # the CSV rows: the kept parts hold one run of consecutive cycles, ending with the last one
    rows = np.concatenate([np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2) for p in _parts(tmp_path / "joints.csv")])
    assert rows[-1, 1] == i and np.all(np.diff(rows[:, 1]) == 4)
    assert (len(rows) == n_flush * per_flush) == (keep is None)
    # the CAN log: every part readable, the timestamps relative to the run's first frame in each
    msgs = [m for p in _parts(tmp_path / "can.asc") for m in can.ASCReader(str(p))]
    stamps = np.array([m.timestamp for m in msgs])
    data = [bytes(m.data) for m in msgs]
    first = i - len(msgs)
    assert data == [bytes(_msg(j).data) for j in range(first, i)]
    assert np.allclose(stamps, [_msg(j).timestamp - _msg(0).timestamp for j in range(first, i)], atol=1e-6)


def test_rotation_settings_are_checked(tmp_path):
    with pytest.raises(ValueError, match="max_file_mb > 0"):
        RunRecorder(tmp_path, max_file_mb=0)
    with pytest.raises(ValueError, match="keep_files an integer >= 0"):
        RunRecorder(tmp_path, max_file_mb=1, keep_files=1.5)
    with pytest.raises(ValueError, match="keep_files an integer >= 0"):
        RunRecorder(tmp_path, max_file_mb=1, keep_files=-1)
    with pytest.raises(ValueError, match="ending in .asc with max_file_mb"):
        RunRecorder(tmp_path, can_log="can.blf", max_file_mb=1)


def test_a_failed_rotation_is_reported_and_the_file_goes_on(tmp_path, monkeypatch):
    import deploy.recorder as rec

    def refuse(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rec.os, "replace", refuse)
    r = RunRecorder(tmp_path, can_log=None, flush_s=0.5, max_file_mb=0.001, keep_files=2)
    t0 = time.monotonic()
    for k in range(6):
        for j in range(10):
            r.row(k * 10 + j, np.full(16, k), np.full(16, j), np.zeros(16))
        r.service(now=t0 + 0.6 * (k + 1))
    r.close()
    assert isinstance(r.write_error, OSError) and r.parts["joints.csv"]["older_parts"] == 0
    lines = (tmp_path / "joints.csv").read_text().splitlines()
    assert lines[0] == ",".join(CSV_HEADER) and lines.count(lines[0]) == 1  # no header in the middle
    assert [float(ln.split(",")[0]) for ln in lines[1:]] == list(range(60))  # every row, in order
    assert list(tmp_path.iterdir()) == [tmp_path / "joints.csv"]
