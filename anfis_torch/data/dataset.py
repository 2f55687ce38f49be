"""The rotation data set: samples, the per-sequence table, checks, atomic .npz IO, CSV export, splits.

A sample is one accepted planner step: object, sequence, axis (0, 1, 2 for X, Y,
Z), sense (+1 / -1), step k, angle theta_k (deg, of P_k relative to the initial
grasp), P_k (F, 3), P_k+1 (F, 3), Q_k (F, J), Q_k+1 (F, J). Each sequence (one
initial grasp of one object, one axis) has two runs, forward (sense +1) and
backward (sense -1), both starting at the initial grasp.

Data are checked on the way in (:meth:`Dataset.validate`, run by
:meth:`Dataset.load` and after generation): finite values, ids and codes in
range, joints inside the URDF limits, fingertips inside the hand's reach, and
``FK(Q_k) = P_k``, ``FK(Q_k+1) = P_k+1`` to a tolerance; a bad data set is
refused with :class:`DatasetValueError`, naming the first bad sample and how
many there are.  Files carry a checksum of their arrays (``__checksum__``):
a file changed after it was written is refused (:class:`DatasetFormatError`),
and a cached one is made again (:func:`anfis_torch.training.cached_dataset`).

Shapes: N samples, S sequences, F fingers, J joints.
"""

from __future__ import annotations

import hashlib
import json
import logging
import zipfile
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch

from ..geometry import AXES
from ..io import atomic_write, write_json, write_text
from ..hand import FINGERS
from ..planning.analytical import StopReason
from ..planning.contact import Objects
from .objects import DEFAULT_OBJECTS, ObjectSpec, is_extra_object

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "Dataset",
    "DatasetFormatError",
    "DatasetValueError",
    "FK_TOL_M",
    "InitialGrasps",
    "SENSES",
    "load_dataset",
    "split_leave_one_object_out",
]

SCHEMA = "anfis-torch/allegro-rotations"
SCHEMA_VERSION = 2  # 2: per-sample contact normals n_k
#: Run order along the last axis of the per-sequence arrays.
SENSES: tuple[int, int] = (1, -1)
N_F, N_J = len(FINGERS), 4

_SAMPLE_INT = ("object", "sequence", "axis", "sense", "step")
_SAMPLE_FLOAT = {
    "angle": (), "p_k": (N_F, 3), "p_next": (N_F, 3), "q_k": (N_F, N_J), "q_next": (N_F, N_J), "n_k": (N_F, 3),
}
_SEQ = {
    "seq_object": ((), np.int64),
    "seq_axis": ((), np.int64),
    "seq_p0": ((N_F, 3), np.float64),
    "seq_q0": ((N_F, N_J), np.float64),
    "seq_centre": ((3,), np.float64),
    "seq_rot": ((3, 3), np.float64),
    "seq_steps": ((2,), np.int64),
    "seq_reason": ((2,), np.int64),
}


log = logging.getLogger(__name__)

#: FK(Q) = P tolerance of :meth:`Dataset.validate` (m): the analytical planner's IK tolerance.
FK_TOL_M = 1e-4
#: Joint values beyond the URDF limits by more than this are refused (rad).
_LIMIT_TOL = 0.05
#: Fingertips further from the palm origin than this are not the hand's (m).
_REACH_M = 0.5


class DatasetFormatError(ValueError):
    """A file is not a readable data set of this schema (or was changed after it was written)."""


class DatasetValueError(DatasetFormatError):
    """A data set whose values are wrong: not finite, out of range, or ``FK(q) != p``."""


@dataclass(frozen=True)
class InitialGrasps:
    """Initial grasps of the sequences of one object.

    Attributes:
        sequence: (S,) sequence ids; axis: (S,) axis index; p0: (S, F, 3) tips; q0: (S, F, J) joints;
        steps: (S, 2) accepted steps of the forward / backward run; reason: (S, 2) StopReason codes;
        centre: (S, 3), rot: (S, 3, 3) the object's pose at the start (palm frame);
        spec: the object.
    """

    sequence: np.ndarray
    axis: np.ndarray
    p0: np.ndarray
    q0: np.ndarray
    steps: np.ndarray
    reason: np.ndarray
    centre: np.ndarray
    rot: np.ndarray
    spec: ObjectSpec

    def objects(self, index=slice(None)) -> Objects:
        """The held objects of the (selected) sequences at their start poses, as the planners take them."""
        return self.spec.objects(torch.as_tensor(self.centre[index]), torch.as_tensor(self.rot[index]))


@dataclass
class Dataset:
    """Samples (N rows) plus the per-sequence table (S rows) and metadata.

    Attributes:
        object, sequence, axis, sense, step: (N,) int64.
        angle: (N,) float64 theta_k in degrees.
        p_k, p_next: (N, F, 3) tip positions (m, palm frame); q_k, q_next: (N, F, J) joints (rad).
        n_k: (N, F, 3) outward unit normals of the object where each fingertip touches it at P_k.
        object_names: names indexed by ``object``.
        seq_object, seq_axis: (S,) int64; seq_p0: (S, F, 3); seq_q0: (S, F, J);
        seq_centre: (S, 3) object centre; seq_rot: (S, 3, 3) object orientation;
        seq_steps, seq_reason: (S, 2) accepted steps and StopReason per run (sense +1, -1).
        metadata: JSON-serialisable dict (settings, seed, versions, counts, cleaning).
    """

    object: np.ndarray
    sequence: np.ndarray
    axis: np.ndarray
    sense: np.ndarray
    step: np.ndarray
    angle: np.ndarray
    p_k: np.ndarray
    p_next: np.ndarray
    q_k: np.ndarray
    q_next: np.ndarray
    n_k: np.ndarray
    object_names: tuple[str, ...]
    seq_object: np.ndarray
    seq_axis: np.ndarray
    seq_p0: np.ndarray
    seq_q0: np.ndarray
    seq_centre: np.ndarray
    seq_rot: np.ndarray
    seq_steps: np.ndarray
    seq_reason: np.ndarray
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.object_names = tuple(self.object_names)
        n = len(self.object)
        for name in _SAMPLE_INT:
            arr = np.asarray(getattr(self, name))
            if arr.shape != (n,) or not np.issubdtype(arr.dtype, np.integer):
                raise ValueError(f"expected {name} as ({n},) integers, got {arr.shape} {arr.dtype}")
            setattr(self, name, arr.astype(np.int64, copy=False))
        for name, tail in _SAMPLE_FLOAT.items():
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (n, *tail):
                raise ValueError(f"expected {name} of shape {(n, *tail)}, got {arr.shape}")
            setattr(self, name, arr)
        s = len(self.seq_object)
        for name, (tail, dtype) in _SEQ.items():
            arr = np.asarray(getattr(self, name))
            if arr.shape != (s, *tail):
                raise ValueError(f"expected {name} of shape {(s, *tail)}, got {arr.shape}")
            setattr(self, name, arr.astype(dtype, copy=False))
        if n and (self.object.min() < 0 or self.object.max() >= len(self.object_names)):
            raise ValueError(f"expected object ids in [0, {len(self.object_names)}), got {self.object.min()}..{self.object.max()}")

    # ------------------------------------------------------------------ basics
    def __len__(self) -> int:
        return len(self.object)

    @property
    def n_sequences(self) -> int:
        return len(self.seq_object)

    def object_id(self, obj: str | int) -> int:
        """Object index from a name or an index (checked)."""
        if isinstance(obj, str):
            if obj not in self.object_names:
                raise KeyError(f"expected an object in {self.object_names}, got {obj!r}")
            return self.object_names.index(obj)
        if not 0 <= int(obj) < len(self.object_names):
            raise KeyError(f"expected an object index in [0, {len(self.object_names)}), got {obj}")
        return int(obj)

    def subset(self, rows: np.ndarray) -> "Dataset":
        """Samples selected by a boolean mask or an index array (the sequence table is kept whole)."""
        kw = {name: getattr(self, name)[rows] for name in (*_SAMPLE_INT, *_SAMPLE_FLOAT)}
        return replace(self, **kw, metadata=dict(self.metadata))

    def runs(self) -> list[np.ndarray]:
        """Row indices of every run (sequence, sense), each in step order."""
        key = self.sequence * 2 + (self.sense < 0)
        order = np.lexsort((self.step, key))
        bounds = np.flatnonzero(np.diff(key[order])) + 1
        return [r for r in np.split(order, bounds) if len(r)]

    def initial_grasps(self, obj: str | int) -> InitialGrasps:
        """Initial grasps of every sequence of one object (also of runs with no accepted step)."""
        oid = self.object_id(obj)
        sel = np.flatnonzero(self.seq_object == oid)
        return InitialGrasps(
            sequence=sel, axis=self.seq_axis[sel], p0=self.seq_p0[sel], q0=self.seq_q0[sel],
            steps=self.seq_steps[sel], reason=self.seq_reason[sel], centre=self.seq_centre[sel],
            rot=self.seq_rot[sel], spec=self.object_spec(oid),
        )  # fmt: skip

    def object_spec(self, obj: str | int) -> ObjectSpec:
        """The object as the generator described it (metadata), else the default object of that name."""
        name = self.object_names[self.object_id(obj)]
        for spec in [*self.metadata.get("settings", {}).get("objects", []), *self.metadata.get("extra_objects", [])]:
            if spec.get("name") == name:
                return ObjectSpec(spec["name"], spec["shape"], tuple(spec["size"]), tuple(spec["centre"]), tuple(spec["rpy"]))
        for spec in DEFAULT_OBJECTS:
            if spec.name == name:
                return spec
        raise KeyError(f"expected the object {name!r} in the data set's metadata or among the defaults, found neither")

    def counts(self) -> dict:
        """Sample counts per object, axis and sense, and each run's stop reason."""
        out: dict = {"total": int(len(self)), "per_object": {}, "per_axis": {}, "runs": []}
        for oid, name in enumerate(self.object_names):
            out["per_object"][name] = int((self.object == oid).sum())
        for a, name in enumerate(AXES):
            out["per_axis"][name] = int((self.axis == a).sum())
        step_deg = float(self.metadata.get("settings", {}).get("planner", {}).get("step_deg", 0.5))
        for s in range(self.n_sequences):
            for i, sense in enumerate(SENSES):
                out["runs"].append(
                    {
                        "sequence": s,
                        "object": self.object_names[self.seq_object[s]],
                        "axis": AXES[self.seq_axis[s]],
                        "sense": sense,
                        "samples": int(((self.sequence == s) & (self.sense == sense)).sum()),
                        "steps": int(self.seq_steps[s, i]),
                        "angle_deg": float(self.seq_steps[s, i] * step_deg),
                        "stop_reason": StopReason(int(self.seq_reason[s, i])).label,
                    }
                )
        return out

    def rotation_table(self) -> str:
        """Markdown table of the rotation reached (deg, max and mean over sequences) per object, axis, sense."""
        step_deg = float(self.metadata.get("settings", {}).get("planner", {}).get("step_deg", 0.5))
        cols = [(a, i) for a in range(3) for i in range(2)]
        head = "| object | " + " | ".join(f"{AXES[a]}{'+' if SENSES[i] > 0 else '-'} max / mean" for a, i in cols) + " |"
        lines = [head, "|---" * (len(cols) + 1) + "|"]
        for oid, name in enumerate(self.object_names):
            cells = []
            for a, i in cols:
                sel = (self.seq_object == oid) & (self.seq_axis == a)
                ang = self.seq_steps[sel, i] * step_deg
                cells.append(f"{ang.max():.1f} / {ang.mean():.1f}" if len(ang) else "-")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    # ------------------------------------------------------------------ checks
    def validate(self, hand=None, fk_tol: float = FK_TOL_M, source: str = "data set") -> "Dataset":
        """Check the values; raise :class:`DatasetValueError` naming the first bad sample.  Returns self.

        Finite floats everywhere; axis in 0..2, sense +-1, step >= 0, sequence ids and
        stop reasons in range; joints within the URDF limits +- 0.05 rad; fingertips
        within 0.5 m of the palm; ``|FK(Q_k) - P_k|`` and ``|FK(Q_k+1) - P_k+1|`` at
        most ``fk_tol`` m per fingertip (``hand``: an :class:`~anfis_torch.hand.AllegroHand`,
        made once when not given).  A data set whose metadata record a box-whisker
        cleaning that replaced values gets a warning instead of an error for FK: the
        replacement breaks ``FK(q) = p`` in those rows (see the README).
        """
        n, s = len(self), self.n_sequences
        for name in (*_SAMPLE_FLOAT, *(k for k, (_, dt) in _SEQ.items() if dt == np.float64)):
            arr = getattr(self, name)
            bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(1)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                what = "sample" if name in _SAMPLE_FLOAT else "sequence"
                raise DatasetValueError(f"{source}: expected finite {name}, got NaN/inf in {int(bad.sum())} {what}s "
                                        f"(first: {what} {i}: {_row(arr[i])})")
        codes = {
            "axis": (self.axis, {0, 1, 2}), "sense": (self.sense, {1, -1}), "seq_axis": (self.seq_axis, {0, 1, 2}),
            "seq_reason": (self.seq_reason.reshape(-1), {int(r) for r in StopReason}),
        }
        for name, (arr, allowed) in codes.items():
            bad = ~np.isin(arr, sorted(allowed))
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise DatasetValueError(f"{source}: expected {name} in {sorted(allowed)}, got {arr[i]} "
                                        f"({int(bad.sum())} values, first at {i})")
        for name, arr, hi in (("step", self.step, None), ("sequence", self.sequence, s), ("seq_steps", self.seq_steps, None),
                              ("seq_object", self.seq_object, len(self.object_names))):
            bad = (arr < 0) | (False if hi is None else arr >= hi)
            if np.any(bad):
                i = int(np.flatnonzero(np.reshape(bad, -1))[0])
                rng = "[0, inf)" if hi is None else f"[0, {hi})"
                raise DatasetValueError(f"{source}: expected {name} in {rng}, got {np.reshape(arr, -1)[i]} at {i}")
        hand = hand if hand is not None else _hand()
        lo = hand.lower_f.numpy() - _LIMIT_TOL  # (F, J)
        hi_q = hand.upper_f.numpy() + _LIMIT_TOL
        for name in ("q_k", "q_next", "seq_q0"):
            q = getattr(self, name)
            bad = (q < lo) | (q > hi_q)  # (N, F, J)
            if bad.any():
                i, f, j = (int(v) for v in np.argwhere(bad)[0])
                raise DatasetValueError(
                    f"{source}: expected {name} within the URDF joint limits +- {_LIMIT_TOL} rad, got "
                    f"{q[i, f, j]:.6g} rad at {'sample' if name != 'seq_q0' else 'sequence'} {i} ({FINGERS[f]} joint "
                    f"{j + 1}, limits [{lo[f, j] + _LIMIT_TOL:.3f}, {hi_q[f, j] - _LIMIT_TOL:.3f}]); "
                    f"{int(bad.any((1, 2)).sum())} rows out of range")
        for name in ("p_k", "p_next", "seq_p0"):
            p = getattr(self, name)
            d = np.linalg.norm(p, axis=-1)  # (N, F)
            bad = d > _REACH_M
            if bad.any():
                i, f = (int(v) for v in np.argwhere(bad)[0])
                raise DatasetValueError(
                    f"{source}: expected {name} within {_REACH_M} m of the palm (the hand's reach), got "
                    f"{_row(p[i, f])} m at {'sample' if name != 'seq_p0' else 'sequence'} {i} ({FINGERS[f]}); "
                    f"{int(bad.any(1).sum())} rows out of reach")
        if n:
            import torch

            replaced = (self.metadata.get("cleaning") or {}).get("replaced", 0) or 0
            cleaned = (sum(replaced.values()) if isinstance(replaced, dict) else int(replaced)) > 0
            for qn, pn in (("q_k", "p_k"), ("q_next", "p_next")):
                tips = hand.fingertips_f(torch.from_numpy(getattr(self, qn))).numpy()  # (N, F, 3)
                err = np.linalg.norm(tips - getattr(self, pn), axis=-1)  # (N, F)
                bad = err > fk_tol
                if bad.any():
                    i, f = (int(v) for v in np.argwhere(bad)[0])
                    msg = (f"{source}: expected FK({qn}) = {pn} within {fk_tol * 1e3:g} mm, got {err[i, f] * 1e3:.4g} mm "
                           f"at sample {i} ({FINGERS[f]}); {int(bad.any(1).sum())} samples, largest "
                           f"{err.max() * 1e3:.4g} mm")
                    if not cleaned:
                        raise DatasetValueError(msg)
                    log.warning("%s (the box-whisker cleaning replaced values; see the README)", msg)
        return self

    def checksum(self) -> str:
        """sha256 over every array (name, dtype, shape, bytes, in name order) and the object names."""
        h = hashlib.sha256()
        for f in sorted(fields(self), key=lambda f: f.name):
            if f.name in ("object_names", "metadata"):
                continue
            a = np.ascontiguousarray(getattr(self, f.name))
            h.update(f"{f.name}|{a.dtype.str}|{a.shape}|".encode())
            h.update(a.tobytes())
        h.update("|".join(self.object_names).encode())
        return h.hexdigest()

    # ------------------------------------------------------------------ IO
    def save(self, path: str | Path) -> Path:
        """Write ``path`` (.npz, metadata embedded) and ``path`` with suffix .json, each atomically."""
        path = Path(path)
        if path.suffix != ".npz":
            raise ValueError(f"expected a .npz path, got {path}")
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(self.metadata)
        meta["schema"] = SCHEMA
        meta["schema_version"] = SCHEMA_VERSION
        meta["object_names"] = list(self.object_names)
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("object_names", "metadata")}
        arrays["__schema__"] = np.array(f"{SCHEMA}@{SCHEMA_VERSION}")
        arrays["__meta__"] = np.array(json.dumps(meta, sort_keys=True))
        arrays["__checksum__"] = np.array(self.checksum())

        def write_npz(tmp: Path) -> None:
            with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a bare name
                np.savez_compressed(f, **arrays)

        atomic_write(path, write_npz)
        write_json(path.with_suffix(".json"), meta, sort_keys=True)
        return path

    @classmethod
    def load(cls, path: str | Path, validate: bool = True, require_checksum: bool = False) -> "Dataset":
        """Read a file written by :meth:`save`: schema, checksum, then :meth:`validate`.

        ``require_checksum``: refuse a file without one (the cache does; files of older
        versions have none and are accepted otherwise).

        Raises:
            FileNotFoundError: no such file.
            DatasetFormatError: truncated, foreign, changed after writing, or inconsistent file.
            DatasetValueError: values that fail :meth:`validate`.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"expected a data set file at {path}, found none")
        with open(path, "rb") as fh:
            head = fh.read(4)
        if head != b"PK\x03\x04":  # not a zip archive: say so (np.load would try other formats)
            raise DatasetFormatError(
                f"{path}: expected an anfis-torch data set (.npz, a zip archive written by "
                f"`python -m anfis_torch.data.generate`), got a file that starts with {head!r}"
                + (" (empty)" if not head else "")
            )
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
            reason = "an array holds Python objects" if "pickle" in str(exc) else f"{type(exc).__name__}: {exc}"
            raise DatasetFormatError(
                f"{path}: expected an anfis-torch data set (.npz), got an unreadable file "
                f"(truncated or not an npz: {reason})"
            ) from None
        tag = str(data.get("__schema__", ""))
        if tag != f"{SCHEMA}@{SCHEMA_VERSION}":
            raise DatasetFormatError(f"{path}: expected schema {SCHEMA}@{SCHEMA_VERSION}, got {tag or 'no schema tag'}")
        names = [f.name for f in fields(cls) if f.name not in ("object_names", "metadata")]
        missing = sorted(set(names) - set(data))
        if missing:
            raise DatasetFormatError(f"{path}: expected arrays {names}, missing {missing}")
        try:
            meta = json.loads(str(data["__meta__"]))
            ds = cls(**{k: data[k] for k in names}, object_names=tuple(meta["object_names"]), metadata=meta)
        except (KeyError, json.JSONDecodeError, ValueError) as exc:
            raise DatasetFormatError(f"{path}: inconsistent data set: {exc}") from exc
        stored = str(data["__checksum__"]) if "__checksum__" in data else None
        if stored is None and require_checksum:
            raise DatasetFormatError(f"{path}: expected a checksum (__checksum__), got a file without one")
        if stored is not None and stored != ds.checksum():
            raise DatasetFormatError(f"{path}: expected the arrays to match their checksum {stored[:12]}..., got "
                                     f"{ds.checksum()[:12]}...: the file was changed after it was written")
        if validate:
            ds.validate(source=str(path))
        return ds

    def csv_columns(self) -> list[str]:
        cols = ["object_id", "object", "sequence", "axis", "sense", "step", "angle_deg"]
        for name, comps in (("p_k", "xyz"), ("p_next", "xyz"), ("q_k", "1234"), ("q_next", "1234")):
            pre = "q" if name.startswith("q") else ""
            cols += [f"{name}_{f}_{pre}{c}" for f in FINGERS for c in comps]
        return cols

    def to_csv(self, path: str | Path) -> Path:
        """One row per sample with a header (metres, radians, degrees), written atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        num = np.concatenate(
            [self.p_k.reshape(len(self), -1), self.p_next.reshape(len(self), -1),
             self.q_k.reshape(len(self), -1), self.q_next.reshape(len(self), -1)], 1,
        )  # fmt: skip  (N, 42)
        lines = [",".join(self.csv_columns())]
        for i in range(len(self)):
            head = (
                f"{self.object[i]},{self.object_names[self.object[i]]},{self.sequence[i]},{AXES[self.axis[i]]},"
                f"{self.sense[i]},{self.step[i]},{self.angle[i]:.4f}"
            )
            lines.append(head + "," + ",".join(f"{v:.10g}" for v in num[i]))
        text = "\n".join(lines) + "\n"
        write_text(path, text)
        return path


def load_dataset(path: str | Path, validate: bool = True) -> Dataset:
    """Shorthand for :meth:`Dataset.load`."""
    return Dataset.load(path, validate=validate)


_HAND = None


def _hand():
    """The project hand model, made once (for :meth:`Dataset.validate`)."""
    global _HAND
    if _HAND is None:
        from ..hand import AllegroHand

        _HAND = AllegroHand()
    return _HAND


def _row(a: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in np.reshape(a, -1)[:12]) + ("" if np.size(a) <= 12 else ", ...") + "]"


def split_leave_one_object_out(dataset: Dataset, test_object: str | int) -> tuple[Dataset, Dataset]:
    """(train, test): the test set holds every sample of ``test_object``, the train set the others.

    The procedural extra objects (names starting ``extra``, :class:`~anfis_torch.data.objects.ObjectFamily`)
    only train: holding one out is refused.
    """
    oid = dataset.object_id(test_object)
    if is_extra_object(dataset.object_names[oid]):
        named = [n for n in dataset.object_names if not is_extra_object(n)]
        raise ValueError(f"expected a named object to hold out ({named}), got the extra training object "
                         f"{dataset.object_names[oid]!r}")
    mask = dataset.object == oid
    train, test = dataset.subset(~mask), dataset.subset(mask)
    for part, role in ((train, "train"), (test, "test")):
        part.metadata["split"] = {"kind": "leave_one_object_out", "test_object": dataset.object_names[oid], "role": role}
    return train, test


