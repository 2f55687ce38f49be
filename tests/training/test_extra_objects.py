"""The extra training objects in the data module: they train, never test, and ``extra_shapes``."""

import numpy as np
import pytest

from .conftest import smoke_data


def test_extra_objects_train_and_unlike_test_drops_the_held_out_shape(tmp_path, smoke_cache):
    """The smoke data set's one extra object (an ellipsoid) trains in every fold; with
    ``extra_shapes=unlike_test`` the egg's fold (an ellipsoid) trains without it and the box's keeps it."""
    def objects(overrides):
        dm = smoke_data(tmp_path, smoke_cache, overrides)
        names = dm.dataset.object_names
        extra = [i for i, n in enumerate(names) if n.startswith("extra")]
        assert len(extra) == 1 and dm.dataset.object_spec(extra[0]).shape == "ellipsoid", names
        seen = set(np.unique(dm.train.object)) | set(np.unique(dm.val.object) if dm.val is not None else [])
        assert names.index(dm.test.metadata["split"]["test_object"]) not in seen
        return extra[0] in seen

    assert objects(["data.test_object=egg"])
    assert not objects(["data.test_object=egg", "data.extra_shapes=unlike_test"])
    assert objects(["data.test_object=box", "data.extra_shapes=unlike_test"])
    with pytest.raises(Exception, match="expected extra_shapes one of"):  # hydra wraps the ValueError
        smoke_data(tmp_path, smoke_cache, ["data.extra_shapes=some"])
