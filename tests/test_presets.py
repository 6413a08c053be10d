"""The speed presets and BUFFER-X++'s incremental scales with early exit, on a real pair with the bundled weights."""

import numpy as np
import pytest

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.config import PatchConfig
from bufferx_o3d.transforms import rotation_error, translation_error
from bufferx_o3d.weights import bundled_weights_available

pytestmark = pytest.mark.skipif(not bundled_weights_available(), reason="bundled weights not present")


def test_presets_are_valid_and_distinct():
    acc, bal, fast = (BufferXConfig.preset(n) for n in ("accurate", "balanced", "fast"))
    assert acc == BufferXConfig() and acc.early_exit_inliers is None
    assert bal.scales[0] == "middle" and set(bal.scales) == set(acc.scales) and bal.early_exit_inliers == 50
    assert fast.scales == ("middle",) and fast.patch.num_keypoints < acc.patch.num_keypoints
    with pytest.raises(ValueError, match="unknown preset"):
        BufferXConfig.preset("quick")


def test_the_paper_preset_is_table_a1_and_returns_the_solvers_pose(room_pair):
    paper = BufferXConfig.preset("paper")
    assert paper.patch.num_keypoints == 1500 and paper.refinement.method == "none"
    assert paper.scales == ("global", "middle", "local") and paper.early_exit_inliers is None
    assert paper.bootstrapping.tau_radius == (0.05, 0.02, 0.005) and paper.patch.num_patch_points == 512
    # the default differs only where the config says why (N_FPS, FPS candidates, the refinement)
    changed = {
        (section, key)
        for section in ("bootstrapping", "patch", "matching", "refinement")
        for key, value in getattr(paper, section).model_dump().items()
        if getattr(BufferXConfig(), section).model_dump()[key] != value
    }
    assert changed == {
        ("bootstrapping", "radius_fps_candidates"),
        ("patch", "num_keypoints"),
        ("patch", "fps_candidates"),
        ("refinement", "method"),
    }
    src, tgt, _ = room_pair
    r = BufferX(paper).register(src, tgt)
    assert r.success and np.array_equal(r.transformation, r.unrefined_transformation)


@pytest.mark.parametrize("threshold, used", [(1, ("middle",)), (10**6, ("middle", "global", "local"))])
def test_early_exit_stops_after_the_first_confident_scale(room_pair, threshold, used):
    src, tgt, T = room_pair
    cfg = BufferXConfig(
        scales=("middle", "global", "local"), early_exit_inliers=threshold, patch=PatchConfig(num_keypoints=600)
    )
    r = BufferX(cfg).register(src, tgt)
    assert r.scales_used == used
    if threshold == 1:
        assert r.timings["descriptor"] > 0 and r.num_matches > 0


def test_fast_preset_registers_the_pair(room_pair):
    src, tgt, T = room_pair
    r = BufferX(BufferXConfig.preset("fast")).register(src, tgt)
    assert r.success and r.scales_used == ("middle",)
    assert translation_error(r.transformation, T) < 0.3 and rotation_error(r.transformation, T) < 15


def test_kiss_matcher_as_final_solver_registers_the_pair(room_pair):
    pytest.importorskip("kiss_matcher")
    from bufferx_o3d.config import MatchingConfig

    src, tgt, T = room_pair
    # 1,000 keypoints: at 600 this pair keeps only ~20 consensus inliers, too few for a test of the solver.
    r = BufferX(
        BufferXConfig(matching=MatchingConfig(solver="kiss_matcher"), patch=PatchConfig(num_keypoints=1000))
    ).register(src, tgt)
    E = np.linalg.inv(T) @ r.transformation
    assert r.success and np.linalg.norm(E[:3, 3]) < 0.3
