"""The one way the project writes a file: atomically, durably, with normal permissions.

Every output (data sets, reports, figures, the planner file, ``.fis`` files, the
deploy run's summaries and logs written at the end) goes through
:func:`atomic_write`: the content is written to a temporary file in the target's
folder, flushed to disk, given the permissions a plain ``open`` would give
(``0o666`` less the umask; ``mkstemp`` would leave ``0o600``), and renamed over
the target, so a reader sees the old file or the new one, never half of one; the
folder is synced so the rename survives a crash. On any error the temporary file
is removed and the target is untouched.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

__all__ = ["atomic_write", "write_bytes", "write_json", "write_text"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | Path, write: Callable[[Path], Any]) -> Path:
    """Create ``path`` atomically from ``write(tmp_path)``, which writes the whole file at ``tmp_path``.

    Args:
        path: the target; missing parent folders are created.
        write: called once with the temporary file's path (in the same folder);
            any writer that takes a path works (``torch.save``, ``fig.savefig``,
            ``np.savez``, ``Path.write_text``, ``can.ASCWriter``).

    Returns:
        ``path`` as a Path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory handles
        return path
    try:
        os.fsync(dir_fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(dir_fd)
    return path


def write_text(path: str | Path, text: str) -> Path:
    """``text`` to ``path`` atomically, UTF-8, ``\\n`` line ends."""
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8", newline="\n"))


def write_bytes(path: str | Path, data: bytes) -> Path:
    """``data`` to ``path`` atomically."""
    return atomic_write(path, lambda p: p.write_bytes(data))


def write_json(path: str | Path, obj: Any, **kwargs: Any) -> Path:
    """``obj`` as indented JSON (plus a final newline) to ``path`` atomically; ``kwargs`` go to ``json.dumps``."""
    kwargs.setdefault("indent", 2)
    return write_text(path, json.dumps(obj, **kwargs) + "\n")
