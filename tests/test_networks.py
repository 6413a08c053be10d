import numpy as np
import pytest
import torch

from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.networks import BufferXNet, soft_argmax_offset, yaw_rotation
from bufferx_o3d.patch_embedder import extract_patches, rotation_to_z, spherical_voxelize
from bufferx_o3d.weights import bundled_weights_available, load_network, untrained_network

from conftest import random_rotation

CFG = BufferXConfig()


def rz(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def surface_cloud(rng, n=20000):
    """A bumpy surface with a box on it: enough structure for distinct patches."""
    xy = rng.random((n, 2)) * 2 - 1
    z = 0.1 * np.sin(3 * xy[:, 0]) * np.cos(2 * xy[:, 1])
    box = (np.abs(xy[:, 0] - 0.2) < 0.25) & (np.abs(xy[:, 1] + 0.1) < 0.15)
    z[box] += 0.2
    return np.column_stack([xy, z])


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return untrained_network(CFG, seed=3)


def test_k_sector_rotation_about_z_shifts_the_cylindrical_map_by_k(net):
    # Points drawn away from sector borders, so float rounding cannot move one across a border.
    rng = np.random.default_rng(0)
    W = CFG.patch.sectors
    az = 2 * np.pi * (rng.integers(W, size=(6, 512)) + rng.uniform(-0.45, 0.45, size=(6, 512))) / W
    el = rng.uniform(0.2, np.pi - 0.2, size=(6, 512))
    rho = rng.uniform(0.05, 0.95, size=(6, 512))
    pts = torch.from_numpy(
        np.stack([rho * np.sin(el) * np.cos(az), rho * np.sin(el) * np.sin(az), rho * np.cos(el)], -1)
    )
    for k in (1, 3, 7):
        R = torch.from_numpy(rz(2 * np.pi * k / CFG.patch.sectors))
        with torch.no_grad():
            d1, m1 = net.descriptor(pts.float())
            d2, m2 = net.descriptor((pts @ R.T).float())
        assert torch.allclose(torch.roll(m1, k, dims=-1), m2, atol=1e-4)
        assert torch.allclose(d1, d2, atol=1e-4)


def test_descriptor_is_invariant_to_arbitrary_rotations_of_the_input(net):
    rng = np.random.default_rng(1)
    cloud = surface_cloud(rng)
    kps = cloud[rng.choice(len(cloud), 32, replace=False)] * [0.6, 0.6, 1]
    kps = cloud[np.argmin(np.linalg.norm(cloud[None] - kps[:, None], axis=-1), axis=1)]
    viewpoint = np.array([0.0, 0.0, 3.0])
    p1 = extract_patches(cloud, kps, 0.3, CFG.patch, np.random.default_rng(7), viewpoint=viewpoint)
    R = random_rotation(np.random.default_rng(2))
    t = np.array([0.3, -2.0, 1.0])
    moved, kps2, vp2 = cloud @ R.T + t, kps @ R.T + t, R @ viewpoint + t
    p2 = extract_patches(moved, kps2, 0.3, CFG.patch, np.random.default_rng(7), viewpoint=vp2)
    with torch.no_grad():
        d1, _ = net.descriptor(p1.points)
        d2, _ = net.descriptor(p2.points)
    cos = (d1 * d2).sum(-1)
    assert cos.mean() > 0.97 and cos.min() > 0.85, cos
    # the reference axes rotate with the cloud: R_p2 = R_yaw R_p1 R^T for some yaw about z
    rel = p2.rotations.numpy() @ R @ np.transpose(p1.rotations.numpy(), (0, 2, 1))
    agree = np.abs(rel[:, 2, :] - [0, 0, 1]).max(axis=1) < 0.15  # patches are random subsets of the ball
    assert agree.mean() > 0.8, rel[~agree][:, 2]


def test_rotation_to_z_maps_axes_onto_z():
    axes = torch.from_numpy(np.random.default_rng(0).normal(size=(100, 3)))
    axes = torch.cat([axes, torch.tensor([[0, 0, 1.0], [0, 0, -1.0]], dtype=axes.dtype)])
    axes = axes / axes.norm(dim=1, keepdim=True)
    R = rotation_to_z(axes)
    z = (R @ axes[:, :, None]).squeeze(-1)
    assert torch.allclose(z, torch.tensor([0, 0, 1.0], dtype=z.dtype).expand_as(z), atol=1e-9)
    assert torch.allclose(torch.det(R), torch.ones(len(R), dtype=R.dtype), atol=1e-9)


def test_spherical_voxelization_bins_every_point_into_the_grid():
    pts = torch.from_numpy(np.random.default_rng(0).uniform(-0.57, 0.57, size=(3, 512, 3))).float()
    cell, local = spherical_voxelize(pts, CFG.patch)
    n_cells = CFG.patch.radial * CFG.patch.height * CFG.patch.sectors
    assert cell.min() >= 0 and cell.max() < n_cells
    assert local.abs().max() < 3.5  # offsets from the cell centre, about unit scale


def test_cost_volume_net_and_soft_argmax_shapes_and_wraparound(net):
    maps = torch.nn.functional.normalize(
        torch.randn(4, CFG.patch.descriptor_dim, CFG.patch.height, CFG.patch.sectors), dim=1
    )
    with torch.no_grad():
        scores = net.pose(maps, torch.roll(maps, 5, dims=-1))
    assert scores.shape == (4, CFG.patch.sectors)
    # soft-argmax around the wrap-around: mass on shifts 19 and 0 gives ~19.5, not ~10
    s = torch.full((1, 20), -50.0)
    s[0, 19] = s[0, 0] = 10.0
    assert soft_argmax_offset(s).item() == pytest.approx(19.5, abs=1e-3) or soft_argmax_offset(
        s
    ).item() == pytest.approx(-0.5, abs=1e-3)
    R = yaw_rotation(torch.tensor([5.0]), 20)[0].numpy()
    assert np.allclose(R, rz(np.pi / 2), atol=1e-9)


def test_parameter_counts_are_those_of_the_bundled_checkpoint():
    # The documented sizes (docs/how-it-works.md: descriptor 98k, 3DCCN 4k). A change of the architecture changes
    # them, and the bundled weights must then be re-trained: this test says so instead of a load error later.
    counts = BufferXNet(CFG.patch).num_parameters()
    assert counts == {"descriptor": 98_097, "pose": 3_769}
    if bundled_weights_available():
        assert load_network(CFG).num_parameters() == counts


def _with_random_batchnorm_statistics(net, seed=0):
    """BatchNorm layers with non-trivial running statistics and affine terms, and LayerNorms with non-trivial affine
    terms, so that folding them is tested."""
    g = torch.Generator().manual_seed(seed)
    for m in net.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.3)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.weight.data.copy_(torch.randn(m.num_features, generator=g))
            m.bias.data.copy_(torch.randn(m.num_features, generator=g) * 0.2)
        if isinstance(m, torch.nn.LayerNorm):
            m.weight.data.copy_(torch.randn(m.weight.shape, generator=g))
            m.bias.data.copy_(torch.randn(m.bias.shape, generator=g) * 0.5)
    return net.eval()


def _unit_ball_points(n_patches, seed):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(n_patches, 512, 3, generator=g) * 2 - 1
    return pts / pts.norm(dim=-1, keepdim=True).clamp_min(1.0)


def _descriptor_reference(d, pts):
    """Mini-SpinNet written out directly: a dense (B, C, R, H, W) grid of per-cell maxima, the (R, 3, 3) 3-D conv with
    circular padding along azimuth, then 2-D convs with F.pad, BatchNorm and ReLU as separate layers."""
    import torch.nn.functional as F

    cfg = d.cfg
    R, H, W = cfg.radial, cfg.height, cfg.sectors
    cell, local = spherical_voxelize(pts, cfg)
    feats = d.point_layer(local)  # Linear, LayerNorm, ReLU, Linear
    B, N, C = feats.shape
    r, h, w = cell % R, (cell // R) // W, (cell // R) % W  # the documented numbering (h * W + w) * R + r
    grid = torch.zeros(B, C, R, H, W)
    for b in range(B):
        for i in range(N):
            cur = grid[b, :, r[b, i], h[b, i], w[b, i]]
            grid[b, :, r[b, i], h[b, i], w[b, i]] = torch.maximum(cur, F.relu(feats[b, i]))
    x = F.conv3d(F.pad(grid, (1, 1, 0, 0, 0, 0), mode="circular"), d.radial_conv.weight, padding=(0, 1, 0)).squeeze(2)
    x = d.radial_bn(x)
    for layer in d.cyl_convs:
        x = layer.conv(F.pad(F.relu(x), (1, 1, 0, 0), mode="circular"))
        x = layer.bn(x) if layer.bn is not None else x
    cmap = F.normalize(x, dim=1)
    att = d.attention(cmap).flatten(1).softmax(dim=1)
    return F.normalize((cmap.flatten(2) * att[:, None, :]).sum(-1), dim=1), cmap


@pytest.mark.parametrize("fused", [False, True])
def test_descriptor_equals_the_direct_form_with_a_dense_grid_and_3d_conv(fused):
    """The flat amax pool, the (h, w, r) cell layout read as channels-last R*C channels and the radial conv as a 2-D
    conv are the dense spherical grid and the (R, 3, 3) 3-D conv of the description, for trained and fused nets."""
    from bufferx_o3d.networks import fuse_for_inference

    net = _with_random_batchnorm_statistics(untrained_network(CFG, seed=9))
    model = fuse_for_inference(net) if fused else net
    pts = _unit_ball_points(3, seed=2)
    with torch.no_grad():
        ref_d, ref_m = _descriptor_reference(net.descriptor, pts)
        d, m = model.descriptor(pts)
    assert torch.allclose(m, ref_m, atol=1e-4) and torch.allclose(d, ref_d, atol=1e-5)


def test_spherical_cells_are_numbered_elevation_azimuth_radial():
    """cell = (h * W + w) * R + r for points well inside their cells (the numbering the network's layout relies on)."""
    R, H, W = CFG.patch.radial, CFG.patch.height, CFG.patch.sectors
    g = np.random.default_rng(3)
    r, h, w = g.integers(R, size=400), g.integers(H, size=400), g.integers(W, size=400)
    rho = (r + g.uniform(0.2, 0.8, 400)) / R
    el = (h + g.uniform(0.2, 0.8, 400)) * np.pi / H
    az = (w + g.uniform(-0.3, 0.3, 400)) * 2 * np.pi / W
    pts = np.stack([rho * np.sin(el) * np.cos(az), rho * np.sin(el) * np.sin(az), rho * np.cos(el)], -1)
    cell, _ = spherical_voxelize(torch.from_numpy(pts[None]).float(), CFG.patch)
    assert torch.equal(cell[0], torch.from_numpy((h * W + w) * R + r))


def test_folded_point_input_equals_linear_layernorm_relu():
    from bufferx_o3d.networks import LinearNormReLU

    torch.manual_seed(0)
    linear, norm = torch.nn.Linear(3, 16), torch.nn.LayerNorm(16)
    norm.weight.data.normal_()
    norm.bias.data.normal_()
    x = torch.randn(64, 512, 3) * 2
    with torch.no_grad():
        ref = torch.relu(norm(linear(x)))
        assert torch.allclose(LinearNormReLU(linear, norm)(x), ref, atol=1e-5)
        linear.bias.data.fill_(0.3)  # equal biases: the centred bias column vanishes and M^T M is singular
        assert torch.allclose(LinearNormReLU(linear, norm)(x), torch.relu(norm(linear(x))), atol=1e-5)
    with pytest.raises(ValueError, match="Linear\\(3, C\\)"):
        LinearNormReLU(torch.nn.Linear(4, 16), norm)


def test_fused_inference_network_matches_the_trained_one():
    from bufferx_o3d.networks import fuse_for_inference

    net = _with_random_batchnorm_statistics(untrained_network(CFG, seed=5))
    fused = fuse_for_inference(net)
    assert all(layer.bn is None for layer in fused.descriptor.cyl_convs) and fused.descriptor.radial_bn is None
    assert net.descriptor.radial_bn is not None  # the original is left trainable
    assert fused.descriptor.folded_point_input is not None and net.descriptor.folded_point_input is None
    assert not any("folded_point_input" in k for k in fused.state_dict())  # not part of checkpoints
    pts = _unit_ball_points(64, seed=0)
    with torch.no_grad():
        d0, m0 = net.descriptor(pts)
        d1, m1 = fused.descriptor(pts)
    assert torch.allclose(d0, d1, atol=1e-5) and torch.allclose(m0, m1, atol=1e-4)


def test_relu_and_circular_padding_agree_with_and_without_autograd():
    from bufferx_o3d.networks import relu_circular_pad, wrap_azimuth

    def relu_wrap_azimuth(t):
        return relu_circular_pad(t, wrap_shift=False)

    x = torch.randn(4, 8, 7, 20)
    with torch.no_grad():
        fast = relu_wrap_azimuth(x)
    slow = relu_wrap_azimuth(x.clone().requires_grad_(True))
    assert slow.requires_grad and torch.equal(fast, slow.detach())
    assert torch.equal(fast, wrap_azimuth(torch.relu(x)))
    assert torch.equal(fast[..., 0], fast[..., 20]) and torch.equal(fast[..., 21], fast[..., 1])


@pytest.mark.parametrize("density", ["sparse", "dense"])
def test_describe_skips_the_repeats_without_changing_outputs(density):
    """Sparse patches repeat their few neighbours, dense ones repeat some of their random draws; describe() cuts
    each chunk to its largest distinct count and gives the outputs of every patch at all 512 slots."""
    from bufferx_o3d import BufferX
    from bufferx_o3d.config import PatchConfig

    rng = np.random.default_rng(4)
    # sparse: balls of radius 0.15 hold ~50 points; dense: ~1,000, of which 512 draws hit ~400 distinct ones
    cloud = surface_cloud(rng, n=3000 if density == "sparse" else 60000)
    kps = cloud[rng.choice(len(cloud), 40, replace=False)]
    cfg = BufferXConfig(precision="fp32", patch=PatchConfig(chunk_size=16))
    reg = BufferX(cfg, network=_with_random_batchnorm_statistics(untrained_network(cfg, seed=6)))
    patches = extract_patches(cloud, kps, 0.15, cfg.patch, np.random.default_rng(0))
    assert len(set(patches.distinct.tolist())) > 5
    if density == "sparse":
        assert (patches.counts < 512).all() and np.array_equal(patches.distinct, patches.counts)
    else:
        assert (patches.counts > 512).mean() > 0.8 and (patches.distinct < 450).mean() > 0.8
    desc, maps = reg.describe(patches)
    with torch.no_grad():
        full_d, full_m = reg.net.descriptor(patches.points)  # every patch at all 512 slots, original order
    assert torch.allclose(desc, full_d, atol=1e-5) and torch.allclose(maps, full_m, atol=1e-5)


def _cost_volume_scores_reference(pose, map_p, map_q):
    """The 3DCCN written out directly: the W rolled differences stacked into a 4-D volume, 3-D convs, circular pads."""
    import torch.nn.functional as F

    rp = F.conv2d(map_p, pose.reduce.weight.squeeze(-1))
    rq = F.conv2d(map_q, pose.reduce.weight.squeeze(-1))
    W, rows = rp.shape[-1], slice(1, rp.shape[-2] - 1)
    v = torch.stack([torch.roll(rp, s, dims=-1) for s in range(W)], dim=2)[..., rows, :] - rq[:, :, None, rows, :]
    v = F.relu(pose.bn1(pose.conv1(F.pad(v, (1, 1, 0, 0, 1, 1), mode="circular"))))
    v = F.relu(pose.bn2(pose.conv2(F.pad(v, (1, 1, 0, 0, 1, 1), mode="circular"))))
    return pose.score(v.amax(dim=(3, 4))).squeeze(1)


@pytest.mark.parametrize("mode", ["train", "eval", "fused"])
def test_cost_volume_net_equals_the_direct_4d_volume_with_3d_convs(mode):
    from bufferx_o3d.networks import fuse_for_inference

    net = _with_random_batchnorm_statistics(untrained_network(CFG, seed=8))
    g = torch.Generator().manual_seed(1)
    mp, mq = (torch.nn.functional.normalize(torch.randn(24, 32, 7, 20, generator=g), dim=1) for _ in range(2))
    ref_net = net.train() if mode == "train" else net.eval()
    with torch.no_grad():
        ref = _cost_volume_scores_reference(ref_net.pose, mp, mq)  # train mode: batch statistics, no update needed
    model = fuse_for_inference(net) if mode == "fused" else ref_net
    if mode == "train":
        scores = model.pose(mp.requires_grad_(True), mq)
        scores.sum().backward()
        assert mp.grad is not None and torch.isfinite(mp.grad).all()
    else:
        with torch.no_grad():
            scores = model.pose(mp, mq)
    assert torch.allclose(scores.detach(), ref, atol=1e-4)


def test_maps_kept_in_bf16_give_the_3dccn_the_same_yaw_as_float32_maps_under_autocast():
    """describe() stores the maps in the autocast dtype: the 3DCCN's first conv casts float32 maps to exactly that."""
    from bufferx_o3d import BufferX
    from bufferx_o3d.inlier_search import estimate_yaw_offsets

    reg = BufferX(
        BufferXConfig(precision="bf16"), network=_with_random_batchnorm_statistics(untrained_network(CFG, seed=11))
    )
    assert reg.compute_dtype == torch.bfloat16
    rng = np.random.default_rng(5)
    cloud = surface_cloud(rng, n=5000)
    patches = extract_patches(cloud, cloud[rng.choice(len(cloud), 24, replace=False)], 0.3, CFG.patch, rng)
    _, maps = reg.describe(patches)
    assert maps.dtype == torch.bfloat16
    with torch.no_grad():
        with reg._autocast():
            _, m32 = reg.net.descriptor(patches.points)  # float32 maps, as the network returns them
            assert m32.dtype == torch.float32
            from_fp32 = estimate_yaw_offsets(reg.net, m32[:12], m32[12:])
            from_bf16 = estimate_yaw_offsets(reg.net, m32[:12].bfloat16(), m32[12:].bfloat16())
    assert torch.equal(from_bf16, from_fp32)
    assert torch.allclose(maps.float(), m32, atol=1e-2)  # describe()'s maps are those, rounded to bf16
    assert BufferX(BufferXConfig(precision="fp32"), network=reg.net).describe(patches)[1].dtype == torch.float32
