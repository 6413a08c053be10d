"""Every bad input gets a clear error naming the problem."""

import json
import subprocess
import sys
import warnings

import numpy as np
import open3d as o3d
import pytest

from bufferx_o3d import BufferX, BufferXConfig, compute_bufferx_feature
from bufferx_o3d.io import as_points, read_point_cloud, write_point_cloud
from bufferx_o3d.validation import RefusalError
from bufferx_o3d.weights import WeightsError, load_network

GOOD = np.random.default_rng(0).random((500, 3))


@pytest.fixture(scope="module")
def reg(untrained_weights):
    return BufferX(BufferXConfig(), weights=untrained_weights)


@pytest.mark.parametrize(
    "cloud, message",
    [
        (np.zeros((0, 3)), "empty"),
        (np.array([[np.nan, 0, 0]] * 50 + list(GOOD[:50])), "NaN or inf"),
        (np.vstack([GOOD, [[np.inf, 1, 2]]]), "NaN or inf"),
        (GOOD[:5], "at least 16"),
        (np.ones((100, 3)), "coincide"),
        (np.outer(np.linspace(0, 1, 100), [1.0, 2.0, 3.0]), "collinear"),
        (GOOD[:, :2], r"\(N, 3\)"),
        (GOOD.T, "transpose|rows"),
        (np.array(["a", "b", "c"] * 30).reshape(-1, 3), "numeric"),
        (GOOD.reshape(-1), r"\(N, 3\)"),
    ],
)
def test_bad_clouds_raise_value_errors_naming_the_problem(reg, cloud, message):
    with pytest.raises(ValueError, match=message):
        reg.register(cloud, GOOD)
    with pytest.raises(ValueError, match=message):
        reg.register(GOOD, cloud)


def test_not_a_cloud_is_a_type_error():
    with pytest.raises(TypeError, match="expected an Open3D PointCloud"):
        as_points({"x": 1})


def test_dtypes_and_layouts_are_accepted():
    for arr in (
        GOOD.astype(np.float16),
        GOOD.astype(np.float32),
        (GOOD * 100).astype(np.int32),
        np.asfortranarray(GOOD),
        np.column_stack([GOOD, np.ones(len(GOOD))]),
    ):
        pts = as_points(arr)
        assert pts.shape == (500, 3) and pts.dtype == np.float64 and pts.flags.c_contiguous
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(GOOD))
    pcd.estimate_normals()
    assert as_points(pcd).shape == (500, 3)
    assert as_points(o3d.t.geometry.PointCloud(o3d.core.Tensor(GOOD))).shape == (500, 3)


def test_files_missing_empty_truncated_or_of_unknown_type(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        read_point_cloud(tmp_path / "missing.ply")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        read_point_cloud(tmp_path / "empty.ply")
    with pytest.raises(ValueError, match="unsupported suffix"):
        (tmp_path / "a.obj").write_text("v 0 0 0\n")
        read_point_cloud(tmp_path / "a.obj")
    ply = write_point_cloud(tmp_path / "a.ply", GOOD)
    data = ply.read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[: len(data) - 100])
    with pytest.raises(ValueError, match="truncated"):
        read_point_cloud(tmp_path / "cut.ply")
    (tmp_path / "junk.ply").write_bytes(b"\x00\x01garbage" * 10)
    with pytest.raises(ValueError, match="not a PLY"):
        read_point_cloud(tmp_path / "junk.ply")
    (tmp_path / "cut.bin").write_bytes(np.zeros(10, dtype=np.float32).tobytes())
    with pytest.raises(ValueError, match="truncated"):
        read_point_cloud(tmp_path / "cut.bin")
    (tmp_path / "blank.txt").write_text("# x y z\n\n   \n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's own warning must not reach the caller
        with pytest.raises(ValueError, match="no rows of numbers"):
            read_point_cloud(tmp_path / "blank.txt")
    (tmp_path / "bad.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(ValueError, match="npy"):
        read_point_cloud(tmp_path / "bad.npy")


def test_formats_round_trip(tmp_path):
    for suffix in (".ply", ".pcd", ".xyz", ".bin", ".npy", ".txt"):
        back = read_point_cloud(write_point_cloud(tmp_path / f"c{suffix}", GOOD))
        assert back.shape == GOOD.shape and np.abs(back - GOOD).max() < 1e-5, suffix


def test_without_bundled_weights_or_with_bad_ones_the_error_says_so(tmp_path, monkeypatch):
    import bufferx_o3d.weights as w

    monkeypatch.setattr(w, "BUNDLED_WEIGHTS", tmp_path / "none.pt")
    with pytest.raises(WeightsError, match="no bundled weights"):
        load_network(BufferXConfig())
    (tmp_path / "half.pt").write_bytes(b"PK\x03\x04half-written")
    with pytest.raises(WeightsError, match="corrupt"):
        BufferX(weights=tmp_path / "half.pt")


def test_feature_api_rejects_bad_scale_and_radius(untrained_weights):
    with pytest.raises(ValueError, match="scale"):
        compute_bufferx_feature(GOOD, scale="huge", weights=untrained_weights)
    with pytest.raises(ValueError, match="positive"):
        compute_bufferx_feature(GOOD, voxel_size=0.01, radius=-1.0, weights=untrained_weights)


@pytest.mark.parametrize(
    "cloud, cause",
    [
        (np.array([[np.nan, 0, 0]] * 50 + list(GOOD[:50])), "non_finite"),
        (GOOD[:5], "too_few_points"),
        (np.zeros((0, 3)), "too_few_points"),
        (np.ones((100, 3)), "coincident"),
        (np.outer(np.linspace(0, 1, 100), [1.0, 2.0, 3.0]), "linear"),
        (np.outer(GOOD[:, 0] * 10, [1.0, 0, 0]) + GOOD * 1e-5, "linear"),  # 10 m long, 10 um thick
        (GOOD * 1e30, "too_large"),  # was Open3D's "voxel_size is too small" from inside the bootstrapping
        (GOOD * 1e200, "too_large"),  # was numpy's LinAlgError: the covariance overflowed
    ],
)
def test_input_refusals_carry_their_cause(reg, cloud, cause):
    with pytest.raises(RefusalError) as info:
        reg.register(cloud, GOOD)
    assert info.value.cause == cause and str(info.value).startswith("source")


def corrupt_files(d):
    """A PLY whose header has a typo, an ASCII PLY whose body fails half-way, a PCD cut in half, a PCD header with
    two fields: the four ways Open3D's readers complain (from C++ to stdout, and RPly from C to stderr)."""
    write_point_cloud(d / "good.ply", GOOD)
    write_point_cloud(d / "good.pcd", GOOD)
    text = (d / "good.ply").read_bytes()
    (d / "typo.ply").write_bytes(text.replace(b"property double x", b"property doubl x"))
    (d / "body.ply").write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 20\nproperty float x\nproperty float y\nproperty float z\n"
        b"end_header\n1 2 3\nfoo bar\n"
    )
    pcd = (d / "good.pcd").read_bytes()
    (d / "cut.pcd").write_bytes(pcd[: len(pcd) // 2])
    (d / "fields.pcd").write_bytes(
        b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2\n"
    )
    return [d / "typo.ply", d / "body.ply", d / "cut.pcd", d / "fields.pcd"]


def test_open3d_verbosity_silences_its_own_warnings_but_not_rply(tmp_path, capfd):
    # Why the reader captures file descriptors: Open3D's verbosity reaches its C++ logger (stdout), not RPly (stderr).
    typo = corrupt_files(tmp_path)[0]
    capfd.readouterr()
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        assert len(o3d.io.read_point_cloud(str(typo)).points) == 0
    out, err = capfd.readouterr()
    assert "Open3D" not in out and "RPly" in err
    o3d.io.read_point_cloud(str(typo))
    out, err = capfd.readouterr()
    assert "[Open3D WARNING] Read PLY failed" in out


def test_corrupt_files_become_our_error_and_print_nothing(tmp_path, capfd):
    for path in corrupt_files(tmp_path):
        capfd.readouterr()
        with pytest.raises(ValueError, match="no points could be read.*the reader said"):
            read_point_cloud(path)  # the ASCII body that fails half-way used to give Open3D's uninitialised points
        assert capfd.readouterr() == ("", ""), path.name


def test_cli_prints_exactly_one_line_on_stderr_for_a_corrupt_file(tmp_path):
    for path in corrupt_files(tmp_path)[1:3]:  # the PLY that fails in its body (RPly and Open3D), the cut PCD
        out = subprocess.run(
            [sys.executable, "-m", "bufferx_o3d.cli", "register", str(path), str(tmp_path / "good.ply")],
            capture_output=True,
            text=True,
            timeout=300,
        )
        lines = out.stderr.splitlines()
        assert out.returncode == 2 and out.stdout == "", (path.name, out.stdout)
        assert len(lines) == 1 and lines[0].startswith(f"error: {path}: no points could be read"), out.stderr


def test_cli_quiets_python_warnings(capfd):
    from bufferx_o3d.cli import quiet_libraries

    with quiet_libraries():
        assert np.isinf(np.float64(1e308) * 10.0)  # a NumPy overflow RuntimeWarning
        warnings.warn("a library's UserWarning")
    assert capfd.readouterr().err == ""


def test_cli_names_the_cause_of_a_refusal(tmp_path, untrained_weights):
    rng = np.random.default_rng(0)
    write_point_cloud(tmp_path / "plane.ply", np.column_stack([rng.random((2000, 2)), np.zeros(2000)]))
    args = ["register", str(tmp_path / "plane.ply"), str(tmp_path / "plane.ply"), "--weights", str(untrained_weights)]
    out = subprocess.run([sys.executable, "-m", "bufferx_o3d.cli", *args, "--json"], capture_output=True, text=True)
    info = json.loads(out.stdout)
    assert out.returncode == 1 and info["cause"] == "flat" and "flat" in info["message"]
    assert out.stderr == ""  # --json: the one JSON object is all there is, nothing from the libraries around it


def test_an_ascii_pcd_with_a_missing_value_is_refused(tmp_path):
    # Open3D reads it without a word, filling the missing value with whatever its memory held
    head = b"VERSION 0.7\nFIELDS x y z i\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 3\nHEIGHT 1\n"
    (tmp_path / "short.pcd").write_bytes(head + b"POINTS 3\nDATA ascii\n0 0 0 1\n1 0 0 1\n0 1 0\n")
    with pytest.raises(ValueError, match="row 3 has 3 values, the header declares 4"):
        read_point_cloud(tmp_path / "short.pcd")
    (tmp_path / "few.pcd").write_bytes(head + b"POINTS 5\nDATA ascii\n0 0 0 1\n1 0 0 1\n0 1 0 1\n")
    with pytest.raises(ValueError, match="promises 5 points, the file has 3 rows"):
        read_point_cloud(tmp_path / "few.pcd")
    (tmp_path / "ok.pcd").write_bytes(head + b"POINTS 3\nDATA ascii\n0 0 0 1\n1 0 0 1\n0 1 0 1\n")
    assert read_point_cloud(tmp_path / "ok.pcd").shape == (3, 3)


def test_reading_in_threads_keeps_other_output_and_the_points(tmp_path, capfd):
    # The reader captures the process's stdout and stderr while Open3D reads; what other threads print meanwhile is
    # written back (none of it lost; lines printed during a read may come after later ones), and reads in parallel
    # threads each get their own file's points.
    from concurrent.futures import ThreadPoolExecutor

    paths = [write_point_cloud(tmp_path / f"c{k}.pcd", GOOD + k) for k in range(4)]
    with ThreadPoolExecutor(3) as pool:
        reads = pool.map(lambda k: read_point_cloud(paths[k % 4]) - k % 4, range(40))
        for k in range(200):
            print(f"marker {k}", flush=True)
        assert all(np.abs(r - GOOD).max() < 1e-6 for r in reads)
    out = capfd.readouterr().out.splitlines()
    assert sorted(ln for ln in out if ln.startswith("marker")) == sorted(f"marker {k}" for k in range(200))
