"""Registering pairs in parallel threads or processes gives the same poses as one after another.

Uses the bundled weights on two different real-sized pairs, so the whole pipeline (FPS, ball queries, the
networks under bf16 autocast, consensus, Open3D RANSAC with its process-wide generator) runs concurrently.
"""

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.config import PatchConfig
from bufferx_o3d.weights import bundled_weights_available

from conftest import apply, rigid

pytestmark = pytest.mark.skipif(not bundled_weights_available(), reason="bundled weights not present")
CONFIG = BufferXConfig(patch=PatchConfig(num_keypoints=400))


@pytest.fixture(scope="module")
def pairs(room_pair):
    src, tgt, _ = room_pair
    return [(src, tgt), (tgt, apply(rigid(np.random.default_rng(11), 0.5), tgt))]


def _register(pair):
    r = BufferX(CONFIG).register(*pair)
    return r.transformation, r.num_inliers


@pytest.fixture(scope="module")
def serial(pairs):
    return [_register(p) for p in pairs]


def test_threads_give_the_serial_poses(pairs, serial):
    reg = BufferX(CONFIG)  # one instance shared by the threads
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda p: reg.register(*p), pairs * 2))
    for k, r in enumerate(results):
        T, n = serial[k % 2]
        assert np.array_equal(r.transformation, T) and r.num_inliers == n


def test_processes_give_the_serial_poses(pairs, serial):
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        results = list(pool.map(_register, pairs))
    for (T_par, n_par), (T, n) in zip(results, serial):
        assert np.array_equal(T_par, T) and n_par == n
