"""The odometry's safety net: KISS-ICP steps checked against the local map, failed ones re-registered by BUFFER-X."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("kiss_icp")

from bufferx_o3d.metrics import absolute_trajectory_error  # noqa: E402
from bufferx_o3d.pipelines.odometry import KissOdometry, OdometryConfig, map_fit  # noqa: E402
from bufferx_o3d.pipelines.simulation import simulate_drives, simulate_handheld, sweep_skewed  # noqa: E402
from bufferx_o3d.transforms import inverse, relative_pose, rotation_error, translation_error  # noqa: E402

from conftest import shared_data  # noqa: E402


@pytest.fixture(scope="module")
def handheld():
    """A handheld VLP-16 walk with turns on the spot at 50 deg a scan (100 deg/s at 2 Hz): 24 scans."""
    return simulate_handheld("vlp16", frames=24, seed=0)


def _odometry(drive, safety_net: bool, rescue=None, **settings) -> tuple[KissOdometry, list[np.ndarray]]:
    odometry = KissOdometry(OdometryConfig(safety_net=safety_net, **settings), rescue=rescue)
    return odometry, [odometry.register(scan) for scan in drive.scans]


def _no_pose(source, target):
    """A global registration that never finds a pose (Open3D's empty result: identity, fitness 0)."""
    import open3d as o3d

    return o3d.pipelines.registration.RegistrationResult()


def _every_step_right(poses, truth, degrees: float = 1.5) -> None:
    for k in range(1, len(poses)):
        step, true = relative_pose(poses[k], poses[k - 1]), relative_pose(truth[k], truth[k - 1])
        assert rotation_error(step, true) < degrees, f"step {k}"


def _truth(drive) -> list[np.ndarray]:
    return [inverse(drive.poses[0]) @ T for T in drive.poses]


def test_the_recording_turns_faster_than_kiss_icp_follows(handheld) -> None:
    steps = [rotation_error(relative_pose(b, a), np.eye(4)) for a, b in zip(handheld.poses[:-1], handheld.poses[1:])]
    assert max(steps) > 45.0 and max(steps) < 52.0
    _, poses = _odometry(handheld, safety_net=False)
    assert absolute_trajectory_error(poses, _truth(handheld)) > 0.5  # KISS-ICP alone loses its way on the turns


def test_the_safety_net_rescues_the_failed_steps(handheld) -> None:
    """BUFFER-X's re-registration alone (the turn search off) repairs the fast turns."""
    odometry, poses = _odometry(handheld, safety_net=True, turn_search_deg=0.0)
    truth = _truth(handheld)
    assert absolute_trajectory_error(poses, truth) < 0.1
    assert odometry.rescued, "no step was re-registered"
    assert set(odometry.rescued) <= set(odometry.suspects) and not odometry.turned
    _every_step_right(poses, truth)  # the rescued ones included
    # quiet steps stay KISS-ICP's: few checks fire on a walk of 24 scans
    assert len(odometry.suspects) <= 10


def test_the_turn_search_repairs_fast_turns_without_buffer_x(handheld) -> None:
    """ICP from the prediction turned by +-20, 40, 60 deg about the sensor's z axis finds the fast turns' steps:
    with a re-registration that never finds a pose the walk stays right with the search and is lost without it."""
    truth = _truth(handheld)
    odometry, poses = _odometry(handheld, safety_net=True, rescue=_no_pose)
    assert odometry.turned and set(odometry.turned) <= set(odometry.suspects) and not odometry.rescued
    assert absolute_trajectory_error(poses, truth) < 0.1  # measured 0.020 m; without the search 1.33 m
    _every_step_right(poses, truth, degrees=2.0)  # measured at most 0.81 deg
    assert odometry.turn_seconds > 0 and odometry.unrepaired == sorted(set(odometry.suspects) - set(odometry.turned))
    off, lost = _odometry(handheld, safety_net=True, rescue=_no_pose, turn_search_deg=0.0)
    assert not off.turned and off.unrepaired == off.suspects
    assert absolute_trajectory_error(lost, truth) > 0.5


def test_the_turn_search_learns_the_axis_a_tilted_sensor_turns_about(handheld) -> None:
    """The same walk with the sensor mounted pitched by 30 deg: the walker still turns about the vertical, which is
    not the sensor's z axis. The turn search learns it from the trusted turns (measured within 1.1 deg) and repairs
    the turns (0.021 m); turning about the sensor's z axis instead, the walk is lost (1.49 m)."""
    from bufferx_o3d.transforms import make_transform

    a = np.radians(30.0)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])  # sensor in body
    scans, mount = [scan @ R for scan in handheld.scans], make_transform(R)
    truth = [inverse(handheld.poses[0] @ mount) @ (T @ mount) for T in handheld.poses]
    vertical = R.T @ np.array([0.0, 0.0, 1.0])

    class SensorZ(KissOdometry):
        turn_axis = property(lambda self: np.array([0.0, 0.0, 1.0]))

    odometry = KissOdometry(OdometryConfig(), rescue=_no_pose)
    poses = [odometry.register(scan) for scan in scans]
    assert np.degrees(np.arccos(abs(odometry.turn_axis @ vertical))) < 3.0
    assert odometry.turned and absolute_trajectory_error(poses, truth) < 0.1
    _every_step_right(poses, truth, degrees=2.0)  # measured at most 0.69 deg
    fixed = SensorZ(OdometryConfig(), rescue=_no_pose)
    assert absolute_trajectory_error([fixed.register(scan) for scan in scans], truth) > 0.5


def test_a_rotation_about_an_axis_is_rodrigues() -> None:
    from bufferx_o3d.transforms import rotation_about, rotation_angle, rotation_z

    np.testing.assert_allclose(rotation_about([0, 0, 2.0], 0.3), rotation_z(0.3), atol=1e-12)
    R = rotation_about([1.0, -2.0, 0.5], 0.7)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R @ np.array([1.0, -2.0, 0.5]), [1.0, -2.0, 0.5], atol=1e-12)  # the axis stays
    assert rotation_angle(R) == pytest.approx(np.degrees(0.7))
    with pytest.raises(ValueError, match="direction"):
        rotation_about([0.0, 0.0, 0.0], 0.1)


def test_the_turn_search_starts_nearest_the_prediction_first() -> None:
    from bufferx_o3d.pipelines.odometry import turn_offsets

    assert turn_offsets(60.0, 20.0) == [20.0, -20.0, 40.0, -40.0, 60.0, -60.0]
    assert turn_offsets(50.0, 20.0) == [20.0, -20.0, 40.0, -40.0]
    assert turn_offsets(0.0, 20.0) == []
    assert OdometryConfig(turn_search_deg=0.0).turn_search_deg == 0.0
    with pytest.raises(ValueError):
        OdometryConfig(turn_search_step_deg=0.0)


def test_a_step_far_longer_than_the_recent_ones_is_suspect(handheld) -> None:
    odometry = KissOdometry(OdometryConfig())
    for scan in handheld.scans[:8]:
        odometry.register(scan)
    assert len(odometry.steps) >= 5  # the trusted steps the jump test measures the walk's pace by
    cfg, voxel = odometry.settings, odometry.kiss_config.mapping.voxel_size
    bar = (
        cfg.suspect_step_factor * float(np.median(odometry.steps[-cfg.recent_steps :]))
        + cfg.suspect_step_voxels * voxel
    )
    fit = float(np.median(odometry.fits[-cfg.recent_steps :]))  # a jump that fits the map as well as the recent steps

    def step(length: float) -> np.ndarray:  # along the last step's direction, ICP's pose where it was predicted
        delta = odometry.last_delta.copy()
        delta[:3, 3] *= length / np.linalg.norm(delta[:3, 3])
        return odometry.last_pose @ delta

    assert odometry.suspicion(fit, step(2.0 * bar), step(2.0 * bar)) == "jump"
    assert odometry.suspicion(fit, step(0.5 * bar), step(0.5 * bar)) == ""
    assert odometry.suspicion(0.4 * fit, step(0.5 * bar), step(0.5 * bar)) == "fit"
    odometry.settings = cfg.model_copy(update={"suspect_step_factor": 0.0})  # the test off: the jump passes
    assert odometry.suspicion(fit, step(2.0 * bar), step(2.0 * bar)) == ""


@pytest.fixture(scope="module")
def narrow_view():
    """The first 8 scans of a handheld Livox Avia walk (70 deg field of view), turning 40-50 deg a scan."""
    walk = simulate_handheld("livox_avia", frames=24, seed=0)
    return type(walk)(**{**vars(walk), "scans": walk.scans[:8], "poses": walk.poses[:8]})


def test_the_free_space_test_tells_a_wrong_step_on_a_narrow_view_from_the_true_one(narrow_view) -> None:
    """KISS-ICP alone turns 16-48 deg short on the walk's fast turns and lays the scan onto walls seen before: those
    poses put 5-13 % of a scan where the other scan's sensor saw through, the true steps at most 0.1 %."""
    from bufferx_o3d.pipelines.free_space import MAX_VIOLATION, ScanPair

    scans, truth = narrow_view.scans, _truth(narrow_view)
    odometry = KissOdometry(OdometryConfig(safety_net=False))
    poses = [odometry.register(scan) for scan in scans]
    for k in range(2, len(scans)):
        step, true = relative_pose(poses[k], poses[k - 1]), relative_pose(truth[k], truth[k - 1])
        assert rotation_error(step, true) > 10, f"step {k}"  # the scenario: every step from 2 on is off
        pair = ScanPair(scans[k - 1], scans[k])
        assert pair.violation(step).violation > MAX_VIOLATION, f"step {k}"  # 0.052-0.142 here
        assert pair.violation(true).violation < 0.5 * MAX_VIOLATION, f"step {k}"


def test_no_step_that_fails_the_free_space_test_is_trusted(narrow_view) -> None:
    """Every step whose kept pose puts more than twice the limit of a scan in the other's free space was flagged
    and is not trusted (:attr:`KissOdometry.unrepaired`, also where the turn search's pose fitted the map better
    and was kept). Without the test (its default) KISS-ICP's step 4, 48 deg short and fitting the map, goes
    unflagged."""
    from bufferx_o3d.pipelines.free_space import MAX_VIOLATION, ScanPair

    scans = narrow_view.scans
    odometry = KissOdometry(OdometryConfig(max_free_space_violation=MAX_VIOLATION))
    poses = [odometry.register(scan) for scan in scans]
    violating = [
        k
        for k in range(1, len(scans))
        if ScanPair(scans[k - 1], scans[k]).violation(relative_pose(poses[k], poses[k - 1])).violation
        > 2 * MAX_VIOLATION
    ]
    assert violating  # the walk is lost here: some kept poses violate free space (nothing repaired them)
    assert set(violating) <= set(odometry.suspects)
    assert set(violating) <= set(odometry.unrepaired)
    assert odometry.violations[violating[0] - 1] > 2 * MAX_VIOLATION


def test_the_free_space_test_makes_a_step_suspect_unless_it_is_off(handheld) -> None:
    from bufferx_o3d.pipelines.free_space import MAX_VIOLATION

    assert OdometryConfig().max_free_space_violation is None  # off by default: bent scans fail it (docs/odometry.md)
    odometry = KissOdometry(OdometryConfig(max_free_space_violation=MAX_VIOLATION))
    for scan in handheld.scans[:2]:
        odometry.register(scan)
    pose = odometry.last_pose
    assert odometry.suspicion(1.0, pose, pose, violation=0.02) == "free space"
    assert odometry.suspicion(1.0, pose, pose, violation=0.01) == ""
    odometry.settings = odometry.settings.model_copy(update={"max_free_space_violation": None})
    assert odometry.suspicion(1.0, pose, pose, violation=0.5) == ""


def test_map_fit_separates_a_placed_scan_from_a_turned_one(handheld) -> None:
    scan = handheld.scans[0]
    assert map_fit(scan, np.eye(4), scan, 0.2) == 1.0
    turned = np.eye(4)
    turned[:2, :2] = [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]]
    assert map_fit(scan, turned, scan, 0.2) < 0.5
    assert map_fit(scan[:0], np.eye(4), scan, 0.2) == 0.0


def test_settings_resolve_on_the_first_scan(handheld) -> None:
    from bufferx_o3d.pipelines.odometry import KISS_MAX_RANGE

    settings = OdometryConfig().resolve(handheld.scans[0])
    ranges = np.linalg.norm(handheld.scans[0], axis=1)
    assert settings.max_range == KISS_MAX_RANGE == 100.0  # KISS-ICP's range: the first scan does not crop the rest
    # indoors KISS-ICP's rule, a hundredth of the first scan's reach (0.17 m here), gives way to a tenth of the median
    assert ranges.max() / 100 < 0.25 < settings.voxel_size == pytest.approx(np.median(ranges) / 10)
    outdoors = handheld.scans[0] * 20.0  # a scene 20 times larger: KISS-ICP's own rule, 1 m at 100 m
    assert OdometryConfig().resolve(outdoors).voxel_size == pytest.approx(1.0)
    given = OdometryConfig(max_range=50.0, voxel_size=0.5, min_range=1.0).resolve(handheld.scans[0])
    kiss = given.kiss_config()
    assert (kiss.data.max_range, kiss.mapping.voxel_size, kiss.data.min_range) == (50.0, 0.5, 1.0)
    with pytest.raises(ValueError, match="resolve"):
        OdometryConfig().kiss_config()


def test_a_recording_that_starts_in_a_garage_keeps_the_far_returns_of_later_scans() -> None:
    """A drive whose first scan reaches 10 m (a garage), the next ones 96-100 m (a kitti-like street): the first
    scan sizes the voxel; it does not set the range, or every later scan would be cut to 10 m (the old rule, which
    this test fails: ``max_range`` = the first scan's farthest return)."""
    drive = simulate_drives("kitti-like", [("vlp16", 0, 0, 8)], seed=3)[0]
    first = drive.scans[0][np.linalg.norm(drive.scans[0], axis=1) < 10.0]
    odometry = KissOdometry(OdometryConfig())
    poses = [odometry.register(scan) for scan in [first] + list(drive.scans[1:])]
    assert odometry.kiss_config.data.max_range == 100.0
    assert odometry.kiss_config.mapping.voxel_size == pytest.approx(OdometryConfig().resolve(first).voxel_size)
    reach = np.linalg.norm(odometry._parts["map"].point_cloud(), axis=1).max()
    assert reach > 5 * 10.0  # the later scans' returns beyond the first scan's 10 m are in the map
    truth = _truth(drive)
    errors = [
        translation_error(relative_pose(poses[k], poses[k - 1]), relative_pose(truth[k], truth[k - 1]))
        for k in range(2, len(poses))
    ]  # step 1 registers onto the 10 m first scan alone (mostly ground rings): about 1 m off with either rule
    # every return to 100 m: 2-9 cm a step (median 3 cm); cut to the first scan's 10 m: 22-41 cm (median 32 cm)
    assert np.median(errors) < 0.1


def test_the_map_keeps_kiss_icps_point_spacing_at_a_finer_voxel(handheld) -> None:
    """At KISS-ICP's 1 m voxel its 20 points a voxel; at a finer voxel fewer, so the map's points stay about
    KISS-ICP's 0.22 m apart instead of crowding a small voxel (every ICP iteration reads 27 voxels of them)."""
    from bufferx_o3d.pipelines.odometry import KISS_MAP_SPACING, map_points_per_voxel

    assert map_points_per_voxel(1.0) == 20 and map_points_per_voxel(2.0) == 20
    assert map_points_per_voxel(0.6) == 7 and map_points_per_voxel(0.32) == map_points_per_voxel(0.1) == 5
    assert 0.6 / np.sqrt(map_points_per_voxel(0.6)) == pytest.approx(KISS_MAP_SPACING, rel=0.05)
    indoors = OdometryConfig().resolve(handheld.scans[0])
    assert indoors.voxel_size < 0.5 and indoors.max_points_per_voxel == 5
    assert indoors.kiss_config().mapping.max_points_per_voxel == 5
    assert OdometryConfig().resolve(handheld.scans[0] * 20.0).max_points_per_voxel == 20  # outdoors: KISS-ICP's
    assert OdometryConfig(max_points_per_voxel=12).resolve(handheld.scans[0]).max_points_per_voxel == 12
    # the map KISS-ICP builds holds that many points a voxel at most (its voxels: floor(coordinates / voxel))
    most = {}
    for density in (None, 20):
        odometry = KissOdometry(OdometryConfig(safety_net=False, max_points_per_voxel=density))
        for scan in handheld.scans[:3]:
            odometry.register(scan)
        voxel = odometry.kiss_config.mapping.voxel_size
        _, counts = np.unique(np.floor(odometry._parts["map"].point_cloud() / voxel), axis=0, return_counts=True)
        most[density] = counts.max()
    assert most[None] <= 5 < most[20]  # KISS-ICP's cap; 15 a voxel here with 20 allowed


def test_a_dense_sensor_gets_a_voxel_with_kiss_icps_registration_points() -> None:
    from bufferx_o3d.pipelines.odometry import KISS_SOURCE_POINTS, source_points

    scan = simulate_handheld("os0_128", frames=12, seed=0).scans[0]  # 128 beams indoors: 127k points
    tenth = float(np.median(np.linalg.norm(scan, axis=1))) / 10
    budget = 1000  # the median-range rule alone leaves 2,681 points (the default budget: KISS_SOURCE_POINTS, 2,500)
    assert source_points(scan, tenth) > 2 * budget
    voxel = OdometryConfig(max_source_points=budget).resolve(scan).voxel_size
    assert voxel > 1.2 * tenth and source_points(scan, voxel) <= budget
    assert OdometryConfig().max_source_points == KISS_SOURCE_POINTS
    assert OdometryConfig(max_source_points=10**6).resolve(scan).voxel_size == pytest.approx(tenth)


def test_icp_gets_near_on_a_subset_first_and_ends_where_icp_on_all_points_ends(handheld) -> None:
    """The coarse stage: every k-th registration point (about coarse_points) first, then all of them from there;
    the poses are those of one ICP on all points, to within ICP's own noise."""
    sizes: list[int] = []
    coarse = KissOdometry(OdometryConfig(coarse_points=300))
    coarse.register(handheld.scans[0])
    icp = coarse._parts["registration"]

    class Spy:
        def align_points_to_map(self, points, **kw):
            sizes.append(len(points))
            return icp.align_points_to_map(points=points, **kw)

    coarse._parts["registration"] = Spy()
    poses = [np.eye(4)] + [coarse.register(scan) for scan in handheld.scans[1:12]]
    full_odometry = KissOdometry(OdometryConfig(coarse_points=0))
    full = [full_odometry.register(scan) for scan in handheld.scans[:12]]
    pairs = list(zip(sizes[:-1], sizes[1:]))
    assert any(300 <= a <= 600 and b >= 2 * a for a, b in pairs), sizes  # a subset, then all points
    for k in range(1, 12):
        step, ref = relative_pose(poses[k], poses[k - 1]), relative_pose(full[k], full[k - 1])
        # measured at most 0.007 m and 0.15 deg
        assert np.linalg.norm(step[:3, 3] - ref[:3, 3]) < 0.02 and rotation_error(step, ref) < 0.4, f"step {k}"


def test_point_times_of_another_length_are_refused(handheld) -> None:
    odometry = KissOdometry(OdometryConfig(safety_net=False))
    with pytest.raises(ValueError, match="point times"):
        odometry.register(handheld.scans[0], times=np.zeros(5))


def test_the_rescue_registers_without_the_repetition_check() -> None:
    """The rescue's pose is kept only where it fits the map better, so the success flag's repetition check (0.7 s
    of a 1.75 s registration of a VLP-16 scan) is left out there; loop closures keep it."""
    from bufferx_o3d.pipelines.global_registration import make_global_registration

    closures = make_global_registration("bufferx", "fast")
    rescue = make_global_registration("bufferx", "fast", repetition_check=False)
    assert closures.registrar.config.ambiguity.min_repetition_margin > 0
    assert rescue.registrar.config.ambiguity.min_repetition_margin == 0
    assert rescue.registrar.config.ambiguity.min_margin == closures.registrar.config.ambiguity.min_margin


def test_the_pipelines_registrations_cap_the_scans_and_can_skip_the_second_fit() -> None:
    """Two real 124k-point KITTI scans: the pipelines' registration subsamples them to SCAN_MAX_POINTS, and with
    ``measure_fit=False`` returns the same pose with BUFFER-X's own fit and no correspondence set instead of Open3D's
    fit on the inputs; the odometry's re-registration keeps every point, and each setting changes the caches' keys."""
    from bufferx_o3d.io import read_point_cloud
    from bufferx_o3d.pipelines.global_registration import (
        SCAN_MAX_POINTS,
        make_global_registration,
        registration_settings,
    )

    folder = shared_data("kitti00_seq")
    target, source = (np.asarray(read_point_cloud(folder / f"scan_00000{k}.ply")) for k in (0, 1))
    assert min(len(target), len(source)) > 2 * SCAN_MAX_POINTS  # the cap drops most of each scan
    measured = make_global_registration("bufferx", "fast", repetition_check=False)
    own = make_global_registration("bufferx", "fast", repetition_check=False, measure_fit=False)
    assert measured.registrar.config.max_points == own.registrar.config.max_points == SCAN_MAX_POINTS
    a, b = measured(source, target), own(source, target)
    np.testing.assert_allclose(np.asarray(a.transformation), np.asarray(b.transformation), atol=1e-12)
    assert len(a.correspondence_set) > 10_000 and len(b.correspondence_set) == 0
    assert 0 < b.fitness <= 1 and b.fitness != a.fitness
    assert b.fitness == pytest.approx(own.registrar.register(source, target).fitness)

    odometry = KissOdometry(OdometryConfig())
    assert odometry.rescue_registration().registrar.config.max_points == OdometryConfig().rescue_max_points
    assert OdometryConfig().rescue_max_points > len(target)  # every point of a scan
    small = KissOdometry(OdometryConfig(rescue_max_points=5_000)).rescue_registration()
    assert small.registrar.config.max_points == 5_000
    base = registration_settings("bufferx", "fast")
    assert registration_settings("bufferx", "fast", measure_fit=False) != base
    assert registration_settings("bufferx", "fast", max_points=5_000) != base


def test_a_sweep_shorter_than_the_time_between_scans_is_deskewed_by_its_share_of_the_motion(handheld) -> None:
    """A 10 Hz sensor recorded at 2 Hz: each sweep spans a fifth of the motion since the scan before. KISS-ICP
    deskews with the whole of it (a 5x over-correction); the odometry cuts it to the sweep's share (0.1 s of ns
    times over the 0.5 s between stamps), deskews a second time by the motion the step found, and does not deskew
    where no stamp says how far apart the scans are."""
    scans = sweep_skewed(handheld, 0.2)
    ate = {}
    # stamps 0.1 s apart: a sweep per scan, KISS-ICP's assumption; one pass: by the predicted motion only
    for name, period, passes in (("share", 0.5, 2), ("whole motion", 0.1, 2), ("one pass", 0.5, 1)):
        odometry = KissOdometry(OdometryConfig(deskew_passes=passes))
        poses = [odometry.register(pts, t, stamp=k * period) for k, (pts, t) in enumerate(scans)]
        ate[name] = absolute_trajectory_error(poses, list(handheld.poses))
        assert odometry.not_deskewed == []
        assert np.allclose(odometry.sweep_shares, 1.0 if name == "whole motion" else 0.2, atol=0.01)
    assert OdometryConfig().deskew_passes == 2
    # 0.026, 0.073, 1.4 m here: each at least 2x inside its bar
    assert ate["share"] < 0.75 * ate["one pass"] and ate["one pass"] < 0.5 * ate["whole motion"], ate
    # the keyframe the closures and the map use: the last scan without its sweep's motion, as the simulator saw it
    odometry = KissOdometry(OdometryConfig())
    for k, (pts, t) in enumerate(scans):
        odometry.register(pts, t, stamp=0.5 * k)
    bent, truth = scans[-1][0], handheld.scans[-1]
    off = {name: np.linalg.norm(cloud - truth, axis=1).mean() for name, cloud in
           (("bent", bent), ("deskewed", odometry.deskewed_scan))}  # fmt: skip
    assert off["deskewed"] < 0.5 * off["bent"], off
    unstamped = KissOdometry(OdometryConfig(estimate_sweep_share=False))
    for pts, t in scans:
        unstamped.register(pts, t)
    assert unstamped.not_deskewed == list(range(1, len(scans))) and unstamped.sweep_shares == []


def test_the_free_space_test_judges_a_bent_scan_at_the_pose_its_deskewing_passes_end_at(handheld) -> None:
    """A turning sweep bends each scan (a fifth of the motion between scans here). Deskewed by the prediction,
    a fast turn's scan is still bent and ICP's pose on it is off by the bend; judged there, right steps violate the
    previous scan's free space by 2-10 %. Judged at the pose the second pass ends at, no right step is refused:
    those the test alone flagged on the first pass are cleared."""
    from bufferx_o3d.pipelines.free_space import MAX_VIOLATION

    scans = sweep_skewed(handheld, 0.2)
    odometry = KissOdometry(OdometryConfig(max_free_space_violation=MAX_VIOLATION))
    poses = [odometry.register(pts, t, stamp=0.5 * k) for k, (pts, t) in enumerate(scans)]
    _every_step_right(poses, _truth(handheld), degrees=3.0)
    assert odometry.suspects, "no step was checked beyond the quiet ones"
    assert odometry.unrepaired == [] and odometry.distrusted == []
    assert odometry.cleared, "the first pass's bend flagged no step: the walk no longer tests the verdict's timing"
    # measured 0.0011 at most (0.024 when judged after the first pass only): 13x inside the bar
    assert max(odometry.violations) < 0.5 * MAX_VIOLATION, max(odometry.violations)


def test_without_stamps_the_sweeps_share_is_estimated_from_the_turning_steps(handheld) -> None:
    """The same bent walk with no stamps: nothing says the scans are 0.5 s apart. The first turning steps tell the
    share (0.2: the deskewing that makes consecutive scans keep each other's free space), the scans after them are
    deskewed with it, and the last one, as the closures and the map get it, lies near the simulator's unbent scan
    (without the estimate: not deskewed, bent)."""
    scans = sweep_skewed(handheld, 0.2)
    odometry = KissOdometry(OdometryConfig(estimate_sweep_share=False))
    for pts, t in scans:
        odometry.register(pts, t)
    assert odometry.estimated_share is None and odometry.deskewed_scan is None
    odometry = KissOdometry(OdometryConfig())
    for pts, t in scans:
        odometry.register(pts, t)
    assert odometry.estimated_share == pytest.approx(0.2, abs=0.07)  # 1/6 here (1/4 and 1/6 pass, 1/8 and 1/3 fail)
    first = odometry.not_deskewed[-1] + 1  # deskewed from the scan after the estimate on
    assert first <= 14 and odometry.not_deskewed == list(range(1, first))  # 13 here: five turning steps
    assert (
        np.allclose(odometry.sweep_shares, odometry.estimated_share)
        and len(odometry.sweep_shares) == len(scans) - first
    )
    bent, truth = scans[-1][0], handheld.scans[-1]
    off = {name: np.linalg.norm(cloud - truth, axis=1).mean() for name, cloud in
           (("bent", bent), ("deskewed", odometry.deskewed_scan))}  # fmt: skip
    assert off["deskewed"] < 0.5 * off["bent"], off
    # the keyframes taken before the estimate, deskewed by it afterwards (LoopClosingSLAM swaps them in), once
    raw = {k: pts for k, (pts, _) in enumerate(scans)}
    assert odometry.redeskew_due  # bufferx map builds its keyframe dict only then
    later = odometry.redeskew(raw)
    assert sorted(later) == list(range(1, first)) and odometry.redeskew(raw) == {} and not odometry.redeskew_due
    off = {k: (np.linalg.norm(raw[k] - handheld.scans[k], axis=1).mean(),
               np.linalg.norm(later[k] - handheld.scans[k], axis=1).mean()) for k in later}  # fmt: skip
    bent_off, deskewed_off = np.mean(list(off.values()), axis=0)  # 0.40 and 0.09 m here
    assert deskewed_off < 0.5 * bent_off, off


def test_a_sweeps_length_is_read_in_the_unit_that_makes_it_one():
    from bufferx_o3d.pipelines.odometry import sweep_seconds

    for scale in (1.0, 1e3, 1e6, 1e9):  # s, ms, us, ns
        assert sweep_seconds(np.linspace(0.0, 0.1, 50) * scale + 7 * scale) == pytest.approx(0.1)
    assert sweep_seconds(np.linspace(-0.1, 0.0, 50)) == pytest.approx(0.1)  # Velodyne: seconds before the last point
    assert sweep_seconds(np.zeros(10)) is None and sweep_seconds(np.array([0.0, 3.0])) is None


def test_the_slam_keyframes_taken_before_the_estimate_are_deskewed_by_it(handheld) -> None:
    """LoopClosingSLAM swaps in the keyframes the odometry deskews once the sweep's share is known: the scans
    before the estimate are no longer kept as bent as recorded (the loop closes on a walk's first scans)."""
    from bufferx_o3d.pipelines.slam import LoopClosingSLAM

    scans = sweep_skewed(handheld, 0.2)
    slam = LoopClosingSLAM(global_registration=_no_pose)
    for pts, t in scans:
        slam.add_scan(pts, t)
    odometry = slam._odometry
    assert odometry.estimated_share == pytest.approx(0.2, abs=0.07)
    before = range(1, odometry.not_deskewed[-1] + 1)
    bent = np.mean([np.linalg.norm(scans[k][0] - handheld.scans[k], axis=1).mean() for k in before])
    kept = np.mean([np.linalg.norm(slam.keyframes[k] - handheld.scans[k], axis=1).mean() for k in before])
    assert kept < 0.5 * bent, (kept, bent)  # 0.09 against 0.40 m
