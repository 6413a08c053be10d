"""A grid of scale, density and shape: each cloud registered onto a rigidly moved copy of itself either registers with
the right pose or is refused with the cause its geometry has.

The expected outcome of a cell follows from how the cell was built (a segment is linear, a square is flat, a 1 mm
object is a 1 m object given in kilometres, 1,000 points over 100 km are sparse) and the documented order of the
causes (docs/robustness.md), never from a measurement of the cloud or a copy of the diagnosis's rules. A cell that
the geometry allows to register and that is refused is a failure.
"""

import numpy as np
import pytest

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.transforms import rotation_error, translation_error
from bufferx_o3d.weights import bundled_weights_available

from conftest import apply, rigid, shared_data

pytestmark = pytest.mark.skipif(not bundled_weights_available(), reason="bundled weights not present")

PRESET = "fast"  # the middle scale only, 1,000 keypoints
POINTS = (10, 1_000, 100_000)
EXTENTS = (1e-3, 1.0, 100.0, 1e5)  # metres
SHAPES = ("volumetric", "planar", "linear")
CHEAP_MILLION = (("volumetric", 1e-3), ("planar", 1.0), ("linear", 1.0))  # 10^6 points where refusals are cheap
CELLS = [(s, n, e) for s in SHAPES for n in POINTS for e in EXTENTS]
CELLS += [(s, 1_000_000, e) for s, e in CHEAP_MILLION]

BUILT = {
    1e-3: "kilometres",  # a 1 m object given in km: 1 mm across, its points micrometres apart
    1.0: "metres",  # an object
    100.0: "metres",  # a street-sized cloud
    1e5: "millimetres",  # a 100 m cloud given in mm: 100 km across, no point within metres of another
}
"""what each extent was built as"""
TOO_FEW_FOR_MILLIMETRES = 1_000
"""points: as a 100 m scene in millimetres, 1,000 points give a patch of the local scale (0.5 % of the cloud) five
points, under the documented 16, so they are merely sparse; 100,000 points would be a registrable scene in metres"""


def expected(shape: str, n: int, extent: float) -> str:
    """The outcome of the cell built as ``shape`` with ``n`` points over ``extent`` metres: 'registers' or the cause
    of its refusal, the first of the documented order that its construction gives it."""
    if n < 16:  # built under the documented minimum of 16 points
        return "too_few_points"
    if shape == "linear":  # built on a segment
        return "linear"
    if BUILT[extent] == "kilometres":
        return "units_km"
    if BUILT[extent] == "millimetres":
        return "too_sparse" if n <= TOO_FEW_FOR_MILLIMETRES else "units_mm"
    if shape == "planar":  # built exactly flat: only where its points happen to lie fixes its in-plane motion
        return "flat"
    return "registers"


@pytest.fixture(scope="module")
def reg():
    return BufferX(BufferXConfig.preset(PRESET))


@pytest.fixture(scope="module")
def object_mesh():
    from bufferx_o3d.sim.scenes.objects import build_object

    return build_object(np.random.default_rng(3), "mechanical_part").mesh


def make_cloud(shape: str, n: int, extent: float, mesh, rng: np.random.Generator) -> np.ndarray:
    """``n`` points whose largest side is ``extent``: the surface of a simulated mechanical part (volumetric),
    uniform in a square (planar) or on a segment (linear)."""
    if shape == "volumetric":
        v, f = mesh.vertices.astype(np.float64), mesh.triangles.astype(np.int64)
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        tri = rng.choice(len(f), n, p=area / area.sum())
        u, w = rng.random((2, n))
        flip = u + w > 1
        u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
        pts = a[tri] + u[:, None] * (b[tri] - a[tri]) + w[:, None] * (c[tri] - a[tri])
        return (pts - pts.min(axis=0)) / np.ptp(pts, axis=0).max() * extent
    if shape == "planar":
        return np.column_stack([rng.random((n, 2)) * extent, np.zeros(n)])
    return np.outer(rng.random(n) * extent, [1.0, 0.0, 0.0])


@pytest.mark.parametrize("shape, n, extent", CELLS, ids=[f"{s}-{n:g}pts-{e:g}m" for s, n, e in CELLS])
def test_each_cell_registers_or_names_its_cause(reg, object_mesh, shape, n, extent):
    rng = np.random.default_rng([SHAPES.index(shape), n, int(np.log10(extent)) + 3])
    src = make_cloud(shape, n, extent, object_mesh, rng)
    T = rigid(rng, 0.1 * extent)
    tgt = apply(T, src)
    want = expected(shape, n, extent)
    try:
        r = reg.register(src, tgt)
    except ValueError as exc:
        assert want != "registers", f"refused although the geometry allows registration: {exc}"
        assert getattr(exc, "cause", None) == want, str(exc)
        return
    if want == "registers":
        assert r.success, f"the geometry allows registration, but: {r.message}"
        assert translation_error(r.transformation, T) < 0.01 * extent
        assert rotation_error(r.transformation, T) < 1.0
    else:
        assert not r.success and np.array_equal(r.transformation, np.eye(4))
        assert r.cause == want, r.message


def test_a_planar_cloud_of_100_points_over_32_km_is_called_sparse_and_flat():
    rng = np.random.default_rng(28)
    plane = np.column_stack([rng.random((100, 2)) * 32_000, np.zeros(100)])
    r = BufferX().register(plane, plane)
    assert not r.success and r.cause == "too_sparse"
    assert "too sparse" in r.message and "flat" in r.message and "100 points" in r.message
    assert "metres" not in r.message  # the units are right; nothing tells the user to convert them


@pytest.mark.parametrize(
    "extent, noise", [(1.0, 2e-4), (1.0, 2e-3), (10.0, 2e-3)], ids=["1m-0.2mm", "1m-2mm", "10m-2cm"]
)
def test_a_noisy_plane_is_named_flat(reg, extent, noise):
    """Two scans of one plane, each with its own Gaussian noise across it (noise x extent, standard deviation): no
    exact plane, so they pass the checks before the search; the search finds no pose, and the refusal names the
    plane, not a missing overlap."""
    rng = np.random.default_rng([int(extent), int(noise * 1e4)])
    n = 30_000
    scans = [np.column_stack([rng.random((n, 2)) * extent, rng.normal(0.0, noise * extent, n)]) for _ in range(2)]
    lam = np.linalg.svd(scans[0] - scans[0].mean(axis=0), compute_uv=False) ** 2
    assert 1e-8 < lam[2] / lam[0] < 1e-4  # thicker than an exact plane, within 1 % of its length
    r = reg.register(scans[0], apply(rigid(rng, 0.1 * extent), scans[1]))
    assert not r.success and np.array_equal(r.transformation, np.eye(4))
    assert r.cause == "flat" and "noisy plane" in r.message, r.message


def test_unrelated_real_scans_are_named_no_overlap(reg):
    """The real room against the real street: neither is a plane (the room's points lie 0.26 m from their best
    plane over 3 m), so a search that finds nothing says the clouds share no part, whatever the patch radius the
    street gives the pair."""
    from bufferx_o3d.datasets.samples import load_shared_samples

    pairs = {p.dataset: p for p in load_shared_samples(shared_data())}
    room, street = pairs["3dmatch-sample"], pairs["kitti-sample"]
    for source, target in ((room.source, street.target), (street.source, room.target)):
        r = reg.register(source, target)
        assert not r.success and r.cause == "no_overlap", r.message
