"""Many sessions into one map: retrieval candidates, BUFFER-X verification (in process and on Ray), consensus,
one GTSAM graph; a session from another scene left out; a dead Ray worker's jobs retried; a corrupt scan
file skipped."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from bufferx_o3d.io import write_point_cloud
from bufferx_o3d.metrics import absolute_trajectory_error, registration_error
from bufferx_o3d.pipelines.closure_consistency import ClosureConsistencyConfig
from bufferx_o3d.pipelines.global_registration import make_global_registration
from bufferx_o3d.pipelines.loop_closure import LoopClosure, LoopClosureConfig, odometry_inconsistency
from bufferx_o3d.pipelines.multi_session import (
    MultiSessionConfig,
    Session,
    SessionAlignmentError,
    align_sessions,
    map_sessions,
    revisit_jobs,
)
from bufferx_o3d.pipelines.odometry import compute_odometry
from bufferx_o3d.pipelines.place_recognition import BufferXPlaceConfig, BufferXPlaceDescriptor
from bufferx_o3d.pipelines.scale import compute_registration_scale
from bufferx_o3d.pipelines.sequence import read_scan_folder, read_scan_folder_named
from bufferx_o3d.pipelines.session_consensus import agreeing_group, support
from bufferx_o3d.pipelines.verification import (
    InProcessEngine,
    RayEngine,
    RegistrationFactory,
    VerificationJob,
    make_engine,
)
from bufferx_o3d.sampling import voxel_down
from bufferx_o3d.transforms import inverse
from bufferx_o3d.weights import bundled_weights_available

pytestmark = pytest.mark.skipif(not bundled_weights_available(), reason="needs the bundled BUFFER-X weights")

FRAMES = 14


@pytest.fixture(scope="module")
def drives():
    from bufferx_o3d.pipelines.simulation import simulate_drives

    # Tuning seed 2: S0 (VLP-16) and S1 (OS0-128, a lap later and 6 scans on) share 8 places; S2 is another scene.
    same = simulate_drives("kitti-like", [("vlp16", 0, 0, FRAMES), ("os0_128", 1, 6, FRAMES)], seed=2)
    other = simulate_drives("kitti-like", [("os1_64", 0, 0, FRAMES)], seed=502)
    return [
        type(d)([voxel_down(s, 0.15) for s in d.scans], d.poses, d.sensor)  # thinned for a quick test
        for d in same + other
    ]


@pytest.fixture(scope="module")
def register():
    return make_global_registration("bufferx", "fast", device="cpu")


@pytest.fixture(scope="module")
def descriptor_cache(tmp_path_factory) -> Path:
    """One place-descriptor cache for the module: a scan described by one test is read back by the next."""
    return tmp_path_factory.mktemp("descriptors")


@pytest.fixture(scope="module")
def sessions(drives):
    return [Session(d.scans, compute_odometry(d.scans)) for d in drives]


def test_sessions_merge_by_retrieval_and_a_foreign_session_stays_out(
    descriptor_cache, drives, sessions, register
) -> None:
    cfg = MultiSessionConfig(max_verifications=5)
    describer = BufferXPlaceDescriptor(BufferXPlaceConfig(num_keypoints=96))
    result = map_sessions(sessions, register, cfg, describer=describer, cache=descriptor_cache)
    assert result.aligned() == [0, 1]
    assert 2 in result.unaligned and "agreeing closures" in result.unaligned[2]
    assert result.poses[2] is None and result.T_map_session[2] is None
    # the 5 most similar pairs, and the map's first scan against its most similar scan of the session
    assert len(result.closures[1]) in (5, 6) and any(c.i == 0 for c in result.closures[1])
    assert len(result.consensus[1]) >= 2
    gt0 = drives[0].poses[0]
    err = registration_error(result.T_map_session[1], inverse(gt0) @ drives[1].poses[0])
    assert err.rte < 0.5 and err.rre < 2.0, err
    est = result.poses[0] + result.poses[1]
    ref = [inverse(gt0) @ T for T in drives[0].poses + drives[1].poses]
    assert absolute_trajectory_error(est, ref, align=False) < 0.5
    # Map keyframes name (session, scan); every consensus closure joins a scan of S0 to one of S1.
    assert all(result.keyframes[c.i][0] == 0 for c in result.consensus[1])
    assert len(list(descriptor_cache.glob("*.npy"))) == 3 * FRAMES  # every keyframe described and cached
    assert result.revisits == [[], [], []]  # 14 m sessions: no scan lies 50 m of path back from another
    assert set(result.timings) == {"descriptors", "retrieval", "verification", "pose_graph"}


def test_two_sessions_align_on_places_and_a_foreign_session_is_refused(drives, sessions, register) -> None:
    cfg = MultiSessionConfig(keyframes_per_session=4)  # 4 evenly spaced keyframes per session: 16 pairs
    result = align_sessions(sessions[0], sessions[1], register, cfg)
    places = [(sessions[0].poses[c.i][:3, 3], sessions[1].poses[c.j][:3, 3]) for c in result.consensus]
    assert len(result.consensus) >= 2 and support(result.consensus, range(len(result.consensus)), places, 3.0) >= 2
    gt0 = drives[0].poses[0]
    err = registration_error(result.T_a_b, inverse(gt0) @ drives[1].poses[0])
    assert err.rte < 0.5 and err.rre < 2.0, err
    # The graph holds the odometry chains and the consensus closures only.
    assert len(result.graph.edges) == 2 * (FRAMES - 1) + len(result.consensus)
    # the foreign session on fewer keyframes: fewer pairs can only give fewer chances to align it wrongly
    with pytest.raises(SessionAlignmentError, match="distinct places"):
        align_sessions(sessions[0], sessions[2], register, MultiSessionConfig(keyframes_per_session=3))


def test_agreeing_closures_closer_than_the_place_separation_count_as_one_place(
    descriptor_cache, sessions, register
) -> None:
    # S1 shares 8 m of street with S0: its closures agree, but no two lie 20 m apart, so they back one place.
    cfg = MultiSessionConfig(
        max_verifications=5,
        consensus_place_separation=20.0,
        consensus_place_fraction=10.0,
        consensus_place_range_factor=10.0,
    )
    describer = BufferXPlaceDescriptor(BufferXPlaceConfig(num_keypoints=96))
    result = map_sessions(sessions[:2], register, cfg, describer=describer, cache=descriptor_cache)
    assert result.aligned() == [0]
    assert "agreeing closures at 1 distinct places (more than 20.0 m apart" in result.unaligned[1], result.unaligned
    assert sum(c.accepted for c in result.closures[1]) >= 2  # they were accepted, and agreed, yet do not suffice


def _closure(i: int, j: int) -> LoopClosure:
    return LoopClosure(i, j, np.eye(4), 0.5, 0.1, 500, True, "accepted")


def test_support_counts_places_further_apart_than_the_separation_on_both_sides() -> None:
    line = [np.array([x, 0.0, 0.0]) for x in (0.0, 1.0, 2.0, 40.0)]
    closures = [_closure(k, 10 + k) for k in range(4)]
    at = [(p, p) for p in line]  # map keyframe and session scan at the same positions
    assert support(closures, range(4)) == 4  # distinct keyframes and scans: four, however close
    assert support(closures, range(4), at, 5.0) == 2  # 0, 1, 2 m are one place; 40 m is another
    assert support(closures, range(3), at, 5.0) == 1
    assert support(closures, range(4), at, 50.0) == 1
    # far apart in the map but at one place of the session (a look-alike seen twice): one place
    at_session_same = [(line[k], np.zeros(3)) for k in range(4)]
    assert support(closures, range(4), at_session_same, 5.0) == 1
    # the same map keyframe matched to scans 40 m apart: still one place
    same_keyframe = [_closure(7, 10), _closure(7, 11)]
    assert support(same_keyframe, range(2), [(line[0], line[0]), (line[0], line[3])], 5.0) == 1


def test_the_session_consensus_reads_a_nested_closure_consistency_config_and_the_flat_keys_still_load() -> None:
    cfg = MultiSessionConfig()
    assert isinstance(cfg.consensus, ClosureConsistencyConfig)
    assert (cfg.consensus.translation, cfg.consensus.translation_per_metre) == (1.0, 0.02)
    # a partial dict keeps the session's 0.02 m per metre, not the within-trajectory 0.1
    partial = MultiSessionConfig.model_validate({"consensus": {"translation": 2.0}})
    assert (partial.consensus.translation, partial.consensus.translation_per_metre) == (2.0, 0.02)
    flat = MultiSessionConfig.model_validate({"consensus_translation": 2.0, "consensus_rotation_deg_per_metre": 0.3})
    assert flat.consensus == partial.consensus.model_copy(update={"rotation_deg_per_metre": 0.3})
    assert MultiSessionConfig.model_validate(cfg.model_dump()) == cfg
    with pytest.raises(ValueError, match="both given"):
        MultiSessionConfig.model_validate({"consensus_translation": 2.0, "consensus": {"translation": 3.0}})
    assert (cfg.place_separation(1000.0), cfg.place_separation(40.0)) == (30.0, 10.0)
    assert cfg.place_separation(1000.0, scene_range=6.0) == 6.0  # indoors: one scan radius


def test_the_consensus_prefers_the_group_backed_by_more_places_over_the_larger_group() -> None:
    # Three closures a metre apart agree on one alignment; two closures 40 m apart (along x only) on another.
    xs = (0.0, 1.0, 2.0, 10.0, 50.0)
    poses = [np.eye(4) for _ in xs]
    for T, x in zip(poses, xs):
        T[0, 3] = x
    closures = [_closure(k, k) for k in range(5)]
    shifted = np.eye(4)
    shifted[0, 3] = 100.0
    implied = [shifted, shifted, shifted, np.eye(4), np.eye(4)]
    places = [(0, x, x) for x in xs]
    at = [(T[:3, 3], T[:3, 3]) for T in poses]
    group = agreeing_group(closures, implied, places, at, MultiSessionConfig().consensus, 30.0)
    assert sorted(group) == [3, 4]
    assert support(closures, group, at, 30.0) == 2
    assert support(closures, [0, 1, 2], at, 30.0) == 1


def test_the_consensus_holds_only_closures_that_all_agree_with_each_other() -> None:
    # Closure 0 agrees with 1 and with 2 (each 0.8 m off it), but 1 and 2 are 1.6 m apart: more than the 1 m
    # (+ 2 % of the 0 m of path between them) allowed. Agreeing with one closure is not enough: the consensus is a
    # set in which every two closures agree (a clique, as in PCM), never all the closures that agree with one.
    poses = [np.eye(4) for _ in range(3)]
    closures = [_closure(k, k) for k in range(3)]
    implied = [np.eye(4) for _ in range(3)]
    implied[1][1, 3], implied[2][1, 3] = 0.8, -0.8
    places = [(0, 0.0, 0.0)] * 3
    at = [(T[:3, 3], T[:3, 3]) for T in poses]
    group = agreeing_group(closures, implied, places, at, MultiSessionConfig().consensus, 0.0)
    assert len(group) == 2 and 0 in group


def test_shared_route_drives_meet_only_along_the_shared_street() -> None:
    from bufferx_o3d.pipelines.simulation import simulate_shared_route_drives

    # 40-scan drives sharing ~16 m: S0 reaches it after 24 m, S1 after 8 m; S1 starts where S0 never is.
    drives = simulate_shared_route_drives("kitti-like", [("vlp16", 24.0, 40, False), ("vlp16", 8.0, 40, False)], 2, 16)
    assert [len(d.scans) for d in drives] == [40, 40] and all(len(s) > 100 for d in drives for s in d.scans)
    a, b = (np.array([T[:3, 3] for T in d.poses]) for d in drives)
    near = np.linalg.norm(b[:, None, :2] - a[None, :, :2], axis=2).min(axis=1) < 5.0
    assert 8 <= near.sum() <= 30 and not near[0] and near[12]  # S1's scan 12 lies on the shared street
    assert np.linalg.norm(a[24, :2] - b[8, :2]) < 5.0  # both reach its start there


def test_evenly_spaced_candidates_remain_an_option(sessions, register) -> None:
    cfg = MultiSessionConfig(candidates="evenly_spaced", keyframes_per_session=2)
    result = map_sessions(sessions[:2], register, cfg)
    assert result.num_verifications == 4
    assert result.timings["descriptors"] == 0.0


def test_revisit_jobs_pair_a_scan_with_its_look_alike_far_enough_back() -> None:
    rng = np.random.default_rng(0)
    desc = rng.normal(size=(40, 16))
    desc[35] = desc[2] + 0.01 * rng.normal(size=16)  # scan 35 sees the place of scan 2 again
    desc[12] = desc[10] + 0.001 * rng.normal(size=16)  # a near twin only 2 m back: odometry links them already
    lengths = np.arange(40.0)  # one metre per scan
    describer = BufferXPlaceDescriptor(BufferXPlaceConfig(sectors=0))  # cosine distances of plain vectors
    jobs = revisit_jobs(describer, desc, lengths, min_travel=20.0, budget=1)
    assert jobs == [VerificationJob(2, 35)]
    for job in revisit_jobs(describer, desc, lengths, min_travel=20.0, budget=10):
        assert lengths[job.j] - lengths[job.i] >= 20.0
    assert revisit_jobs(describer, desc, lengths, min_travel=50.0, budget=4) == []


def test_a_revisit_further_from_odometry_than_any_drift_is_rejected() -> None:
    cfg = LoopClosureConfig()
    T = np.eye(4)
    T[0, 3] = 40.0
    # 100 m of path allow 5 m + 30 m: 40 m off is too much, 30 m is not (the consistency test decides then)
    assert odometry_inconsistency(T, np.eye(4), 100.0, cfg).startswith("further from odometry than any drift: 40.00 m")
    T[0, 3] = 30.0
    assert odometry_inconsistency(T, np.eye(4), 100.0, cfg) == ""


def _jobs_and_scans(sessions):
    a, b = sessions[0], sessions[1]
    jobs = [VerificationJob(8, 2), VerificationJob(10, 4), VerificationJob(0, 13)]  # two true places, one not
    targets = {j.i: a.scans[j.i] for j in jobs}
    sources = {j.j: b.scans[j.j] for j in jobs}
    return jobs, targets, sources, compute_registration_scale(sources[2], targets[8])


def _same(x, y) -> None:
    """The same closures: decisions, reasons and correspondence counts exactly, poses and fitness to float
    rounding (numpy's SIMD sums depend on an array's memory alignment, which Ray's object store changes)."""
    assert [(c.i, c.j, c.accepted, c.reason, c.num_correspondences) for c in x] == [
        (c.i, c.j, c.accepted, c.reason, c.num_correspondences) for c in y
    ]
    for c, d in zip(x, y):
        np.testing.assert_allclose(c.T_i_j, d.T_i_j, rtol=0, atol=1e-9)
        assert abs(c.fitness - d.fitness) < 1e-12


@pytest.fixture(scope="module")
def in_process(sessions, register):
    jobs, targets, sources, scale = _jobs_and_scans(sessions)
    return InProcessEngine(register).verify(jobs, targets, sources, scale, LoopClosureConfig())


@pytest.fixture(scope="module")
def ray_session():
    ray = pytest.importorskip("ray", reason="the 'ray' extra is not installed (make test installs it)")
    ray.init(
        num_cpus=1,
        include_dashboard=False,
        log_to_driver=False,
        object_store_memory=128 * 2**20,
        runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join(sys.path)}},
    )
    yield ray
    ray.shutdown()


def test_ray_engine_gives_the_in_process_closures(ray_session, sessions, in_process) -> None:
    assert [c.accepted for c in in_process] == [True, True, False]
    jobs, targets, sources, scale = _jobs_and_scans(sessions)
    engine = make_engine("ray", factory=RegistrationFactory("bufferx", "fast"))
    _same(engine.verify(jobs, targets, sources, scale, LoopClosureConfig()), in_process)


class DiesOnce:
    """A registration factory whose first worker dies (hard, no exception) on its first job."""

    def __init__(self, marker: str):
        self.marker = marker

    def __call__(self):
        inner = RegistrationFactory("bufferx", "fast")()
        marker = self.marker

        def register(source, target):
            if not os.path.exists(marker):
                Path(marker).write_text(str(os.getpid()))
                os._exit(1)  # the worker process dies mid-job
            return inner(source, target)

        return register


def test_a_dead_ray_worker_has_its_jobs_retried(ray_session, tmp_path, sessions, in_process) -> None:
    ray_session.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    marker = tmp_path / "died"
    jobs, targets, sources, scale = _jobs_and_scans(sessions)
    engine = RayEngine(DiesOnce(str(marker)), max_retries=2)
    _same(engine.verify(jobs, targets, sources, scale, LoopClosureConfig()), in_process)
    assert marker.is_file()  # a worker did die, and the run still finished with the same closures


def test_engine_choice_is_checked() -> None:
    with pytest.raises(ValueError, match="unknown engine"):
        make_engine("spark")
    with pytest.raises(ValueError, match="picklable factory"):
        make_engine("ray")


def test_a_corrupt_scan_file_is_skipped_with_a_warning_naming_it(tmp_path, drives) -> None:
    for k in range(3):
        write_point_cloud(tmp_path / f"{k:06d}.bin", drives[0].scans[k])
    (tmp_path / "000001.bin").write_bytes(b"\x00" * 7)  # truncated: not a whole float32 x y z i row
    with pytest.warns(UserWarning, match="000001.bin"):
        named = read_scan_folder_named(tmp_path)
    assert [p.name for p, _ in named] == ["000000.bin", "000002.bin"]
    with pytest.warns(UserWarning, match="000001.bin"):
        assert len(read_scan_folder(tmp_path, skip_unreadable=True)) == 2
    with pytest.raises(ValueError, match="000001.bin"):
        read_scan_folder(tmp_path)


def test_read_only_scans_register(drives, register) -> None:
    # Ray hands workers read-only arrays from its object store; Open3D's Vector3dVector refuses those.
    a, b = (np.array(d.scans[0]) for d in drives[:2])
    a.flags.writeable = b.flags.writeable = False
    result = register(a, b)
    assert np.asarray(result.transformation).shape == (4, 4)
