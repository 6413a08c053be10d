"""The caches of ``bufferx slam`` / ``bufferx map`` (:mod:`bufferx_o3d.pipelines.run_cache`) cannot lie: odometry
rows are replayed only whole, a resumed odometry comes from the settings fixed at the start, and both caches are
keyed on everything their results depend on."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bufferx_o3d.pipelines.run_cache import OdometryCache, ReplayOdometry
from bufferx_o3d.transforms import make_transform, rotation_from_quaternion

KEY = {"input": "drive", "selection": [0, 1, None]}


def pose(k: int) -> np.ndarray:
    q = np.array([1.0, 0.01 * k, 0.02, 0.03])
    return make_transform(rotation_from_quaternion(q / np.linalg.norm(q)), [1.5 * k, -0.25 * k, 0.125])


def cache_of(path: Path, rows: int) -> Path:
    cache = OdometryCache(path, KEY)
    for k in range(rows):
        cache.append(k, pose(k))
    return path


@pytest.mark.parametrize(
    "damage, whole",
    [
        (lambda text: text, 3),
        (lambda text: text[:-1], 2),  # the newline of the last row missing: the write was stopped
        (lambda text: text[:-6], 2),  # cut inside the last number: no newline, no whole row
        (lambda text: text.replace(" 0\n", "\n", 1), 0),  # the step-check flag missing: not a whole row
        (lambda text: text.replace(text.split("\n")[2].split()[5], "nan"), 1),  # row 1 damaged: it and later rows
        (lambda text: text.replace(text.split("\n")[2].split()[5], "1.0e+0x"), 1),
        (lambda text: text.replace("\n1 ", "\n1.5 "), 1),  # not a scan index
    ],
)
def test_a_cached_odometry_row_is_replayed_only_whole(tmp_path, damage, whole) -> None:
    path = cache_of(tmp_path / "odometry.txt", 3)
    path.write_text(damage(path.read_text()))
    cache = OdometryCache(path, KEY)
    assert cache.resumed == whole
    for (k, T), k_expected in zip(cache.rows, range(whole)):
        assert k == k_expected
        np.testing.assert_allclose(T, pose(k), rtol=0, atol=1e-11)
    assert path.read_text().count("\n") == 1 + whole  # the damaged rest is gone from the file too
    assert OdometryCache(path, {**KEY, "version": "other"}).resumed == 0  # another key: started afresh


class CountingOdometry:
    """An odometry that says which scans it registered; each scan's pose is a translation by its first point."""

    built = 0

    def __init__(self) -> None:
        CountingOdometry.built += 1
        self.seen: list[float] = []

    def register(self, scan: np.ndarray) -> np.ndarray:
        self.seen.append(float(scan[0, 0]))
        return make_transform(np.eye(3), [float(scan[0, 0]) - self.seen[0], 0.0, 0.0])


def test_a_resumed_odometry_is_built_by_its_factory_once_and_continues_from_the_last_replayed_scan(tmp_path) -> None:
    path = cache_of(tmp_path / "odometry.txt", 2)
    built: list[CountingOdometry] = []
    CountingOdometry.built = 0

    def factory() -> CountingOdometry:
        built.append(CountingOdometry())
        return built[-1]

    replay = ReplayOdometry(OdometryCache(path, KEY), factory)
    scans = [np.full((20, 3), float(k)) for k in range(4)]
    poses = []
    for k, scan in enumerate(scans):
        replay.next_frame(k)
        poses.append(replay.register(scan))
    assert replay.replayed == 2 and CountingOdometry.built == 1
    assert built[0].seen == [1.0, 2.0, 3.0]  # its map rebuilt from scan 1, the last replayed, then scans 2 and 3
    np.testing.assert_allclose(poses[3], pose(1) @ make_transform(np.eye(3), [2.0, 0, 0]), atol=1e-9)


class FlaggingOdometry(CountingOdometry):
    """A :class:`CountingOdometry` whose step check flags the scans whose first coordinate is odd, and re-registers
    scan 3."""

    def __init__(self) -> None:
        super().__init__()
        self.suspects: list[int] = []
        self.rescued: list[int] = []

    def register(self, scan: np.ndarray) -> np.ndarray:
        if int(scan[0, 0]) % 2:
            self.suspects.append(len(self.seen))
            if int(scan[0, 0]) == 3:
                self.rescued.append(len(self.seen))
        return super().register(scan)


def test_a_resumed_run_knows_the_steps_flagged_before_it_stopped(tmp_path) -> None:
    scans = [np.full((20, 3), float(k)) for k in range(6)]

    def run(stop: int) -> ReplayOdometry:
        replay = ReplayOdometry(OdometryCache(tmp_path / "odometry.txt", KEY), FlaggingOdometry)
        for k, scan in enumerate(scans[:stop]):
            replay.next_frame(k)
            replay.register(scan)
        return replay

    first = run(4)
    assert (first.suspects, first.unrepaired) == ([1, 3], [1])
    resumed = run(6)
    assert resumed.replayed == 4
    assert resumed.suspects == [1, 3, 5]  # 1 and 3 from the cache, 5 from the live odometry
    assert resumed.unrepaired == [1, 5]  # scan 3 was re-registered


def test_the_registration_key_holds_precision_weights_content_settings_and_version(tmp_path, monkeypatch) -> None:
    import bufferx_o3d
    from bufferx_o3d import hardware
    from bufferx_o3d.pipelines.global_registration import registration_settings
    from bufferx_o3d.weights import NAMED_WEIGHTS, WEIGHTS_DIR, bundled_weights_available

    if not bundled_weights_available():
        pytest.skip("needs the bundled BUFFER-X weights")
    weights = tmp_path / "mine.pt"
    shutil.copy(WEIGHTS_DIR / NAMED_WEIGHTS["all-sensors"], weights)
    base = registration_settings("bufferx", "fast", str(weights), "cpu")
    assert base == registration_settings("bufferx", "fast", str(weights), "cpu")
    assert base["config"]["patch"]["num_keypoints"] == 1000  # the preset's settings resolved
    assert registration_settings("bufferx", "accurate", str(weights), "cpu") != base
    shutil.copy(WEIGHTS_DIR / NAMED_WEIGHTS["sim3dmatch"], weights)  # re-trained under the same name
    assert registration_settings("bufferx", "fast", str(weights), "cpu")["weights"] != base["weights"]
    shutil.copy(WEIGHTS_DIR / NAMED_WEIGHTS["all-sensors"], weights)
    other = "bf16" if base["precision"] == "fp32" else "fp32"
    monkeypatch.setattr(hardware, "choose_precision", lambda requested, device: other)
    assert registration_settings("bufferx", "fast", str(weights), "cpu")["precision"] == other
    monkeypatch.undo()
    monkeypatch.setattr(bufferx_o3d, "__version__", "99.0")
    assert registration_settings("bufferx", "fast", str(weights), "cpu") != base
    assert registration_settings("fpfh")["version"] == "99.0"


def test_the_odometry_key_holds_version_settings_and_the_kiss_icp_config(tmp_path, monkeypatch) -> None:
    pytest.importorskip("kiss_icp")
    import bufferx_o3d
    from bufferx_o3d.pipelines.readers import Selection
    from bufferx_o3d.pipelines.runs import Run

    run = Run(SimpleNamespace(out=tmp_path, resume=True), console=None, notes=[])
    recording = SimpleNamespace(fingerprint=lambda: {"files": ["a.ply"]})
    near, far = (np.random.default_rng(0).normal(size=(200, 3)) * s for s in (2.0, 20.0))

    def resumed(first_scan: np.ndarray, settings: dict) -> int:
        odometry, kiss = run.odometry(recording, Selection(), "odometry.txt", first_scan, settings)
        if not odometry.cache.rows:
            odometry.cache.append(0, np.eye(4))
        return odometry.cache.resumed

    assert resumed(near, {"query_every": 1}) == 0
    assert resumed(near, {"query_every": 1}) == 1
    assert resumed(near, {"query_every": 2}) == 0  # other settings
    assert resumed(far, {"query_every": 2}) == 0  # another KISS-ICP config (max_range from the first scan)
    monkeypatch.setattr(bufferx_o3d, "__version__", "99.0")
    assert resumed(far, {"query_every": 2}) == 0  # another version of the package
    key = json.loads((tmp_path / ".cache" / "odometry.txt").read_text().splitlines()[0][2:])
    assert key["version"] == "99.0" and key["kiss_icp"]["data"]["max_range"] > 20


def test_a_replayed_scan_is_deskewed_as_the_live_run_deskewed_it(tmp_path) -> None:
    """The keyframe the closures and the map use is a scan deskewed by its sweep's share of its step: the same for a
    scan whose pose a resumed run replays from the cache as for the run that registered it live."""
    from bufferx_o3d.pipelines.odometry import KissOdometry, OdometryConfig
    from bufferx_o3d.pipelines.simulation import simulate_handheld, sweep_skewed

    drive = simulate_handheld("vlp16", frames=12, seed=0)
    scans = sweep_skewed(drive, 0.2)[:6]
    runs = []
    for _ in range(2):  # live, then resumed from the cache it wrote
        replay = ReplayOdometry(OdometryCache(tmp_path / "odometry.txt", KEY), lambda: KissOdometry(OdometryConfig()))
        keyframes = []
        for k, (pts, t) in enumerate(scans):
            replay.next_frame(k)
            replay.register(pts, t, 0.5 * k)
            keyframes.append(replay.deskewed_scan)
        runs.append((replay.replayed, keyframes))
    (live_replayed, live), (replayed, resumed) = runs
    assert live_replayed == 0 and replayed == len(scans)
    assert live[0] is None and resumed[0] is None  # the first scan: no step to deskew by
    for a, b, (bent, _) in zip(live[1:], resumed[1:], scans[1:]):
        assert np.allclose(a, b, atol=1e-9) and not np.allclose(a, bent, atol=1e-3)
    never = ReplayOdometry(OdometryCache(tmp_path / "other.txt", KEY), lambda: KissOdometry(OdometryConfig()), False)
    for k, (pts, t) in enumerate(scans[:3]):
        never.next_frame(k)
        never.register(pts, t, 0.5 * k)
        assert never.deskewed_scan is None  # deskewing off
