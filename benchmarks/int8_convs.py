"""int8 static quantization of the patch embedder's convolutions on CPU, against float32 on the same patches.

The radial conv and the four cylindrical convs (about 98% of the descriptor's multiply-accumulates) are copied into
a plain ``nn.Module`` (the azimuth wrap as a concatenation), quantized by PyTorch's FX graph mode with the x86
backend's default static mapping (per-channel int8 weights, per-tensor uint8 activations, histogram observers),
calibrated on patches of simulated pairs at a tuning seed (``--calibration-seed``), never on the evaluated pairs.
Evaluated on the patches of every scale of both clouds of the real samples in ``../shared/data`` and of simulated
pairs at ``--seed``: seconds per 1,000 patches for the convolutions alone (fp32 against int8, quantize and
dequantize included) and for the whole descriptor, taking turns, median of ``--repeats``; and the cosine of the
int8 descriptors to the float32 ones.

PyTorch 2.13 ships no PT2E quantizer in ``torch.ao`` (it moved to the separate ``torchao`` package) and deprecates
the quantized tensors FX graph mode produces; this measures what the x86 (fbgemm / oneDNN) int8 kernels give.

    OMP_NUM_THREADS=1 taskset -c 1 .venv/bin/python benchmarks/int8_convs.py --tuning --seed 5003
"""

from __future__ import annotations

import argparse
import copy
import time
import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from bufferx_o3d.bootstrapping import estimate
from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.datasets.registry import get_suite
from bufferx_o3d.datasets.samples import load_shared_samples
from bufferx_o3d.hardware import cpu_capability
from bufferx_o3d.networks import MiniSpinNet
from bufferx_o3d.pipeline import BufferX
from bufferx_o3d.seeds import add_benchmark_seed_arguments, check_seeds, seed_from_args

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


class ConvStack(nn.Module):
    """The fused descriptor's radial conv and cylindrical convs as plain Conv2d modules (FX-traceable)."""

    def __init__(self, d: MiniSpinNet):
        super().__init__()
        rw = d.radial_conv.weight.detach().transpose(1, 2).flatten(1, 2)
        self.radial = nn.Conv2d(rw.shape[1], rw.shape[0], 3, padding=(1, 0))
        self.radial.weight.data.copy_(rw)
        self.radial.bias.data.copy_(d.radial_conv.bias.detach())
        self.convs = nn.ModuleList(copy.deepcopy(layer.conv) for layer in d.cyl_convs)

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        x = self.radial(grid)
        for conv in self.convs:
            x = F.relu(x)
            x = conv(torch.cat((x[..., -1:], x, x[..., :1]), dim=-1))
        return x


def patch_grids(bx: BufferX, pairs, seed: int) -> list[torch.Tensor]:
    """The spherical grids (the conv stack's input) of every scale of both clouds, in describe's chunks of 128."""
    d = bx.net.descriptor
    out = []
    for pair in pairs:
        rng = np.random.default_rng(seed)
        src, tgt = pair.source - pair.source.mean(0), pair.target - pair.target.mean(0)
        boot = estimate(src, tgt, bx.config.bootstrapping, rng)
        for cloud in boot.voxelized(src, tgt):
            for scale in bx.config.scales:
                p = bx.sample_patches(cloud, boot.radii[scale], rng, boot.gravity_aligned)
                order = np.argsort(np.clip(p.distinct, 1, p.points.shape[1]), kind="stable")
                for start in range(0, len(order), 128):
                    idx = order[start : start + 128]
                    pts = p.points[torch.from_numpy(idx), : int(max(1, p.distinct[idx].max()))]
                    with torch.no_grad():
                        out.append(d.spherical_grid(pts).contiguous(memory_format=torch.channels_last))
    return out


def quantize(stack: ConvStack, calibration: list[torch.Tensor]) -> nn.Module:
    from torch.ao.quantization import get_default_qconfig_mapping
    from torch.ao.quantization.quantize_fx import convert_fx, prepare_fx

    torch.backends.quantized.engine = "x86"
    prepared = prepare_fx(copy.deepcopy(stack).eval(), get_default_qconfig_mapping("x86"), (calibration[0],))
    with torch.no_grad():
        for g in calibration:
            prepared(g)
    return convert_fx(prepared)


def timed_pass(f, grids: list[torch.Tensor]) -> float:
    t0 = time.perf_counter()
    with torch.no_grad():
        for g in grids:
            f(g)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", default="3dmatch,kitti")
    ap.add_argument("--pairs", type=int, default=1)
    ap.add_argument("--calibration-seed", type=int, default=5004, help="tuning seed of the calibration pairs")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--time-every", type=int, default=4, help="time every k-th chunk (the cosine covers all)")
    ap.add_argument("--shared", type=Path, default=SHARED)
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    seed = seed_from_args(args)
    check_seeds([args.calibration_seed], "tuning", "--calibration-seed")
    if args.calibration_seed == seed:
        ap.error("calibrate on other pairs than the evaluated ones")
    warnings.filterwarnings("ignore", category=UserWarning)
    torch.set_num_threads(1)
    bx = BufferX(BufferXConfig(precision="fp32", threads=1))
    d = bx.net.descriptor
    names = args.datasets.split(",")
    calib = patch_grids(bx, [ds.load(0) for ds in get_suite("sim", names, None, 1, args.calibration_seed)], 0)
    evaluated = load_shared_samples(args.shared) if args.shared.is_dir() else []
    for ds in get_suite("sim", names, None, args.pairs, seed):
        evaluated += [ds.load(i) for i in range(len(ds))]
    grids = patch_grids(bx, evaluated, 0)
    n = sum(len(g) for g in grids)
    stack = ConvStack(d).eval()
    q = quantize(stack, calib[:: max(1, len(calib) // 40)])
    with torch.no_grad():
        ref_maps = [stack(g) for g in grids]
        exact = max(float((a - d.cyl_convs(d.radial_features(g))).abs().max()) for a, g in zip(ref_maps[:4], grids))
        cos = torch.cat([(d.attention_pool(a)[0] * d.attention_pool(q(g))[0]).sum(1) for a, g in zip(ref_maps, grids)])
    timed_grids = grids[:: args.time_every]
    n_timed = sum(len(g) for g in timed_grids)
    times: dict[str, list[float]] = {"fp32 convs": [], "int8 convs": [], "fp32 descriptor": []}
    for _ in range(args.repeats):
        times["fp32 convs"].append(timed_pass(stack, timed_grids))
        times["int8 convs"].append(timed_pass(q, timed_grids))
        times["fp32 descriptor"].append(timed_pass(lambda g: d.attention_pool(stack(g)), timed_grids))
    med = {k: float(np.median(v)) * 1000 / n_timed for k, v in times.items()}
    conv_share = med["fp32 convs"] / med["fp32 descriptor"]
    whole = 1.0 / (1.0 - conv_share + conv_share / (med["fp32 convs"] / med["int8 convs"]))
    print(
        f"CPU {cpu_capability().describe()}, 1 thread, torch {torch.__version__}, quantized engine x86; "
        f"{n} patches of {len(evaluated)} pairs (timed: {n_timed}) at seed {seed} and the real samples, calibration seed "
        f"{args.calibration_seed}; median of {args.repeats} passes, taking turns. ConvStack = fused network "
        f"to {exact:.1e}.\n"
    )
    print("| | s / 1,000 patches | x fp32 |")
    print("|---|---:|---:|")
    for k in ("fp32 convs", "int8 convs"):
        print(f"| {k} | {med[k]:.3f} | {med['fp32 convs'] / med[k]:.2f} |")
    print(
        f"\nConvolutions are {100 * conv_share:.0f}% of the descriptor after the spherical grid here; int8 would "
        f"make that part {whole:.2f}x as fast."
    )
    print(
        f"Descriptor cosine int8 vs fp32: mean {float(cos.mean()):.5f}, 1% quantile "
        f"{float(torch.quantile(cos, 0.01)):.5f}, min {float(cos.min()):.5f}."
    )


if __name__ == "__main__":
    main()
