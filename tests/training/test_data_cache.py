"""The data cache made once by processes that ask for the same file at once."""

from __future__ import annotations

import threading
import time

import numpy as np

import anfis_torch.training.datamodule as datamodule
from anfis_torch.training import cached_dataset


def test_callers_at_once_make_the_file_once_and_read_the_same_data(tmp_path, monkeypatch):
    """Two callers (threads here: each opens the lock file itself, as two processes do) on an empty
    cache: one generates, the other waits for its file and reads it. Without the lock both made it."""
    calls = []
    real = datamodule.generate_dataset

    def slow(*args, **kwargs):
        calls.append(threading.get_ident())
        time.sleep(1.0)  # the other caller arrives while this one makes the file
        return real(*args, **kwargs)

    monkeypatch.setattr(datamodule, "generate_dataset", slow)
    out = {}

    def ask(name):
        out[name] = cached_dataset(tmp_path, seed=0, sequences_per_axis=1, physics_stop=False, extra_objects=0)

    threads = [threading.Thread(target=ask, args=(k,)) for k in ("a", "b")]
    for t in threads:
        t.start()
        time.sleep(0.2)
    for t in threads:
        t.join()
    assert len(calls) == 1
    (da, pa), (db, pb) = out["a"], out["b"]
    assert pa == pb and pa.exists() and pa.with_suffix(".lock").exists()
    assert da.checksum() == db.checksum() and np.array_equal(da.p_k, db.p_k)
    # a later caller reads the file without making it
    cached_dataset(tmp_path, seed=0, sequences_per_axis=1, physics_stop=False, extra_objects=0)
    assert len(calls) == 1
