"""Shared fixtures: real files from ../shared/data when present, simulator data otherwise."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from bufferx_o3d.transforms import rotation_from_quaternion, transform_points

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def pytest_configure(config):
    """Under pytest-xdist (``-n 2``) each worker takes its share of the cores, for torch and Open3D here and (through
    OMP_NUM_THREADS) for the processes it starts: two workers with all cores each would slow each other down ~10x."""
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers:
        from bufferx_o3d.hardware import apply_threads

        threads = max(1, (os.cpu_count() or 1) // int(workers))
        os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(threads)
        apply_threads(threads)


def pytest_addoption(parser):
    parser.addoption(
        "--precision",
        choices=("auto", "fp32", "bf16"),
        default="auto",
        help="what BufferXConfig(precision='auto') picks in this test run: 'fp32' times the suite as an AVX2-only CPU "
        "runs it, 'bf16' as an AMX / AVX512-BF16 CPU does (in-process registrations; CLI subprocesses keep auto)",
    )


@pytest.fixture(autouse=True, scope="session")
def forced_precision(request):
    """``--precision fp32|bf16``: the CPU capability that ``precision='auto'`` reads is replaced for the run."""
    forced = request.config.getoption("--precision")
    if forced == "auto":
        yield forced
        return
    import dataclasses

    from bufferx_o3d import hardware

    real = hardware.cpu_capability()
    pretend = dataclasses.replace(real, machine="x86_64", avx512_bf16=forced == "bf16", amx=forced == "bf16")
    patch = pytest.MonkeyPatch()
    patch.setattr(hardware, "cpu_capability", lambda: pretend)
    yield forced
    patch.undo()


def shared_data(*parts: str) -> Path:
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared sample data not present: {path}")
    return path


@pytest.fixture(scope="session")
def untrained_weights(tmp_path_factory) -> Path:
    """A real checkpoint file of a freshly initialised network (the networks' symmetries hold for any weights)."""
    from bufferx_o3d.config import BufferXConfig
    from bufferx_o3d.weights import save_checkpoint, untrained_network

    path = tmp_path_factory.mktemp("weights") / "untrained.pt"
    cfg = BufferXConfig()
    save_checkpoint(untrained_network(cfg, seed=0), cfg, path, {"note": "untrained, for tests"})
    return path


@pytest.fixture(scope="session")
def simulated_room_pair():
    """One simulated 3DMatch-like fragment pair (a held-out seed) as the simulator makes it, made once per run."""
    from bufferx_o3d.sim import generate_pairs

    return generate_pairs("3dmatch-like", 1, 777001)[0]


@pytest.fixture(scope="session")
def room_pair(simulated_room_pair):
    """The simulated room pair voxel-thinned for speed: ``(source, target, T_gt)``."""
    from bufferx_o3d.sampling import voxel_down

    pair = simulated_room_pair
    return voxel_down(pair.source, 0.035), voxel_down(pair.target, 0.035), pair.T_gt


@pytest.fixture(scope="session")
def tiny_cache(room_pair, tmp_path_factory) -> Path:
    """A patch-pair cache of the room pair: ``train/a.npz`` (the pair twice) and ``val/v.npz``."""
    from types import SimpleNamespace

    from bufferx_o3d.config import BufferXConfig
    from bufferx_o3d.train.data import build_shards

    root = tmp_path_factory.mktemp("cache")
    pair = SimpleNamespace(source=room_pair[0], target=room_pair[1], T_gt=room_pair[2])
    build_shards([pair, pair], root / "train", "a", BufferXConfig(), seed=0, num_keypoints=40)
    build_shards([pair], root / "val", "v", BufferXConfig(), seed=1, num_keypoints=40)
    return root


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation: the rotation of a normally distributed quaternion."""
    return rotation_from_quaternion(rng.normal(size=4))


def rigid(rng: np.random.Generator, translation_scale: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng)
    T[:3, 3] = rng.normal(size=3) * translation_scale
    return T


def apply(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return transform_points(T, pts)
