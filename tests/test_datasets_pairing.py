"""The FCGF distance rule, worked out by hand on straight trajectories."""

import numpy as np
import pytest

from bufferx_o3d.datasets.pairing import nearest_frame, select_pairs_by_distance


def straight(n: int, step: float) -> np.ndarray:
    return np.stack([np.arange(n) * step, np.zeros(n), np.zeros(n)], axis=1)


def test_pairs_take_the_last_frame_within_the_distance_and_walk_on():
    # 1 m steps, 10 m: frame 11 is the first beyond 10 m from 0 -> (0, 10); from 11 the first beyond is 22.
    assert select_pairs_by_distance(straight(30, 1.0), range(30), 10.0) == [(0, 10), (11, 21)]


def test_window_limits_how_far_ahead_a_partner_is_searched():
    # 0.1 m steps: the first frame beyond 5 m is 51 frames ahead, outside a 40-frame window.
    assert select_pairs_by_distance(straight(120, 0.1), range(120), 5.0, window=40) == []
    assert select_pairs_by_distance(straight(120, 0.1), range(120), 5.0, window=100)[0] == (0, 50)


def test_missing_frames_are_never_paired_and_do_not_stop_the_walk():
    frames = [k for k in range(30) if k != 10]
    # From 0 the partner would be 10 (missing): step on; from 1 the partner is 11, then (12, 22).
    assert select_pairs_by_distance(straight(30, 1.0), frames, 10.0) == [(1, 11), (12, 22)]


def test_a_frame_is_not_paired_with_itself():
    # Every step is 20 m: the next frame is already too far, the "last frame within" is the frame itself.
    assert select_pairs_by_distance(straight(5, 20.0), range(5), 10.0) == []


def test_bad_arguments():
    with pytest.raises(ValueError, match="positive"):
        select_pairs_by_distance(straight(5, 1.0), range(5), 0.0)
    with pytest.raises(ValueError, match="positions"):
        select_pairs_by_distance(np.zeros((5, 2)), range(5), 1.0)
    with pytest.raises(ValueError, match="only 5 positions"):
        select_pairs_by_distance(straight(5, 1.0), range(8), 1.0)


def test_nearest_frame():
    assert nearest_frame(straight(10, 1.0), np.array([6.3, 0.5, 0.0])) == 6
