"""The native training kernel: plain C for the common bank, built at first use and cached.

:mod:`anfis_torch.fused` runs the two passes of a hybrid epoch as ~70 small torch ops per
chunk; on the paper's workload their per-op overhead and broadcasting, not arithmetic, set
the time.  ``native_epoch.c`` (with ``native_epoch.inc``, shipped beside this module) does the
same arithmetic sample by sample in one C loop per pass, for the common case: gbell MFs on a
full grid with the same number of MFs on every input, product T-norm, order 0 or 1, float32
or float64 on the CPU (:func:`supports_native`).  Everything else stays on the torch kernel.

Build.  The first use in a process compiles the source with the system C compiler (``$CC``,
else ``cc``, else ``gcc``; flags :data:`FLAGS`; ``exp``/``log`` of its own in both types, inlined
and vectorised, linked against nothing but libm) into
``$ANFIS_CACHE`` (default ``$XDG_CACHE_HOME/anfis_torch/native``, i.e.
``~/.cache/anfis_torch/native``) under a name hashed from the sources, the flags, the
compiler's version and the CPU's flags; later processes load that file (milliseconds).  The
build writes a temporary file in the same folder and renames it into place (``os.replace``),
so two processes building at once each install a complete library and a reader never sees
half a file; a cached file that fails to load is rebuilt.

Threads.  :mod:`anfis_torch.fused` splits each pass into ``torch.get_num_threads()`` runs of
systems, called in parallel (ctypes releases the GIL; a small pool of Python threads): the C
code treats every system on its own, so the results are those of one call to the bit.

Fallback.  ``ANFIS_NATIVE=0`` (or ``false``/``off``/``no``), no compiler, a failed build or a
library that does not load: :func:`load` returns ``None`` and the caller uses the torch
kernel.  The reason is logged once per process (a ``RuntimeWarning`` for a failure, an
``INFO`` log line for the switch) and kept in :func:`unavailable_reason`.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import torch

__all__ = ["FLAGS", "LIBS", "NativeLibrary", "bind_passes", "load", "unavailable_reason", "cache_dir", "compiler", "supports_native"]

log = logging.getLogger(__name__)

#: the C sources (package data), hashed into the library's name
SOURCES = ("native_epoch.c", "native_epoch.inc")
#: compiler flags; no -ffast-math: inf and nan keep their IEEE meaning (an input far from every
#: MF overflows e^z to inf, which must give a zero grade)
FLAGS = ["-O2", "-ftree-vectorize", "-fvect-cost-model=dynamic", "-march=native", "-mprefer-vector-width=512", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared", "-std=c11"]
#: what the library links against (its exp and log are its own)
LIBS = ["-lm"]
#: the interface version the source reports (``anfis_native_version``)
VERSION = 6
_OFF = ("0", "false", "off", "no")


@dataclass
class NativeLibrary:
    """A loaded kernel library.

    Attributes: ``lib`` (the ``ctypes.CDLL``), ``path`` (the cached ``.so``), ``seconds`` (time
    to build or load it in this process), ``built`` (whether this process compiled it).
    """

    lib: ctypes.CDLL
    path: Path
    seconds: float
    built: bool

    def block(self, dtype: torch.dtype) -> int:
        """Samples per block of the C code in ``dtype`` (the layout of what pass 1 keeps for pass 2)."""
        return int(self.lib.anfis_native_block(torch.empty((), dtype=dtype).element_size()))

    def gram(self, dtype: torch.dtype):
        return self._fn("anfis_gram", dtype)

    def backward(self, dtype: torch.dtype):
        return self._fn("anfis_backward", dtype)

    def _fn(self, name: str, dtype: torch.dtype):
        return getattr(self.lib, f"{name}_{'f32' if dtype == torch.float32 else 'f64'}")


_lock = threading.Lock()
_loaded: Dict[Tuple[str, str], Union[NativeLibrary, str]] = {}
_reported: set = set()
_last_reason: List[Optional[str]] = [None]


def cache_dir() -> Path:
    """Where built libraries live: ``$ANFIS_CACHE``, else ``$XDG_CACHE_HOME/anfis_torch/native``
    (``~/.cache/anfis_torch/native``)."""
    if os.environ.get("ANFIS_CACHE"):
        return Path(os.environ["ANFIS_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "anfis_torch" / "native"


def compiler() -> Optional[str]:
    """The C compiler: ``$CC``, else ``cc``, else ``gcc`` on the ``PATH`` (``None``: none found)."""
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def supports_native(model) -> bool:
    """Whether ``model`` is the common bank the C kernel covers: gbell MFs on a full grid with
    the same MF count on every input, product T-norm, order 0 or 1, float32 or float64 on the
    CPU (the library itself may still be unavailable: :func:`load`)."""
    from .membership import GBellMF
    from .rules import GridRules

    theta = model.consequent.theta
    return (isinstance(model.membership, GBellMF) and isinstance(model.rules, GridRules)
            and model.rules.uniform and not model.membership.padded and model.rules.tnorm == "prod"
            and model.order in (0, 1) and theta.device.type == "cpu"
            and theta.dtype in (torch.float32, torch.float64))


def unavailable_reason() -> Optional[str]:
    """Why the last :func:`load` gave ``None`` (``None`` when it gave a library)."""
    return _last_reason[0]


def _cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return line.strip()
    except OSError:
        pass
    import platform

    return platform.machine() + platform.processor()


def _source_dir() -> Path:
    return Path(__file__).resolve().parent


def _report(reason: str, failure: bool) -> None:
    if reason in _reported:
        return
    _reported.add(reason)
    msg = f"anfis_torch: native training kernel off ({reason}); using the torch kernel"
    if failure:
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
    else:
        log.info(msg)


def load() -> Optional[NativeLibrary]:
    """The kernel library (built or loaded once per process and compiler), or ``None`` with the
    reason reported once (see the module docstring)."""
    if os.environ.get("ANFIS_NATIVE", "1").strip().lower() in _OFF:
        reason = f"ANFIS_NATIVE={os.environ['ANFIS_NATIVE']}"
        _last_reason[0] = reason
        _report(reason, failure=False)
        return None
    cc = compiler()
    key = (cc or "", str(cache_dir()))
    with _lock:
        got = _loaded.get(key)
        if got is None:
            try:
                got = _build_or_load(cc)
            except _Unavailable as e:
                got = str(e)
            _loaded[key] = got
    if isinstance(got, str):
        _last_reason[0] = got
        _report(got, failure=True)
        return None
    _last_reason[0] = None
    return got


class _Unavailable(Exception):
    pass


def _run(cmd: List[str], timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def _build_or_load(cc: Optional[str]) -> NativeLibrary:
    t0 = time.perf_counter()
    if not cc:
        raise _Unavailable("no C compiler: set CC or install cc/gcc")
    try:
        ver = _run([cc, "--version"], timeout=30)
    except (OSError, subprocess.SubprocessError) as e:
        raise _Unavailable(f"compiler {cc!r} did not run: {e}") from None
    if ver.returncode != 0:
        raise _Unavailable(f"compiler {cc!r} --version exited with {ver.returncode}")
    src = _source_dir()
    try:
        texts = [(src / name).read_bytes() for name in SOURCES]
    except OSError as e:
        raise _Unavailable(f"C source missing: {e}") from None
    digest = hashlib.sha256()
    for part in texts + [" ".join(FLAGS + LIBS).encode(), ver.stdout.encode(), _cpu_flags().encode()]:
        digest.update(part)
        digest.update(b"\0")
    name = f"anfis_epoch_v{VERSION}_{digest.hexdigest()[:20]}"
    folder = cache_dir()
    path = folder / f"{name}.so"
    if path.exists():
        try:
            return NativeLibrary(_open(path), path, time.perf_counter() - t0, False)
        except OSError as e:
            log.info("anfis_torch: cached native kernel %s did not load (%s); rebuilding", path, e)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _Unavailable(f"cache folder {folder} not writable: {e}") from None
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".so.tmp", dir=folder)
    os.close(fd)
    try:
        cmd = [cc, *FLAGS, str(src / SOURCES[0]), "-o", tmp, *LIBS]
        try:
            res = _run(cmd)
        except (OSError, subprocess.SubprocessError) as e:
            raise _Unavailable(f"build with {cc!r} failed: {e}") from None
        if res.returncode != 0:
            last = (res.stderr.strip().splitlines() or [f"exit status {res.returncode}"])[-1]
            raise _Unavailable(f"build with {cc!r} failed: {last}")
        os.replace(tmp, path)  # atomic: a reader sees the old file or the whole new one
        try:
            return NativeLibrary(_open(path), path, time.perf_counter() - t0, True)
        except OSError as e:
            raise _Unavailable(f"build with {cc!r} failed: built but did not load: {e}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def bind_passes(lib: ctypes.CDLL) -> ctypes.CDLL:
    """Declare the two passes' signatures (and the block size's) on a loaded kernel library; the
    same since interface version 5, so an older tree's build binds too (``bench_train --against``)."""
    i, lg, p = ctypes.c_int, ctypes.c_long, ctypes.c_void_p
    lib.anfis_native_block.argtypes = [i]
    for t in ("f32", "f64"):
        g = getattr(lib, f"anfis_gram_{t}")
        g.argtypes = [i, i, i, i, lg] + [p] * 7 + [i, p, p]
        g.restype = i
        b = getattr(lib, f"anfis_backward_{t}")
        b.argtypes = [i, i, i, i, lg] + [p] * 7 + [i, p, p, p, p]
        b.restype = i
    return lib


def _open(path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    if lib.anfis_native_version() != VERSION:
        raise OSError(f"expected interface version {VERSION}, got {lib.anfis_native_version()}")
    bind_passes(lib)
    lib.anfis_math.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long]
    lib.anfis_math.restype = None  # the kernel's own exp / log, for the tests
    return lib
