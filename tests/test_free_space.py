"""The free-space check of loop closures: a pose that puts one scan where the other's sensor saw through is wrong.

The threshold (``LoopClosureConfig.max_free_space_violation``, 1.5 %) was chosen on the tuning seeds' closure pairs
(right poses at most 0.6 %, wrong ones at least 3.9 %); every assertion here keeps a factor 2 to it."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from bufferx_o3d.io import read_point_cloud
from bufferx_o3d.pipelines.free_space import RangeImage, free_space_violation
from bufferx_o3d.pipelines.loop_closure import LoopClosureConfig, verify_loop_closure
from bufferx_o3d.pipelines.multiway import MultiwayConfig
from bufferx_o3d.pipelines.scale import compute_registration_scale
from bufferx_o3d.pipelines.sequence import read_poses
from bufferx_o3d.pipelines.simulation import simulate_handheld
from bufferx_o3d.transforms import make_transform, relative_pose

from conftest import shared_data

THRESHOLD = LoopClosureConfig().max_free_space_violation


def _yaw(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return make_transform(np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]))


def _shift(x: float) -> np.ndarray:
    return make_transform(np.eye(3), np.array([x, 0.0, 0.0]))


def _sideways(y: float) -> np.ndarray:
    return make_transform(np.eye(3), np.array([0.0, y, 0.0]))


@pytest.fixture(scope="module")
def walk():
    """A handheld VLP-16 walk out and back (24 scans): scans 20-23 stand where scan 0 stood, facing back."""
    return simulate_handheld("vlp16", frames=24, seed=0)


def test_the_threshold_is_the_documented_one() -> None:
    assert THRESHOLD == pytest.approx(0.015)


@pytest.mark.parametrize("j", [20, 23])
def test_a_revisit_under_its_true_pose_keeps_free_space(walk, j) -> None:
    T = relative_pose(walk.poses[j], walk.poses[0])
    space = free_space_violation(walk.scans[0], walk.scans[j], T)
    assert space.violation <= THRESHOLD / 2
    assert space.seen > 0.2  # the scans do see the same place: the check had evidence


@pytest.mark.parametrize("wrong", ["turned 90", "turned 180", "shifted 1 m", "shifted 3 m"])
def test_a_wrong_pose_of_the_same_revisit_puts_one_scan_in_the_others_free_space(walk, wrong) -> None:
    T = relative_pose(walk.poses[23], walk.poses[0])
    kind, amount = wrong.split(" ", 1)
    W = T @ _yaw(float(amount)) if kind == "turned" else _shift(float(amount.split()[0])) @ T
    assert free_space_violation(walk.scans[0], walk.scans[23], W).violation >= 2 * THRESHOLD


def test_real_kitti_scans_under_their_shipped_poses_keep_free_space() -> None:
    folder = shared_data("kitti00_seq")
    scans = [read_point_cloud(folder / f"scan_{k:06d}.ply") for k in (0, 5)]
    poses = read_poses(folder / "poses_velo.txt")
    T = relative_pose(poses[5], poses[0])  # 4.3 m along a street with parked cars: the farthest pair shipped
    assert free_space_violation(scans[0], scans[1], T).violation <= THRESHOLD / 2
    for wrong in (T @ _yaw(90.0), T @ _yaw(180.0), _sideways(3.0) @ T, _sideways(-3.0) @ T):
        assert free_space_violation(scans[0], scans[1], wrong).violation >= 2 * THRESHOLD
    # along the street the scene repeats: 20 m further on, only 1.7 % violates (the registration's own
    # repetition check is what weighs such look-alikes)


def test_points_in_front_of_a_wall_violate_across_the_azimuth_seam_and_behind_it_or_too_near_do_not() -> None:
    az = np.radians(np.arange(-180.0, 180.0, 0.25))
    el = np.radians(np.arange(-10.0, 10.5, 0.5))
    A, E = np.meshgrid(az, el)
    ray = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    floor = np.array([[0.0, 0.0, -1.0], [0.3, 0.0, -1.0]])  # the sensor's nearest returns: its blind zone ends at 1 m
    image = RangeImage(np.vstack([5.0 * ray, floor]), 1.0)  # and a cylinder-like wall 5 m around it
    seam = np.radians(np.array([179.9, -179.9, 180.0]))  # both sides of where azimuth wraps
    probe = np.stack([np.cos(seam), np.sin(seam), np.zeros(3)], axis=-1)
    inside, seen = image.violations(3.0 * probe, 0.1, 0.05)
    assert inside.all() and seen.all()
    behind, _ = image.violations(7.0 * probe, 0.1, 0.05)
    assert not behind.any()
    blind, _ = image.violations(0.5 * probe, 0.1, 0.05)  # nearer than anything the sensor returns: no evidence
    assert not blind.any()
    on, _ = image.violations(4.9 * probe, 0.1, 0.05)  # within the tolerance of the wall
    assert not on.any()


def test_an_empty_scan_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="non-empty"):
        free_space_violation(np.zeros((0, 3)), np.ones((5, 3)), np.eye(4))
    with pytest.raises(ValueError, match="bin_deg"):
        RangeImage(np.ones((5, 3)), 0.0)


class Fixed:
    """A global registration that answers one given pose, as a confident wrong registration does."""

    def __init__(self, T: np.ndarray) -> None:
        self.T = T

    def __call__(self, source, target):
        result = o3d.pipelines.registration.RegistrationResult()
        result.transformation = self.T
        result.fitness = 0.5
        result.correspondence_set = o3d.utility.Vector2iVector(np.zeros((10, 2), dtype=np.int32))
        return result


def test_verification_rejects_a_turned_closure_by_free_space_and_keeps_the_true_one(walk) -> None:
    i, j = 0, 23
    target, source = walk.scans[i], walk.scans[j]
    T = relative_pose(walk.poses[j], walk.poses[i])
    scale = compute_registration_scale(source, target)
    loose = dict(min_fitness=0.0, min_correspondences=3)  # only the free-space check is left to judge
    turned = T @ _yaw(180.0)
    refused = verify_loop_closure(i, j, target, source, scale, Fixed(turned), LoopClosureConfig(**loose))
    assert not refused.accepted
    assert refused.reason.startswith("free space violated"), refused.reason
    off = LoopClosureConfig(max_free_space_violation=None, **loose)
    assert verify_loop_closure(i, j, target, source, scale, Fixed(turned), off).accepted
    right = verify_loop_closure(i, j, target, source, scale, Fixed(T), LoopClosureConfig(**loose))
    assert right.accepted, right.reason


def test_multiway_registration_of_fused_fragments_skips_the_check() -> None:
    assert MultiwayConfig().loop_closure.max_free_space_violation is None


def test_closure_registrations_skip_the_repetition_check_only_where_free_space_is_checked() -> None:
    from types import SimpleNamespace

    from bufferx_o3d.pipelines.global_registration import registration_settings
    from bufferx_o3d.pipelines.runs import Run
    from bufferx_o3d.pipelines.slam import SLAMConfig
    from bufferx_o3d.pipelines.verification import RegistrationFactory

    def repetition(config) -> bool:
        return Run.repetition_check.fget(SimpleNamespace(config=config))

    assert repetition(SLAMConfig()) is False
    assert repetition(SLAMConfig(loop_closure=LoopClosureConfig(max_free_space_violation=None))) is True
    assert repetition(None) is True
    off = registration_settings("bufferx", "fast", repetition_check=False)
    on = registration_settings("bufferx", "fast")
    assert off["config"]["ambiguity"]["min_repetition_margin"] == 0  # the cache key tells the two apart
    assert on["config"]["ambiguity"]["min_repetition_margin"] > 0
    ray_factory = RegistrationFactory("bufferx", "fast", repetition_check=False)
    assert ray_factory().registrar.config.ambiguity.min_repetition_margin == 0


def test_a_scan_pair_binned_once_weighs_many_poses_as_the_one_off_check_does(walk) -> None:
    """``ScanPair`` (the odometry's free-space test: range images made once, reused for the next step) gives the
    violation of :func:`free_space_violation`; measured on every k-th point (``max_points``), nearly the same."""
    from bufferx_o3d.pipelines.free_space import MAX_VIOLATION, ScanPair

    assert MAX_VIOLATION == THRESHOLD
    a, b = walk.scans[20], walk.scans[0]
    T_true = relative_pose(walk.poses[0], walk.poses[20])  # scan 0 in scan 20's frame
    first = ScanPair(a, b)
    reused = ScanPair(a, b, target_view=first.target_view, source_view=first.source_view)
    sampled = ScanPair(a, b, target_view=first.target_view, source_view=first.source_view, max_points=5_000)
    assert len(sampled.source) <= 5_000 < len(b)
    for T in (T_true, T_true @ _yaw(90.0), T_true @ _shift(1.5)):
        exact = free_space_violation(a, b, T).violation
        assert first.violation(T).violation == exact == reused.violation(T).violation
        assert sampled.violation(T).violation == pytest.approx(exact, abs=0.005)
    assert free_space_violation(a, b, T_true).violation < 0.5 * THRESHOLD
    assert free_space_violation(a, b, T_true @ _yaw(90.0)).violation > 2 * THRESHOLD
