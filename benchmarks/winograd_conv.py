"""Winograd F(2x2, 3x3) against oneDNN's direct path for the patch embedder's 3x3 cylindrical convolutions.

Each of MiniSpinNet's 3x3 convolutions (the radial conv folded to a 2-D conv, then the four cylindrical ones) runs
on a chunk of patches (``PatchConfig.chunk_size``) as the network runs it: a channels-last (B, C, H, W + 2) input
wrapped along azimuth, zero padded by one along elevation. Three ways, same inputs, one thread by default:

* ``direct``: ``F.conv2d``, oneDNN's direct convolution (what the network runs);
* ``winograd``: F(2x2, 3x3) in eager torch: 4x4 input tiles transformed by B^T d B, 16 batched matmuls of
  (tiles, C_in) x (C_in, C_out) with the transformed weights G g G^T, then A^T m A back to 2x2 outputs;
* ``winograd GEMM only``: the 16 batched matmuls alone, the ceiling a fused transform could reach.

Prints milliseconds per chunk per layer and for the whole stack, and the largest relative error of the Winograd
output against the direct one.

    .venv/bin/python benchmarks/winograd_conv.py
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

import torch
import torch.nn.functional as F

from bufferx_o3d.config import PatchConfig
from bufferx_o3d.networks import MiniSpinNet

B_T = torch.tensor([[1, 0, -1, 0], [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]], dtype=torch.float32)
G = torch.tensor([[1, 0, 0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0, 0, 1]], dtype=torch.float32)


def winograd_weights(weight: torch.Tensor) -> torch.Tensor:
    """(C_out, C_in, 3, 3) -> the 16 transformed weight matrices G g G^T, as (16, C_in, C_out)."""
    u = G @ weight @ G.T
    return u.permute(2, 3, 1, 0).reshape(16, weight.shape[1], weight.shape[0]).contiguous()


def _tiles(x: torch.Tensor, axis: int, tiles: int) -> torch.Tensor:
    """B^T applied to overlapping 4-wide windows (stride 2) along ``axis``: a new leading axis of 4."""

    def pick(k: int) -> torch.Tensor:
        index = [slice(None)] * x.dim()
        index[axis] = slice(k, k + 2 * tiles - 1, 2)
        return x[tuple(index)]

    a, b, c, d = (pick(k) for k in range(4))
    return torch.stack((a - c, b + c, c - b, b - d), 0)


def winograd_conv(x: torch.Tensor, u: torch.Tensor, bias: torch.Tensor, gemm_only: bool = False) -> torch.Tensor:
    """F(2x2, 3x3) of a (B, C, H, W + 2) azimuth-wrapped input, zero padded by one along elevation: (B, C_out, H, W).
    ``gemm_only``: the matmuls on a tensor of the transformed input's shape, without the transforms."""
    n, c, h, w2 = x.shape
    w = w2 - 2
    th, tw = (h + 1) // 2, w // 2
    c_out = u.shape[-1]
    if gemm_only:
        v = x.new_empty(16, n * th * tw, c)
        return torch.matmul(v, u)
    rows = x.new_zeros(n, 2 * th + 2, w2, c)
    rows[:, 1 : h + 1] = x.permute(0, 2, 3, 1)
    v = _tiles(_tiles(rows, 1, th), 3, tw)  # (4 col, 4 row, B, th, tw, C)
    m = torch.matmul(v.permute(1, 0, 2, 3, 4, 5).reshape(16, -1, c), u).view(4, 4, n, th, tw, c_out)
    y = torch.stack((m[0] + m[1] + m[2], m[1] - m[2] - m[3]), 0)
    z = torch.stack((y[:, 0] + y[:, 1] + y[:, 2], y[:, 1] - y[:, 2] - y[:, 3]), 1)  # (2 row, 2 col, B, th, tw, Co)
    out = z.permute(2, 3, 0, 4, 1, 5).reshape(n, 2 * th, w, c_out)[:, :h] + bias
    return out.permute(0, 3, 1, 2)


def layer_shapes(cfg: PatchConfig) -> list[tuple[int, int]]:
    """(C_in, C_out) of each 3x3 conv of the bundled MiniSpinNet: the radial conv (R x C channels) and the cylinder."""
    net = MiniSpinNet(cfg)
    shapes = [(net.radial_conv.in_channels * cfg.radial, net.radial_conv.out_channels)]
    return shapes + [(m.conv.in_channels, m.conv.out_channels) for m in net.cyl_convs]


def per_call(f: Callable[[], torch.Tensor], repeats: int) -> float:
    for _ in range(3):
        f()
    start = time.perf_counter()
    for _ in range(repeats):
        f()
    return (time.perf_counter() - start) / repeats * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = PatchConfig()
    rows, totals = [], [0.0, 0.0, 0.0]
    with torch.no_grad():
        for c_in, c_out in layer_shapes(cfg):
            x = torch.randn(cfg.chunk_size, c_in, cfg.height, cfg.sectors + 2).contiguous(
                memory_format=torch.channels_last
            )
            weight, bias = torch.randn(c_out, c_in, 3, 3) / (3 * c_in**0.5), torch.randn(c_out)
            u = winograd_weights(weight)
            ref = F.conv2d(x, weight, bias, padding=(1, 0))
            err = float((winograd_conv(x, u, bias) - ref).abs().max() / ref.abs().max())
            times = [
                per_call(lambda: F.conv2d(x, weight, bias, padding=(1, 0)), args.repeats),
                per_call(lambda: winograd_conv(x, u, bias), args.repeats),
                per_call(lambda: winograd_conv(x, u, bias, gemm_only=True), args.repeats),
            ]
            totals = [a + b for a, b in zip(totals, times)]
            rows.append((f"{c_in} -> {c_out}", *times, err))
    print(f"chunk {cfg.chunk_size} patches, grid {cfg.height} x {cfg.sectors}, {args.threads} thread(s), float32")
    print("| conv | direct [ms] | Winograd [ms] | Winograd GEMM only [ms] | max rel. error |")
    print("|---|---:|---:|---:|---:|")
    for name, d, wgr, g, err in rows:
        print(f"| {name} | {d:.2f} | {wgr:.2f} | {g:.2f} | {err:.1e} |")
    print(f"| all five | {totals[0]:.2f} | {totals[1]:.2f} | {totals[2]:.2f} | |")


if __name__ == "__main__":
    main()
