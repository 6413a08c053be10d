"""The bundled weights register a simulated pair that was never trained on (conftest's held-out seed)."""

from __future__ import annotations

import numpy as np
import pytest

from bufferx_o3d.transforms import rotation_error, translation_error
from bufferx_o3d.weights import bundled_weights_available, checkpoint_meta

pytestmark = pytest.mark.skipif(not bundled_weights_available(), reason="no bundled weights yet")


def test_bundled_weights_describe_their_training():
    meta = checkpoint_meta()
    assert meta["preset"] == "all-sensors"  # bufferx train's default mixture of every simulated sensor family
    lo, hi = meta["train_seeds"]
    assert hi < meta["test_seeds_from"]
    assert meta["steps"] > 0 and meta["command"].startswith("bufferx train")


def test_bundled_weights_register_a_held_out_room_pair(room_pair):
    from bufferx_o3d.pipeline import BufferX

    source, target, T_gt = room_pair
    lo, hi = checkpoint_meta()["train_seeds"]
    assert not lo <= 777001 <= hi  # conftest's seed is outside the training range
    result = BufferX().register(source, target)
    assert result.success
    assert translation_error(result.transformation, T_gt) < 0.3
    assert rotation_error(result.transformation, T_gt) < 15.0
    assert np.isfinite(result.transformation).all()
