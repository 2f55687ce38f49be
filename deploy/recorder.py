"""Stream a deploy run to disk as it goes: the CAN log and ``joints.csv``.

The loop hands every frame (this object is the transport's ``can.Listener``)
and every cycle's joints to :class:`RunRecorder`, which only queues them.  After
each cycle's torque frames went out, the loop calls :meth:`RunRecorder.service`:
the queued frames go through python-can's own writer (``can.ASCWriter`` for
``.asc``, ``can.BLFWriter`` for ``.blf``), the rows are formatted, and every
``flush_s`` (0.5 s) the text goes to the files in one ``write`` of whole lines
(ASC, CSV) or whole containers (BLF).  A process killed with ``kill -9``
therefore leaves files that end on a complete line and miss at most the last
``flush_s`` of the run.  Memory holds what is pending until the next flush, and
a decimated trace (:class:`deploy.stats.DecimatedTrace`) for the end-of-run plot.

Why not a ``can.Notifier``: it would own ``bus.recv`` in a thread of its own and
add a thread hand-off (and a wait for the GIL) to every position frame of the
3 ms loop; here the formatting runs in the loop thread's idle time after the
torques went out, and the writers are python-can's.

``joints.csv``: ``time_s``, ``q_meas_0..15``, ``q_cmd_0..15`` (rad), ``tau_0..15`` (N·m nominal).

Hours of running: the CAN log and the CSV grow about 1.3 GB an hour together at the hand's
3 ms cycle (README, ``bench_deploy.py --soak``).  ``max_file_mb`` rotates a file once it
holds that much (checked at each flush, so a file may exceed it by one flush of data):
``can.asc`` and ``joints.csv`` are always the newest part, ``can.1.asc`` / ``joints.1.csv``
the one before it, and so on (the numbered names keep the suffix that readers go by);
``keep_files`` bounds how many older parts stay (the oldest is deleted), so the run's
files never take more than ``(keep_files + 1) * max_file_mb`` plus a flush each.  Every
part begins with its file's header (the CSV's column names; the ASC log's ``date`` /
``base`` lines and its ``Begin Triggerblock`` line, so that its timestamps, relative to
the run's first frame, read the same in every part); only the newest ends with python-can's
``End TriggerBlock``, as a killed run's log does.  A BLF log is not rotated: python-can's
BLF writer rewrites its file header at the end, which a finished part could not get.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from pathlib import Path
from typing import Optional, Union

import can
import numpy as np

from .stats import DecimatedTrace

__all__ = ["CSV_HEADER", "RunRecorder", "ChunkFile"]

CSV_HEADER: tuple[str, ...] = (
    ("time_s",) + tuple(f"q_meas_{j}" for j in range(16)) + tuple(f"q_cmd_{j}" for j in range(16))
    + tuple(f"tau_{j}" for j in range(16))
)
_ROW = ",".join(["%.6f"] + ["%.7g"] * 48) + "\n"
_TRIGGERBLOCK = b"Begin Triggerblock"  # the ASC line (with the first frame) the relative timestamps count from


class ChunkFile:
    """A file written in chunks: ``write`` keeps data in memory, :meth:`commit` writes it in one syscall.

    The file-like interface python-can's writers use (``write``, ``flush``, ``tell``,
    ``seek``, ``seekable``, ``close``, ``closed``); ``text`` files take ``str``.
    """

    def __init__(self, path: Union[str, Path], text: bool) -> None:
        self.path = Path(path)
        self.text = text
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pending: list[bytes] = []
        self.pending_bytes = 0
        self.closed = False
        self.header = b""  # what a new part of the file starts with (:meth:`rotate`)
        self.part_bytes = 0  # bytes handed on for the current part (the caller counts)
        self.parts = 0  # older parts on disk: ``<stem>.1<suffix>`` (newest) .. ``<stem>.<parts><suffix>``
        self.deleted = 0  # older parts deleted to keep ``keep`` of them

    def part_path(self, i: int) -> Path:
        """The ``i``-th older part (1: the newest of them)."""
        return self.path.with_name(f"{self.path.stem}.{i}{self.path.suffix}")

    def rotate(self, keep: Optional[int]) -> None:
        """Close the file as its newest older part and start it again with :attr:`header`; keep
        at most ``keep`` older parts (``None``: all).  Called where :meth:`put` is (the writer thread)."""
        os.close(self._fd)
        fresh = False  # the file was moved away (or deleted): start it again
        try:
            n = self.parts + 1  # older parts after this one
            if keep is not None and n > keep:
                (self.path if keep == 0 else self.part_path(keep)).unlink(missing_ok=True)
                self.deleted += 1
                n = keep
            for i in range(min(self.parts, n - 1), 0, -1):
                os.replace(self.part_path(i), self.part_path(i + 1))
            if keep != 0:
                os.replace(self.path, self.part_path(1))
            self.parts = n
            fresh = True
        finally:  # a failed rename (the caller reports it) keeps writing to the file as it is
            flags = os.O_TRUNC if fresh else os.O_APPEND
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | flags, 0o644)
        self.put(self.header)

    def write(self, data: Union[str, bytes]) -> int:
        b = data.encode() if isinstance(data, str) else bytes(data)
        self._pending.append(b)
        self.pending_bytes += len(b)
        return len(data)

    def take(self) -> bytes:
        """What was written since the last :meth:`take` or :meth:`commit` (whole writes), for :meth:`put`."""
        buf = b"".join(self._pending)
        self._pending.clear()
        self.pending_bytes = 0
        return buf

    def put(self, buf: bytes) -> None:
        """``buf`` to the file at its current position (the kernel's page cache)."""
        view = memoryview(buf)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]

    def commit(self) -> None:
        """Everything written so far to the file, now, in one ``write``."""
        if self._pending and not self.closed:
            self.put(self.take())

    def flush(self) -> None:  # python-can calls flush(); data go out at commit()
        pass

    def tell(self) -> int:
        """Bytes on file and pending (python-can asks at its writer's ``stop``, after the writer thread is done)."""
        return os.lseek(self._fd, 0, os.SEEK_CUR) + self.pending_bytes

    def seekable(self) -> bool:
        return True

    def seek(self, pos: int, whence: int = os.SEEK_SET) -> int:
        self.commit()
        return os.lseek(self._fd, pos, whence)

    def close(self) -> None:
        if not self.closed:
            self.commit()
            os.close(self._fd)
            self.closed = True


class RunRecorder(can.Listener):
    """The run's streamed files in ``out_dir``.

    Args:
        out_dir: the run directory (created); ``None``: no files, the trace only.
        can_log: file name of the CAN log: ``*.asc`` (default) or ``*.blf``; ``None``: no CAN log.
        joints_csv: file name of the joint log; ``None``: none.
        flush_s: longest time between two writes to disk.
        trace_rows: rows kept in memory for the plot (decimated beyond).
        max_file_mb: rotate a file once it holds this many MB (module docstring); ``None``: never.
        keep_files: older parts of each file kept when rotating (the oldest deleted); ``None``: all.
    """

    def __init__(self, out_dir: Union[str, Path, None], can_log: str | None = "can.asc", joints_csv: str | None = "joints.csv",
                 flush_s: float = 0.5, trace_rows: int = 20_000, max_file_mb: float | None = None,
                 keep_files: int | None = None) -> None:
        if not 0 < flush_s <= 1.0:
            raise ValueError(f"expected 0 < flush_s <= 1 s (a killed run keeps all but the last flush), got {flush_s}")
        if max_file_mb is not None and not float(max_file_mb) > 0:
            raise ValueError(f"expected max_file_mb > 0 (MB) or None (no rotation), got {max_file_mb!r}")
        if keep_files is not None and (isinstance(keep_files, bool) or int(keep_files) != keep_files or keep_files < 0):
            raise ValueError(f"expected keep_files an integer >= 0 (older parts kept) or None (all), got {keep_files!r}")
        if max_file_mb is not None and can_log is not None and out_dir is not None and can_log.lower().endswith(".blf"):
            raise ValueError(f"expected a CAN log ending in .asc with max_file_mb (a BLF log is not rotated: its "
                             f"writer rewrites the file header at the end), got {can_log!r}")
        self.max_file_bytes = None if max_file_mb is None else int(float(max_file_mb) * 1e6)
        self.keep_files = None if keep_files is None else int(keep_files)
        self.out = None if out_dir is None else Path(out_dir)
        if self.out is None:
            can_log = joints_csv = None
        else:
            self.out.mkdir(parents=True, exist_ok=True)
        self.flush_s = float(flush_s)
        self._frames: list[can.Message] = []
        self._rows: list[tuple] = []
        self._writer: can.io.generic.MessageWriter | None = None
        self._can_file: ChunkFile | None = None
        self.can_path: Path | None = None
        if can_log is not None:
            self.can_path = self.out / can_log  # type: ignore[operator]
            suffix = self.can_path.suffix.lower()
            if suffix == ".asc":
                self._can_file = ChunkFile(self.can_path, text=True)
                self._writer = can.ASCWriter(self._can_file)
            elif suffix == ".blf":
                self._can_file = ChunkFile(self.can_path, text=False)
                # small containers (about 10 cycles of frames) so that a container is
                # complete, and committed, within one flush interval
                self._writer = can.BLFWriter(self._can_file, max_container_size=4096)
            else:
                raise ValueError(f"expected a CAN log name ending in .asc or .blf, got {can_log!r}")
        self.csv_path: Path | None = None
        self._csv: ChunkFile | None = None
        if joints_csv is not None:
            self.csv_path = self.out / joints_csv  # type: ignore[operator]
            self._csv = ChunkFile(self.csv_path, text=True)
            self._csv.write(",".join(CSV_HEADER) + "\n")
        self.trace = DecimatedTrace(49, trace_rows)
        self.frames = 0
        self.rows = 0
        self.max_commit_s = 0.0  # longest write to disk (the kernel may throttle a writer)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self.write_error: BaseException | None = None
        self._last_commit = time.monotonic()
        self._closed = False
        for f in (self._can_file, self._csv):  # the headers, now (and what a new part starts with)
            if f is not None:
                f.header = f.take()
                f.put(f.header)
                f.part_bytes = len(f.header)

    # -- input (cheap: called in the loop's cycle) --------------------------------------

    def on_message_received(self, msg: can.Message) -> None:
        if not self._closed:
            self._frames.append(msg)

    def row(self, t: float, q: np.ndarray, cmd: np.ndarray, tau: np.ndarray) -> None:
        """One cycle: t (s since the first cycle); q, cmd, tau: (16,)."""
        if not self._closed:
            self._rows.append((t, q.copy(), cmd.copy(), tau.copy()))

    # -- output (in the loop's idle time) ---------------------------------------------

    def service(self, now: float | None = None) -> None:
        """Format what is queued; write to disk when ``flush_s`` passed since the last write."""
        if self._closed:
            return
        self._format()
        now = time.monotonic() if now is None else now
        if now - self._last_commit >= self.flush_s:
            self.commit(now)

    def _format(self) -> None:
        if self._frames:
            frames, self._frames = self._frames, []
            if self._writer is not None:
                for msg in frames:
                    msg.channel = None  # one bus: the writer's channel 1, not the interface's handle
                    self._writer.on_message_received(msg)
            self.frames += len(frames)
        if self._rows:
            rows, self._rows = self._rows, []
            for t, q, c, tau in rows:
                r = np.concatenate(([t], q, c, tau))  # (49,)
                self.trace.add(r)
                if self._csv is not None:
                    self._csv.write(_ROW % tuple(r.tolist()))
            self.rows += len(rows)

    def commit(self, now: float | None = None) -> None:
        """Hand everything formatted so far to the writer thread (started on the first call)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._write_loop, name="run-files", daemon=True)
            self._thread.start()
        for f in (self._can_file, self._csv):
            if f is not None and f.pending_bytes:
                buf = f.take()
                if f is self._can_file and f.text and _TRIGGERBLOCK not in f.header:
                    self._asc_header(buf)
                self._queue.put((f, buf))
                f.part_bytes += len(buf)
                if self.max_file_bytes is not None and f.part_bytes >= self.max_file_bytes:
                    self._queue.put((f, None))  # rotate, after the data before it
                    f.part_bytes = len(f.header)
        self._last_commit = time.monotonic() if now is None else now

    def _asc_header(self, buf: bytes) -> None:
        """Add the ASC log's ``Begin Triggerblock`` line (written with the first frame) to what a new
        part starts with: the timestamps are relative to it."""
        i = buf.find(_TRIGGERBLOCK)
        if i >= 0:
            self._can_file.header += buf[i:buf.find(b"\n", i) + 1]

    @property
    def parts(self) -> dict:
        """Older parts on disk and parts deleted, per file name (rotation; zeros without it)."""
        return {f.path.name: {"older_parts": f.parts, "deleted": f.deleted}
                for f in (self._can_file, self._csv) if f is not None}

    def _write_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if isinstance(item, threading.Event):  # sync(): everything before it is written
                item.set()
                continue
            f, buf = item
            t = time.perf_counter()
            try:
                if buf is None:
                    f.rotate(self.keep_files)
                else:
                    f.put(buf)
            except OSError as err:  # a full disk: said at the end, the run goes on
                self.write_error = err
            self.max_commit_s = max(self.max_commit_s, time.perf_counter() - t)

    def sync(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything handed to the writer thread is on file; False at the timeout."""
        if self._thread is None:
            return True
        done = threading.Event()
        self._queue.put(done)
        return done.wait(timeout_s)

    def _drain(self) -> None:
        """Wait until the writer thread wrote everything handed to it, and stop it."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None

    def close(self) -> None:
        """Format and write what is left, finish the CAN log (its writer's ``stop``) and close; idempotent."""
        if self._closed:
            return
        self._format()
        self._closed = True
        self._drain()
        if self._writer is not None:
            self._writer.stop()  # closes its ChunkFile, which commits
        if self._csv is not None:
            self._csv.close()

    def stop(self) -> None:  # can.Listener
        self.close()
