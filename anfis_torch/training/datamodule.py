"""The rotation data set as ANFIS bank inputs/targets, under Lightning.

Banks (docs/architecture.md, "The planner and what counts"):

* ``ik``: 12 systems, system ``4 f + j`` maps fingertip ``f`` to joint ``j``;
* ``pp_<axis>_<neg|pos>``: 9 systems each, system ``3 f + c`` maps fingertip ``f``
  to coordinate ``c`` of its next position (or of its displacement when
  ``pp_residual``), trained on that axis and sense's samples only;
* ``normal``: 9 systems, system ``3 f + c`` maps fingertip ``f`` (in the PP frame) to
  coordinate ``c`` of the object's contact normal there, which the planner uses for
  its feasibility checks and the grasp force (every sample).

Leave-one-object-out: the test object is held out entirely, from training and from
every choice made on the way (best epochs, the sweep objective): it appears in the
final report only. Validation data (``val_source``): ``val_fraction`` of the training
objects' sequences (whole sequences, seeded; default), MATLAB's checking data, which
pick each system's best epoch (``model.select_on=val``) and give the run's
objective; or none.
"""

from __future__ import annotations

import hashlib
import json
import logging
from contextlib import contextmanager
from pathlib import Path
from typing import Dict, Iterator, Optional, Sequence, Tuple

import lightning as L
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader, Dataset as TorchDataset

from ..checks import parse_dtype
from ..distributed import ShardSampler, rank_and_world
from ..data.clean import CLEANING, DEFAULT_CLEANING, apply_cleaning
from ..data.dataset import Dataset, DatasetFormatError, load_dataset, split_leave_one_object_out
from ..data.generator import GENERATOR_VERSION, GeneratorSettings, PhysicsStopSettings, generate_dataset
from ..data.ik_workspace import jittered_ik_samples
from ..data.objects import DEFAULT_EXTRA_OBJECTS, ObjectFamily, is_extra_object
from ..hand import AllegroHand, IKSettings
from ..geometry import AXES
from ..planning import pp_origin

__all__ = ["RotationDataModule", "bank_name", "BANK_NAMES", "PP_BANKS", "cached_dataset", "dataset_cache_path", "bank_arrays",
           "bank_descriptions"]

log = logging.getLogger(__name__)


def bank_name(axis: int, sense: int) -> str:
    return f"pp_{AXES[axis].lower()}_{'pos' if sense > 0 else 'neg'}"


#: The PP banks in ``PP_KEYS`` order (axis-major, sense - then +).
PP_BANKS = [bank_name(a, s) for a in range(3) for s in (-1, 1)]
#: Every bank: IK, the contact normals, then the PP banks.
BANK_NAMES = ["ik", "normal"] + PP_BANKS
_PP_FINGER = np.arange(9) // 3
_IK_FINGER = np.arange(12) // 4


#: ``data.extra_shapes``: every extra object trains, or only those unlike the held-out object's shape.
EXTRA_SHAPES = ("all", "unlike_test")


def _generator_settings(sequences_per_axis: int, physics_stop: bool, physics_stop_gravity: Sequence[str],
                        extra_objects: int) -> GeneratorSettings:
    stop = PhysicsStopSettings(enabled=bool(physics_stop), gravity=tuple(physics_stop_gravity))
    return GeneratorSettings(sequences_per_axis=sequences_per_axis, physics_stop=stop,
                             family=ObjectFamily(count=extra_objects))


def dataset_cache_path(cache_dir: Path, seed: int, sequences_per_axis: int = 5, clean: str = DEFAULT_CLEANING,
                       physics_stop: bool = True, physics_stop_gravity: Sequence[str] = ("palm_up",),
                       extra_objects: int = DEFAULT_EXTRA_OBJECTS) -> Path:
    """Where :func:`cached_dataset` keeps the data set of these settings (a digest of them names the file)."""
    settings = _generator_settings(sequences_per_axis, physics_stop, physics_stop_gravity, extra_objects)
    return _cache_path(cache_dir, settings, seed, clean)


def _cache_path(cache_dir: Path, settings: GeneratorSettings, seed: int, clean: str) -> Path:
    if clean not in CLEANING:
        raise ValueError(f"expected clean one of {CLEANING}, got {clean!r}")
    key = json.dumps({"settings": settings.to_dict(), "seed": seed, "clean": clean, "version": GENERATOR_VERSION},
                     sort_keys=True, default=str)
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    return Path(cache_dir) / f"allegro_rotations_{digest}.npz"


def cached_dataset(cache_dir: Path, seed: int, sequences_per_axis: int = 5,
                   clean: str = DEFAULT_CLEANING, progress: bool = False, physics_stop: bool = True,
                   physics_stop_gravity: Sequence[str] = ("palm_up",),
                   extra_objects: int = DEFAULT_EXTRA_OBJECTS) -> Tuple[Dataset, Path]:
    """The generated data set for these settings, from the cache or made (and cached) now.

    ``clean``: one of :data:`~anfis_torch.data.clean.CLEANING` (default ``"none"``);
    ``physics_stop``: the generator's physics stop (``GeneratorSettings.physics_stop``) on or off,
    ``physics_stop_gravity``: the palm orientations it checks; ``extra_objects``: procedural training
    objects beside the four named ones (``GeneratorSettings.family``).
    A cached file that does not load (truncated, changed after it was written: its
    checksum, values that fail :meth:`Dataset.validate`) is made again, with a
    warning naming the reason. Processes that ask for the same missing file at once make it
    once: the first makes it, the others wait for it (:func:`_making`).
    """
    settings = _generator_settings(sequences_per_axis, physics_stop, physics_stop_gravity, extra_objects)
    path = _cache_path(Path(cache_dir), settings, seed, clean)
    with _making(path):  # another process making this file finishes first; then it is read here
        if path.exists():
            try:
                return Dataset.load(path, require_checksum=True), path
            except DatasetFormatError as err:
                log.warning("the cached data set is unusable, making it again: %s", err)
        else:
            log.info("generating the data set (%s): not in the cache", path)
        ds = generate_dataset(settings, seed=seed, progress=progress)
        ds = apply_cleaning(ds, clean)
        ds.save(path)
    return ds, path


@contextmanager
def _making(path: Path) -> Iterator[None]:
    """One process at a time reads or makes a cache file: the others wait, then read what it made
    (the trials of a sweep, the folds of ``experiment=folds``, started together on an empty cache,
    would each make the same data set; a read takes about a second). An exclusive ``flock`` on ``<file>.lock`` beside it; no lock where there is
    no ``fcntl`` (not POSIX) or the lock file cannot be opened (a read-only cache)."""
    try:
        import fcntl

        path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(path.with_suffix(".lock"), "a+")
    except (ImportError, OSError):  # not POSIX, or a read-only cache: no lock
        yield
        return
    with fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.info("waiting for another process reading or making the data set %s", path)
            fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def bank_arrays(ds: Dataset, pp_residual: bool, pp_frame: str = "palm", pp_reversed: bool = False
                ) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    """``{bank: (x (N_b, S, 3), y (N_b, S))}`` for the IK bank, the normal bank and the six PP banks.

    PP inputs are the fingertips in ``pp_frame`` (see :func:`pp_origin`); targets
    the displacement (``pp_residual``) or the next fingertip in that frame.  ``pp_reversed``:
    each PP bank also fits the other sense's steps turned around (``P_k+1 -> P_k``): the rolling
    step is reversible, so a step back about an axis is a step forward read the other way, and
    both banks of an axis see the whole range (one sense's sequences alone cover one side of the
    start grasp only).
    """
    out = {"ik": (ds.p_k[:, _IK_FINGER], ds.q_k.reshape(len(ds), 12))}
    origin = pp_origin(torch.as_tensor(ds.p_k), pp_frame).numpy()  # (N, 1, 3)
    rel = ds.p_k - origin
    out["normal"] = (rel[:, _PP_FINGER], ds.n_k.reshape(len(ds), 9))
    origin_next = pp_origin(torch.as_tensor(ds.p_next), pp_frame).numpy() if pp_reversed else None
    for a in range(3):
        for s in (-1, 1):
            m = (ds.axis == a) & (ds.sense == s)
            target = ds.p_next[m] - ds.p_k[m] if pp_residual else ds.p_next[m] - origin[m]
            x, y = rel[m][:, _PP_FINGER], target.reshape(-1, 9)
            if pp_reversed:  # the other sense's steps, from P_k+1 back to P_k
                r = (ds.axis == a) & (ds.sense == -s)
                back = ds.p_k[r] - ds.p_next[r] if pp_residual else ds.p_k[r] - origin_next[r]
                x = np.concatenate([x, (ds.p_next[r] - origin_next[r])[:, _PP_FINGER]])
                y = np.concatenate([y, back.reshape(-1, 9)])
            out[bank_name(a, s)] = (x, y)
    return out


_FRAME_WORDS = {"palm": "the palm frame's origin", "centroid": "the contact centroid (mean of the three fingertips)",
                "thumb": "the thumb tip (f2)"}


def bank_descriptions(pp_frame: str, pp_residual: bool) -> Dict[str, dict]:
    """What every bank's inputs and outputs are, for its ``.fis`` files and figures.

    ``{bank: {"systems": [S names], "inputs": [D names], "meaning": {...}}}``: names carry
    the frame and the unit (``x_rel_centroid_m``, ``f1_dx_m``, ``f1_q1_rad``); ``meaning``
    (written to the bank's ``index.json``) says it in words.  Every system of a PP bank
    reads the position of its own fingertip (``f1_*`` systems read f1's).
    """
    rel = "palm" if pp_frame == "palm" else f"rel_{pp_frame}"
    out = {"ik": {
        "systems": [f"f{f + 1}_q{j + 1}_rad" for f in range(3) for j in range(4)],
        "inputs": [f"{c}_palm_m" for c in "xyz"],
        "meaning": {"inputs": "the system's fingertip (f1 for f1_*), palm frame, m",
                    "output": "joint j of that finger (URDF order), rad", "units": {"inputs": "m", "output": "rad"}},
    }, "normal": {
        "systems": [f"f{f + 1}_n{c}" for f in range(3) for c in "xyz"],
        "inputs": [f"{c}_{rel}_m" for c in "xyz"],
        "meaning": {"inputs": f"the system's fingertip minus {_FRAME_WORDS[pp_frame]}, palm axes, m",
                    "output": "coordinate of the object's outward contact normal at that fingertip, palm axes",
                    "units": {"inputs": "m", "output": "1"}},
    }}
    for a in range(3):
        for sense in (-1, 1):
            target = ("displacement P_k+1 - P_k of the fingertip coordinate" if pp_residual
                      else f"next fingertip coordinate P_k+1 relative to {_FRAME_WORDS[pp_frame]}")
            out[bank_name(a, sense)] = {
                "systems": [f"f{f + 1}_d{c}_m" if pp_residual else f"f{f + 1}_{c}_next_{rel}_m"
                            for f in range(3) for c in "xyz"],
                "inputs": [f"{c}_{rel}_m" for c in "xyz"],
                "meaning": {
                    "rotation": f"about {AXES[a]}, sense {'+' if sense > 0 else '-'}, one 0.5 deg step",
                    "frame": pp_frame,
                    "inputs": f"the system's fingertip P_k minus {_FRAME_WORDS[pp_frame]}, palm axes, m",
                    "output": f"{target}, palm axes, m",
                    "residual": bool(pp_residual),
                    "units": {"inputs": "m", "output": "m"},
                },
            }
    return out


class _Chunks(TorchDataset):
    """Item ``i``: ``{bank: (x_i, y_i)}`` with the ``i``-th chunk of every bank that has one."""

    def __init__(self, arrays: Dict[str, Tuple[Tensor, Tensor]], chunk: int) -> None:
        self.arrays = arrays
        self.chunk = chunk
        self.n = max((len(x) + chunk - 1) // chunk for x, _ in arrays.values()) if arrays else 0

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        lo, hi = i * self.chunk, (i + 1) * self.chunk
        return {k: (x[lo:hi], y[lo:hi]) for k, (x, y) in self.arrays.items() if lo < len(x)}


class RotationDataModule(L.LightningDataModule):
    """Generated (or loaded) rotation data, split leave-one-object-out, as bank tensors.

    Args:
        test_object: the held-out object (name or index).
        path: an existing data set file; ``None`` generates one (cached in ``cache_dir``
            by its settings).
        cache_dir: where generated data sets are cached.
        seed: generator and validation-split seed.
        sequences_per_axis: initial grasps per object and axis (paper: 5).
        physics_stop: the generated runs end before MuJoCo at sliding 0.7 loses the object
            (:mod:`anfis_torch.sim.stop`); off: at the analytical planner's checks alone (the paper).
        physics_stop_gravity: the palm orientations the physics stop checks (all must hold).
        extra_objects: procedural training objects generated beside the four named ones
            (:class:`~anfis_torch.data.objects.ObjectFamily`); they always train (with the validation
            split's share), never test: ``test_object`` is one of the named objects.
        extra_shapes: which extra objects train: ``"all"``, or ``"unlike_test"``: only those of another
            shape than the held-out object (an egg is an ellipsoid: its fold trains on no extra
            ellipsoid; the sphere has no extra of its shape), a stricter test of an unseen object.
        val_source: ``"sequences"`` (of the training objects) or ``"none"``.
        val_fraction: share of training sequences held out when ``val_source="sequences"``.
        clean: box-whisker outlier replacement on the generated data (the paper's cleaning) with
            quartiles per ``"run"``, over the whole ``"dataset"``, or ``"none"`` (default; see
            :data:`~anfis_torch.data.clean.DEFAULT_CLEANING`).
            Dataset-wide quartiles flag the tails of the workspace, not glitches, and
            replacing them breaks ``FK(q) = p`` in those samples.
        pp_residual: PP targets are ``P_k+1 - P_k``.
        pp_frame: frame of the PP inputs: ``palm``, ``centroid`` or ``thumb``.
        pp_reversed: each PP bank also fits the other sense's steps turned around (:func:`bank_arrays`).
        ik_jitter_copies: the IK bank also fits this many jittered copies of every training
            fingertip, solved by the project IK (:mod:`anfis_torch.data.ik_workspace`; hand
            kinematics, no object); 0: the rotation samples alone (the paper).
        ik_jitter_mm: standard deviation of the jitter per coordinate (mm).
        chunk: samples per chunk for the streamed passes.
        dtype: ``"float64"`` or ``"float32"``.
    """

    def __init__(self, test_object: str | int = "box", path: Optional[str] = None,
                 cache_dir: str = "data_cache", seed: int = 0, sequences_per_axis: int = 5,
                 val_source: str = "sequences", val_fraction: float = 0.2, clean: str = DEFAULT_CLEANING, pp_residual: bool = True, pp_frame: str = "centroid",
                 ik_jitter_copies: int = 2, ik_jitter_mm: float = 5.0, chunk: int = 2048,
                 dtype: str = "float64", pp_reversed: bool = True, physics_stop: bool = True,
                 physics_stop_gravity: Sequence[str] = ("palm_up",), extra_objects: int = DEFAULT_EXTRA_OBJECTS,
                 extra_shapes: str = "all") -> None:
        super().__init__()
        if val_source not in ("sequences", "none"):
            raise ValueError(f"expected val_source 'sequences' (of the training objects) or 'none', got {val_source!r}; "
                             "the held-out object never validates")
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"expected 0 <= val_fraction < 1, got {val_fraction}")
        if int(ik_jitter_copies) != ik_jitter_copies or ik_jitter_copies < 0 or not ik_jitter_mm >= 0:
            raise ValueError(f"expected ik_jitter_copies an integer >= 0 and ik_jitter_mm >= 0, got "
                             f"{ik_jitter_copies!r} and {ik_jitter_mm!r}")
        self.ik_jitter_copies = int(ik_jitter_copies)
        self.ik_jitter_mm = float(ik_jitter_mm)
        self.test_object = test_object
        self.path = path
        self.cache_dir = cache_dir
        self.seed = seed
        self.sequences_per_axis = sequences_per_axis
        self.physics_stop = bool(physics_stop)
        self.physics_stop_gravity = tuple(str(g) for g in physics_stop_gravity)
        if int(extra_objects) != extra_objects or extra_objects < 0:
            raise ValueError(f"expected extra_objects an integer >= 0, got {extra_objects!r}")
        self.extra_objects = int(extra_objects)
        if extra_shapes not in EXTRA_SHAPES:
            raise ValueError(f"expected extra_shapes one of {EXTRA_SHAPES}, got {extra_shapes!r}")
        self.extra_shapes = extra_shapes
        self.val_source = val_source
        self.val_fraction = val_fraction
        self.clean = clean
        self.pp_residual = pp_residual
        self.pp_frame = pp_frame
        self.pp_reversed = bool(pp_reversed)
        self.chunk = chunk
        self.dtype = parse_dtype(dtype)
        self.dataset: Optional[Dataset] = None
        self.dataset_path: Optional[Path] = None

    # -- data ----------------------------------------------------------------
    def setup(self, stage: Optional[str] = None) -> None:
        if self.dataset is not None:
            return
        if self.path is not None:
            self.dataset, self.dataset_path = load_dataset(self.path), Path(self.path)
        else:
            self.dataset, self.dataset_path = cached_dataset(Path(self.cache_dir), self.seed, self.sequences_per_axis,
                                                             self.clean, physics_stop=self.physics_stop,
                                                             physics_stop_gravity=self.physics_stop_gravity,
                                                             extra_objects=self.extra_objects)
        train_all, self.test = split_leave_one_object_out(self.dataset, self.test_object)
        if self.extra_shapes == "unlike_test":
            shape = self.dataset.object_spec(self.test_object).shape
            same = [i for i, n in enumerate(self.dataset.object_names)
                    if is_extra_object(n) and self.dataset.object_spec(i).shape == shape]
            train_all = train_all.subset(~np.isin(train_all.object, same))
        self.train, self.val = self._split_val(train_all)
        arrays = {split: bank_arrays(ds, self.pp_residual, self.pp_frame, self.pp_reversed)
                  for split, ds in (("train", self.train), ("val", self.val), ("test", self.test))
                  if ds is not None and len(ds)}
        if self.ik_jitter_copies and "train" in arrays:
            x, y = arrays["train"]["ik"]
            p, q = self._jittered_ik()
            arrays["train"]["ik"] = (np.concatenate([x, p[:, _IK_FINGER]]), np.concatenate([y, q.reshape(len(q), 12)]))
        self.arrays = {split: self._tensors(a) for split, a in arrays.items()}

    def _jittered_ik(self) -> Tuple[np.ndarray, np.ndarray]:
        """Jittered training fingertips and their IK joints (:func:`jittered_ik_samples`), with the
        IK settings of the planner that made the data set."""
        ik = self.dataset.metadata.get("settings", {}).get("planner", {}).get("ik")
        settings = IKSettings(**ik) if ik else None
        return jittered_ik_samples(AllegroHand(dtype=torch.float64), self.train.p_k, self.train.q_k,
                                   self.ik_jitter_copies, self.ik_jitter_mm / 1000.0, self.seed, settings)

    def _split_val(self, ds: Dataset) -> Tuple[Dataset, Optional[Dataset]]:
        if self.val_source == "none" or self.val_fraction == 0:
            return ds, None
        seqs = np.unique(ds.sequence)
        rng = np.random.default_rng(self.seed)
        n_val = max(1, int(round(self.val_fraction * len(seqs))))
        val_seqs = rng.choice(seqs, size=n_val, replace=False)
        m = np.isin(ds.sequence, val_seqs)
        return ds.subset(~m), ds.subset(m)

    def _tensors(self, arrays):
        return {k: (torch.as_tensor(x, dtype=self.dtype), torch.as_tensor(y, dtype=self.dtype))
                for k, (x, y) in arrays.items()}

    def layout(self) -> Dict[str, tuple]:
        """``{bank: (S, D, system names)}`` for :meth:`HybridANFISModule.build` (names of
        :meth:`bank_descriptions`, also the TensorBoard tags ``train/rmse/<bank>/<system>``)."""
        desc = self.bank_descriptions()
        return {name: (len(desc[name]["systems"]), len(desc[name]["inputs"]), desc[name]["systems"])
                for name in BANK_NAMES}

    def bank_descriptions(self) -> Dict[str, dict]:
        """:func:`bank_descriptions` of this module's PP frame and target."""
        return bank_descriptions(self.pp_frame, self.pp_residual)

    def train_inputs(self) -> Dict[str, Tensor]:
        return {k: x for k, (x, _) in self.arrays["train"].items()}

    def train_targets(self) -> Dict[str, Tensor]:
        """The training targets per bank, ``(N, S)`` (clustering initialisers use them)."""
        return {k: y for k, (_, y) in self.arrays["train"].items()}

    def input_range(self) -> Tuple[Tensor, Tensor]:
        """Fingertip range of the training data: ``lower, upper (F, 3)``."""
        p = torch.as_tensor(self.train.p_k)
        return p.amin(0), p.amax(0)

    def chunks(self, bank: str, split: str, device=None) -> Iterator[Tuple[Tensor, Tensor]]:
        """This process's chunks of ``bank`` in ``split``: all of them, or under torch.distributed
        every ``W``-th from its rank (the chunks :meth:`train_dataloader` gives it)."""
        rank, world = rank_and_world()
        x, y = self.arrays[split][bank]
        for i in range(rank * self.chunk, len(x), world * self.chunk):
            yield x[i:i + self.chunk].to(device), y[i:i + self.chunk].to(device)

    # -- loaders -----------------------------------------------------------------
    def _loader(self, split: str) -> DataLoader:
        chunks = _Chunks(self.arrays.get(split, {}), self.chunk)  # an index past the end gives {}
        return DataLoader(chunks, batch_size=None, sampler=ShardSampler(len(chunks)), num_workers=0)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train")

    def val_dataloader(self) -> DataLoader:
        return self._loader("val")
