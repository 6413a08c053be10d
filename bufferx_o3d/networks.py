"""The two networks (nn.Modules only; they take normalized patch tensors and know nothing of clouds).

``MiniSpinNet``: spherical voxelization -> shared point layer with max-pool per cell -> one 3-D
conv collapsing the radial axis -> 2-D cylindrical convolutions (circular along azimuth, zero
padded along elevation) -> an H x W x D cylindrical map (L2-normalized per cell) and a D-dim
descriptor (attention-weighted mean of the map, L2-normalized). Every layer commutes with a
circular shift along azimuth, and the attention pooling is shift invariant, so rotating a patch
about its reference axis by k sectors shifts the map by k and leaves the descriptor unchanged.

``CostVolumeNet`` (3DCCN): for a pair of maps, the 4-D cost volume of all W circular shifts
(difference of the shifted source map and the target map, inner elevation rows), reduced by 3-D
convolutions (circular along the shift and azimuth axes) to a score per shift; the yaw offset d
is the soft-argmax of the scores (Eq. 8).
"""

from __future__ import annotations

import copy
import functools
from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from .config import PatchConfig
from .patch_embedder import spherical_voxelize


def wrap_azimuth(x: torch.Tensor) -> torch.Tensor:
    """Circular padding of one column along azimuth (the last axis): [x[..., -1], x, x[..., 0]].

    A concatenation keeps the memory format (channels-last convolutions run about twice as fast on CPU
    as NCHW ones here), where ``F.pad(mode="circular")`` copies into NCHW.
    """
    return torch.cat((x[..., -1:], x, x[..., :1]), dim=-1)


def relu_circular_pad(x: torch.Tensor, wrap_shift: bool) -> torch.Tensor:
    """ReLU, then circular padding by one along the last axis, and along the one before it with ``wrap_shift``.

    Under autograd a ReLU and concatenations; otherwise the ReLU writes the interior of a channels-last buffer and
    the wrapped borders are copied from it (one pass over the data instead of three).
    """
    if torch.is_grad_enabled() and x.requires_grad:
        x = wrap_azimuth(F.relu(x))
        return torch.cat((x[..., -1:, :], x, x[..., :1, :]), dim=-2) if wrap_shift else x
    B, C, S, W = x.shape
    rows = slice(1, S + 1) if wrap_shift else slice(0, S)
    out = torch.empty(
        B, C, S + 2 * wrap_shift, W + 2, dtype=x.dtype, device=x.device, memory_format=torch.channels_last
    )
    torch.clamp(x, min=0, out=out[:, :, rows, 1 : W + 1])
    if wrap_shift:
        out[:, :, 0, 1 : W + 1] = out[:, :, S, 1 : W + 1]
        out[:, :, S + 1, 1 : W + 1] = out[:, :, 1, 1 : W + 1]
    out[..., 0] = out[..., W]
    out[..., W + 1] = out[..., 1]
    return out


def l2_normalize(x: torch.Tensor, dim: int) -> torch.Tensor:
    """``F.normalize`` (eps 1e-12) without its strided norm kernel, about 5x faster along channels."""
    return x * torch.rsqrt(x.square().sum(dim, keepdim=True).clamp_min(1e-24))


class CircularConv2d(nn.Module):
    """ReLU, then a 3x3 conv over (elevation, azimuth), zero padded along elevation and circular along azimuth,
    then BatchNorm (``norm``; :func:`fuse_for_inference` folds it into the conv).

    The ReLU of the layer before sits at this layer's input, so that it is done in the pass that pads.
    """

    def __init__(self, cin: int, cout: int, norm: bool = True):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel_size=3, padding=(1, 0), bias=not norm)
        self.bn = nn.BatchNorm2d(cout) if norm else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(relu_circular_pad(x, wrap_shift=False))
        return self.bn(x) if self.bn is not None else x


class MiniSpinNet(nn.Module):
    """Patch -> (descriptor (B, D), cylindrical map (B, D, H, W))."""

    def __init__(self, cfg: PatchConfig, point_channels: int = 16, widths: tuple[int, ...] = (32, 64, 64, 32)):
        super().__init__()
        self.cfg = cfg
        c0 = point_channels
        # Shared point layer Linear-LN-ReLU-Linear-ReLU; its last ReLU is done by the max-pool into zero-initialized
        # cells (max(0, max_i a_i) = max_i relu(a_i)), on the cells instead of on every point.
        self.point_layer = nn.Sequential(nn.Linear(3, c0), nn.LayerNorm(c0), nn.ReLU(inplace=True), nn.Linear(c0, c0))
        self.folded_point_input: Optional[LinearNormReLU] = None  # point_layer[:3] folded by fuse_for_inference
        self.radial_conv = nn.Conv3d(c0, widths[0], kernel_size=(cfg.radial, 3, 3), bias=False)
        self.radial_bn = nn.BatchNorm2d(widths[0])
        layers = []
        for cin, cout in zip(widths[:-1], widths[1:]):
            layers.append(CircularConv2d(cin, cout))
        layers.append(CircularConv2d(widths[-1], cfg.descriptor_dim, norm=False))
        self.cyl_convs = nn.Sequential(*layers)
        self.attention = nn.Sequential(nn.Conv2d(cfg.descriptor_dim, 16, 1), nn.ReLU(), nn.Conv2d(16, 1, 1))

    def forward(self, patch_points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.attention_pool(self.cyl_convs(self.radial_features(self.spherical_grid(patch_points))))

    def spherical_grid(self, patch_points: torch.Tensor) -> torch.Tensor:
        """Patches -> the point layer's max-pooled features per spherical cell, as a channels-last (B, R*C, H, W + 2)
        image, wrapped along azimuth (the input of :meth:`radial_features`)."""
        cfg = self.cfg
        B = patch_points.shape[0]
        R, H, W = cfg.radial, cfg.height, cfg.sectors
        cell, local = spherical_voxelize(patch_points, cfg)  # cells numbered (h, w, r), r fastest
        # Linear(3, C) and LayerNorm in float32 even under autocast: K = 3 gives bf16 nothing to speed up and
        # LayerNorm would cast back to float32 anyway; the second Linear runs in the autocast dtype.
        with torch.autocast(device_type=local.device.type, enabled=False):
            first = self.point_layer[:3] if self.folded_point_input is None else self.folded_point_input
            hidden = first(local.float())
        feats = self.point_layer[3](hidden)  # (B, N, C), before the last ReLU
        C = feats.shape[-1]
        # Max-pool per cell with the point layer's last ReLU: one flat (B * R*H*W, C) grid of zeros, amax into it.
        flat = (cell + torch.arange(B, device=cell.device)[:, None] * (R * H * W)).reshape(-1, 1).expand(-1, C)
        grid = feats.new_zeros(B * R * H * W, C).scatter_reduce_(0, flat, feats.reshape(-1, C), "amax")
        # Gather the azimuth-wrapped (B, H, W + 2, R, C) layout: a channels-last 2-D image with R*C channels (no
        # copy), on which the (R, 3, 3) radial conv, spanning all radial shells, is a 3x3 conv2d.
        grid = grid.view(B, R * H * W, C).index_select(1, self._wrapped_cells(grid.device))
        return grid.view(B, H, W + 2, R * C).permute(0, 3, 1, 2)

    def radial_features(self, grid: torch.Tensor) -> torch.Tensor:
        """The (R, 3, 3) radial conv over all radial shells, as a 3x3 conv2d of the wrapped grid: (B, C1, H, W)."""
        weight = self.radial_conv.weight.transpose(1, 2).flatten(1, 2)  # (C1, C, R, 3, 3) -> (C1, R*C, 3, 3)
        x = F.conv2d(grid, weight, self.radial_conv.bias, padding=(1, 0))
        return self.radial_bn(x) if self.radial_bn is not None else x  # ReLU in cyl_convs[0]

    def attention_pool(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, D, H, W) last conv output -> (descriptor (B, D), map (B, D, H, W), both float32).

        The map is L2-normalized per cell, the 1x1-conv attention gives a softmax weight per cell, and the descriptor is
        the weighted mean of the cells, L2-normalized. Computed on the (B*H*W, D) rows of the channels-last memory the
        convs leave: the 1x1 convs as linears and the weighted mean as one batched product, in float32; the map is
        returned channels-last.
        """
        B, D, H, W = x.shape
        rows = x.permute(0, 2, 3, 1).reshape(B * H * W, D).float()
        rows = rows / torch.linalg.vector_norm(rows, dim=1, keepdim=True).clamp_min(1e-12)  # contiguous rows: one pass
        hidden, score = self.attention[0], self.attention[2]
        with torch.autocast(device_type=x.device.type, enabled=False):
            att = F.linear(rows, hidden.weight.flatten(1), hidden.bias).relu_()
            att = F.linear(att, score.weight.flatten(1), score.bias)
            att = att.view(B, 1, H * W).softmax(dim=2)
            desc = torch.bmm(att, rows.view(B, H * W, D)).squeeze(1)
        return l2_normalize(desc, dim=1), rows.view(B, H, W, D).permute(0, 3, 1, 2)

    def _wrapped_cells(self, device: torch.device) -> torch.Tensor:
        return _wrapped_cells(self.cfg.radial, self.cfg.height, self.cfg.sectors, device)


@functools.lru_cache(maxsize=16)
def _wrapped_cells(R: int, H: int, W: int, device: torch.device) -> torch.Tensor:
    """Flat cell index of each (h, w', r) of the azimuth-wrapped grid, w' = 0..W+1 -> w = (w' - 1) mod W."""
    h = torch.arange(H, device=device)[:, None, None]
    w = ((torch.arange(W + 2, device=device) - 1) % W)[None, :, None]
    r = torch.arange(R, device=device)[None, None, :]
    return ((h * W + w) * R + r).reshape(-1)


class LinearNormReLU(nn.Module):
    """``ReLU(LayerNorm(Linear(x)))`` for 3-D inputs, folded for inference (same outputs to float rounding).

    The LayerNorm's mean is linear in x and its variance a quadratic form in (x, 1): with M = [W | b] centred over
    the output channels, var(x) = |G (x, 1)|^2 for the 4 x 4 G = sqrt(M^T M / C), and the normalized output is
    gamma * M (x, 1) / sqrt(var + eps) + beta: products of (x, 1) with G^T (for the scale) and with (gamma M)^T, and
    an in-place multiply-add, where LayerNorm's kernel makes several passes over rows of only C = 16 values. The
    homogeneous 1 carries the biases: PyTorch's linear on 3-D inputs adds a bias in a pass of its own, which costs
    more than these K = 3 products.
    """

    def __init__(self, linear: nn.Linear, norm: nn.LayerNorm):
        super().__init__()
        if linear.in_features != 3 or norm.normalized_shape != (linear.out_features,):
            raise ValueError("LinearNormReLU folds a Linear(3, C) followed by LayerNorm(C)")
        weight = linear.weight.detach().double()
        bias = linear.bias.detach().double() if linear.bias is not None else weight.new_zeros(weight.shape[0])
        m = torch.cat((weight - weight.mean(0), (bias - bias.mean())[:, None]), dim=1)  # (C, 4)
        lam, vec = torch.linalg.eigh(m.T @ m / m.shape[0])
        g = lam.clamp_min(0).sqrt()[:, None] * vec.T  # g^T g = M^T M / C
        gamma = norm.weight.detach().double() if norm.weight is not None else weight.new_ones(weight.shape[0])
        beta = norm.bias.detach().double() if norm.bias is not None else weight.new_zeros(weight.shape[0])
        for name, value in (("scale_weight", g.T), ("weight", (gamma[:, None] * m).T), ("beta", beta)):
            self.register_buffer(name, value.to(linear.weight.dtype).contiguous(), persistent=False)  # (4, 4), (4, C)
        self.eps = float(norm.eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xh = F.pad(x, (0, 1), value=1.0)  # (x, 1)
        scale = torch.rsqrt((xh @ self.scale_weight).square_().sum(-1, keepdim=True) + self.eps)
        return (xh @ self.weight).mul_(scale).add_(self.beta).relu_()


def fuse_for_inference(net: "BufferXNet") -> "BufferXNet":
    """An eval copy of ``net`` with every BatchNorm (descriptor and 3DCCN) folded into the conv before it, and the
    point layer's Linear + LayerNorm + ReLU folded (:class:`LinearNormReLU`).

    Same outputs (to float rounding), one pass less per layer; the copy cannot be trained.
    """
    fused = copy.deepcopy(net).eval()
    d = fused.descriptor
    d.folded_point_input = LinearNormReLU(d.point_layer[0], d.point_layer[1])
    if d.radial_bn is not None:
        d.radial_conv = fuse_conv_bn_eval(d.radial_conv, d.radial_bn)
        d.radial_bn = None
    for layer in d.cyl_convs:
        if layer.bn is not None:
            layer.conv = fuse_conv_bn_eval(layer.conv, layer.bn)
            layer.bn = None
    pose = fused.pose
    if pose.bn1 is not None:
        pose.conv1, pose.bn1 = fuse_conv_bn_eval(pose.conv1, pose.bn1), None
        pose.conv2, pose.bn2 = fuse_conv_bn_eval(pose.conv2, pose.bn2), None
    return fused


class CostVolumeNet(nn.Module):
    """3DCCN: pair of cylindrical maps -> W yaw scores (logits over circular shifts).

    The 4-D cost volume (channel, shift s, elevation h, azimuth w) holds ``roll(map_p, s) - map_q`` on the inner
    elevation rows. Its two 3x3x3 convs are circular along s and w and unpadded along h, so h is folded into the
    channels: each 3-D conv is computed as one 2-D conv over (s, w) whose (channel, row) weights are the 3-D
    kernel placed on the rows it reaches (:func:`rows_as_channels`), which runs as a channels-last 2-D conv.
    """

    def __init__(self, cfg: PatchConfig, width: int = 8):
        super().__init__()
        self.cfg = cfg
        D = cfg.descriptor_dim
        self.reduce = nn.Conv3d(D, width, kernel_size=1, bias=False)
        self.conv1 = nn.Conv3d(width, width, kernel_size=3)
        self.bn1 = nn.BatchNorm3d(width)
        self.conv2 = nn.Conv3d(width, width, kernel_size=3)
        self.bn2 = nn.BatchNorm3d(width)
        self.score = nn.Conv1d(width, 1, kernel_size=1)

    @staticmethod
    def cost_volume(map_p: torch.Tensor, map_q: torch.Tensor) -> torch.Tensor:
        """(B, C * (H-2), W + 2, W + 2): ``roll(map_p, s) - map_q`` on the inner rows, (channel, row) as channels and
        the shift and azimuth axes already padded circularly, channels-last."""
        B, C, H, W = map_p.shape
        k = torch.arange(W + 2, device=map_p.device) - 1  # padded shift and azimuth indices -1 .. W
        source_column = ((k[None, :] - k[:, None]) % W).reshape(-1)  # roll by s: column w - s
        p = map_p[:, :, 1 : H - 1].permute(0, 3, 1, 2).reshape(B, W, C * (H - 2))
        q = map_q[:, :, 1 : H - 1].permute(0, 3, 1, 2).reshape(B, W, C * (H - 2))
        v = p.index_select(1, source_column).view(B, W + 2, W + 2, -1) - q.index_select(1, k % W)[:, None]
        return v.permute(0, 3, 1, 2)

    def _conv_rows(self, v: torch.Tensor, conv: nn.Conv3d, bn: Optional[nn.BatchNorm3d], rows: int) -> torch.Tensor:
        weight, out_rows = rows_as_channels(conv.weight, rows)
        bias = None if conv.bias is None else conv.bias.repeat_interleave(out_rows)
        v = F.conv2d(v, weight, bias)  # (B, C * out_rows, S, W)
        if bn is not None:  # per channel over (row, s, w), as the 3-D BatchNorm
            B, _, S, W = v.shape
            v = bn(v.reshape(B, -1, out_rows, S, W)).reshape(B, -1, S, W)
        return v

    def forward(self, map_p: torch.Tensor, map_q: torch.Tensor) -> torch.Tensor:
        # The 1x1x1 reduction is linear, so it is applied to the maps before the W shifts are
        # built (the bias cancels in the difference): W times fewer channels in the volume.
        reduce_p = F.conv2d(map_p, self.reduce.weight.squeeze(-1))
        reduce_q = F.conv2d(map_q, self.reduce.weight.squeeze(-1))
        rows = map_p.shape[-2] - 2
        v = self._conv_rows(self.cost_volume(reduce_p, reduce_q), self.conv1, self.bn1, rows)
        v = self._conv_rows(relu_circular_pad(v, wrap_shift=True), self.conv2, self.bn2, rows - 2)
        v = F.relu(v.reshape(v.shape[0], self.conv2.out_channels, -1, *v.shape[-2:]).amax(dim=(2, 4)))  # (B, C, S)
        return self.score(v).squeeze(1)  # (B, S)


def rows_as_channels(weight: torch.Tensor, rows: int) -> tuple[torch.Tensor, int]:
    """A (Co, Ci, kS, kH, kW) 3-D kernel, unpadded along its middle axis of ``rows`` rows, as the equivalent 2-D kernel
    (Co * out_rows, Ci * rows, kS, kW) over (channel, row)-stacked channels; out_rows = rows - kH + 1."""
    Co, Ci, kS, kH, kW = weight.shape
    out_rows = rows - kH + 1
    taps = weight.permute(0, 1, 3, 2, 4)  # (Co, Ci, kH, kS, kW)
    blocks = [F.pad(taps, (0, 0, 0, 0, r, rows - kH - r)) for r in range(out_rows)]  # kH taps at rows r .. r + kH - 1
    return torch.stack(blocks, dim=1).reshape(Co * out_rows, Ci * rows, kS, kW), out_rows


def soft_argmax_offset(scores: torch.Tensor, window: int = 2) -> torch.Tensor:
    """Eq. 8 on the circle: the expected shift over a window around the best one, in sectors.

    A plain expectation over all W shifts is pulled toward W/2 whenever the mass sits near shift 0
    (the wrap-around); taking the expectation over the +-window neighbours of the argmax keeps
    Eq. 8's soft, differentiable offset without that bias.
    """
    W = scores.shape[-1]
    best = scores.argmax(dim=-1, keepdim=True)
    ks = torch.arange(-window, window + 1, device=scores.device)
    idx = (best + ks[None, :]) % W
    p = scores.gather(-1, idx).float().softmax(dim=-1)
    return best.squeeze(-1).float() + (p * ks[None, :].float()).sum(-1)


def yaw_rotation(offset: torch.Tensor, sectors: int) -> torch.Tensor:
    """R_yaw (B, 3, 3) for offsets d in sectors: yaw = 2 pi d / W (Eq. 9)."""
    yaw = offset.double() * (2 * torch.pi / sectors)
    c, s = torch.cos(yaw), torch.sin(yaw)
    r = torch.zeros(offset.shape[0], 3, 3, dtype=torch.float64, device=offset.device)
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


class BufferXNet(nn.Module):
    """Both networks in one module, so a checkpoint is one state dict."""

    def __init__(self, cfg: PatchConfig):
        super().__init__()
        self.descriptor = MiniSpinNet(cfg, widths=tuple(w * cfg.network_width for w in (32, 64, 64, 32)))
        self.pose = CostVolumeNet(cfg)

    def num_parameters(self) -> dict[str, int]:
        return {
            "descriptor": sum(p.numel() for p in self.descriptor.parameters()),
            "pose": sum(p.numel() for p in self.pose.parameters()),
        }
