"""Runtimes for the two networks on CPU in float32: torch eager against compiled, exported and quantized variants.

The inputs are those of real registrations: the patches of every scale of both clouds of the samples in
``../shared/data`` (the 3DMatch pair, KITTI scan 5 onto scan 0), cut into chunks exactly as
:meth:`BufferX.describe` does (sorted by distinct point count, each chunk cut to its largest count, so the point
axis varies from chunk to chunk), and the cylindrical-map pairs of their mutual matches for the 3DCCN. Per variant:
seconds per 1,000 patches (descriptor) and per 1,000 map pairs (3DCCN, chunks of 256), the first call (building,
compiling or exporting included), and the agreement with eager float32: largest absolute descriptor difference,
smallest cosine, largest yaw-offset difference in sectors.

Variants whose package or compiler is missing are listed as unavailable with the reason (ONNX Runtime and OpenVINO
need ``pip install onnxruntime openvino onnx onnxscript``). Prints a Markdown table; results in
docs/results/network-runtimes/.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c 0 .venv/bin/python benchmarks/network_runtimes.py --threads 1 \
        --repeats 5 --out docs/results/network-runtimes
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from bufferx_o3d.bootstrapping import estimate
from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.datasets.samples import load_shared_samples
from bufferx_o3d.hardware import cpu_capability
from bufferx_o3d.inlier_search import mutual_matching
from bufferx_o3d.networks import BufferXNet, soft_argmax_offset
from bufferx_o3d.pipeline import BufferX, select_maps

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
POSE_CHUNK = 256  # estimate_yaw_offsets' chunk


@dataclass
class Inputs:
    """Patches per (pair, scale, cloud) as (points (K, N, 3), distinct (K,)) and the matched map pairs."""

    patches: list[tuple[torch.Tensor, np.ndarray]]
    map_p: torch.Tensor
    map_q: torch.Tensor

    def chunks(self, size: int) -> list[torch.Tensor]:
        """The descriptor's inputs as BufferX.describe cuts them: sorted by distinct count, cut to the chunk's max."""
        out = []
        for points, distinct in self.patches:
            d = np.clip(distinct, 1, points.shape[1])
            order = np.argsort(d, kind="stable")
            for start in range(0, len(order), size):
                idx = order[start : start + size]
                out.append(points[torch.from_numpy(idx), : int(d[idx].max())].contiguous())
        return out


def collect_inputs(shared: Path, seed: int, threads: int) -> Inputs:
    """Patches and matched maps of the real samples, computed with the eager float32 pipeline."""
    reg = BufferX(BufferXConfig(precision="fp32", threads=threads))
    patches, map_p, map_q = [], [], []
    for pair in load_shared_samples(shared):
        rng = np.random.default_rng(seed)
        src, tgt = pair.source - pair.source.mean(0), pair.target - pair.target.mean(0)
        boot = estimate(src, tgt, reg.config.bootstrapping, rng)
        clouds = boot.voxelized(src, tgt)
        for scale in reg.config.scales:
            feats = []
            for cloud in clouds:
                p = reg.sample_patches(cloud, boot.radii[scale], rng, boot.gravity_aligned)
                patches.append((p.points, p.distinct))
                feats.append(reg.describe(p))
            ip, iq = mutual_matching(feats[0][0], feats[1][0])
            map_p.append(select_maps(feats[0][1], ip))
            map_q.append(select_maps(feats[1][1], iq))
    return Inputs(patches, torch.cat(map_p).contiguous(), torch.cat(map_q).contiguous())


# ------------------------------------------------------------------------------------------------ variants
DescFn = Callable[[torch.Tensor], torch.Tensor]  # (K, N, 3) -> descriptors (K, D)
PoseFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # maps (B, D, H, W) x2 -> scores (B, W)


class Unavailable(Exception):
    """The variant cannot run here (package or compiler missing, export failed): the reason."""


def without_grad(d: Callable, p: Callable) -> tuple[DescFn, PoseFn]:
    """The descriptor and 3DCCN callables ``d(points)`` and ``p(map_a, map_b)`` run under ``torch.no_grad``."""

    def desc(x):
        with torch.no_grad():
            return d(x)

    def pose(a, b):
        with torch.no_grad():
            return p(a, b)

    return desc, pose


def pad_points(points: torch.Tensor, multiple: int) -> torch.Tensor:
    """Pad the point axis up to a multiple by repeating the patch's points cyclically: the network max-pools per
    cell, so repeats leave its outputs unchanged (see BufferX.describe)."""
    n = points.shape[1]
    target = -(-n // multiple) * multiple
    if target == n:
        return points
    return points[:, torch.arange(target) % n]


class DescriptorOnly(torch.nn.Module):
    """The patch embedder returning only the descriptor, for tracing and export."""

    def __init__(self, descriptor: torch.nn.Module):
        super().__init__()
        self.descriptor = descriptor

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.descriptor(x)[0]


def eager(net: BufferXNet, inference_mode: bool = False) -> tuple[DescFn, PoseFn]:
    ctx = torch.inference_mode if inference_mode else torch.no_grad

    def desc(x):
        with ctx():
            return net.descriptor(x)[0]

    def pose(a, b):
        with ctx():
            return net.pose(a, b)

    return desc, pose


def keep_freed_memory() -> None:
    """glibc malloc: allocations up to 32 MiB (glibc's largest M_MMAP_THRESHOLD) from the heap, which is never
    trimmed (M_TRIM_THRESHOLD 2 GiB), so the networks' tensors of a few MB reuse freed pages instead of mapping and
    faulting in fresh ones. Process-wide; glibc (Linux) only."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        ok = libc is not None and libc.mallopt(-3, 32 << 20) == 1 and libc.mallopt(-1, (1 << 31) - 1) == 1
    except (OSError, AttributeError):
        ok = False
    if not ok:
        raise Unavailable("no glibc mallopt here")


def torchscript(
    net: BufferXNet, example: torch.Tensor, maps: tuple[torch.Tensor, torch.Tensor], optimize: bool
) -> tuple[DescFn, PoseFn]:
    """trace + torch.jit.freeze (+ optimize_for_inference: oneDNN-blocked convolutions with prepacked weights)."""

    with torch.no_grad():
        d = torch.jit.freeze(torch.jit.trace(DescriptorOnly(net.descriptor).eval(), example, check_trace=False))
        p = torch.jit.freeze(torch.jit.trace(net.pose.eval(), maps, check_trace=False))
        if optimize:
            d, p = torch.jit.optimize_for_inference(d), torch.jit.optimize_for_inference(p)

    return without_grad(d, p)


def compiled(net: BufferXNet, freezing: bool) -> tuple[DescFn, PoseFn]:
    """torch.compile (inductor, dynamic shapes). ``freezing``: inductor's weight freezing (constant folding and
    oneDNN weight prepacking) for the descriptor; the 3DCCN is compiled without it, since inductor's freezing pass
    fails on it (``AttributeError: 'int' object has no attribute 'meta'`` in ``enforce_output_layout``, torch 2.13)."""
    d = torch.compile(lambda x: net.descriptor(x)[0], dynamic=True, options={"freezing": freezing})
    p = torch.compile(net.pose, dynamic=True)

    return without_grad(d, p)


def quantized(net: BufferXNet) -> tuple[DescFn, PoseFn]:
    """int8 dynamic quantization of the Linear layers (the point layer's Linear(16, 16); the folded Linear(3, 16) +
    LayerNorm and the convolutions are not Linear modules)."""
    import copy

    from torch.ao.quantization import quantize_dynamic

    q = quantize_dynamic(copy.deepcopy(net), {torch.nn.Linear}, dtype=torch.qint8)
    return eager(q)


def export_onnx(
    net: BufferXNet, example: torch.Tensor, maps: tuple[torch.Tensor, torch.Tensor], folder: Path
) -> tuple[Path, Path]:
    """The descriptor (dynamic batch and point axes) and the 3DCCN (dynamic batch) as ONNX files, through
    torch.export (the TorchScript-based exporter cannot export convolutions whose weights are computed in forward)."""
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as e:
        raise Unavailable(f"onnx / onnxscript not installed ({e})") from e

    desc_path, pose_path = folder / "descriptor.onnx", folder / "pose.onnx"
    batch, points = torch.export.Dim("batch"), torch.export.Dim("points")
    with torch.no_grad():
        try:
            torch.onnx.export(
                DescriptorOnly(net.descriptor).eval(),
                (example,),
                desc_path,
                dynamic_shapes=({0: batch, 1: points},),
                dynamo=True,
                opset_version=18,
                verbose=False,
            )
            torch.onnx.export(
                net.pose.eval(),
                maps,
                pose_path,
                dynamic_shapes=({0: batch}, {0: batch}),
                dynamo=True,
                opset_version=18,
                verbose=False,
            )
        except Exception as e:  # an exporter failure is a result of this benchmark, not a crash
            raise Unavailable(f"ONNX export failed: {type(e).__name__}: {str(e).splitlines()[0][:160]}") from e
    return desc_path, pose_path


def onnxruntime_variant(paths: tuple[Path, Path], threads: int, bucket: int) -> tuple[DescFn, PoseFn]:
    try:
        import onnxruntime as ort
    except ImportError as e:
        raise Unavailable(f"onnxruntime not installed ({e})") from e
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    d = ort.InferenceSession(str(paths[0]), opts, providers=["CPUExecutionProvider"])
    p = ort.InferenceSession(str(paths[1]), opts, providers=["CPUExecutionProvider"])
    d_in, p_in = [i.name for i in d.get_inputs()], [i.name for i in p.get_inputs()]

    def desc(x):
        x = pad_points(x, bucket) if bucket > 1 else x
        return torch.from_numpy(d.run(None, {d_in[0]: x.numpy()})[0])

    def pose(a, b):
        return torch.from_numpy(p.run(None, {p_in[0]: a.contiguous().numpy(), p_in[1]: b.contiguous().numpy()})[0])

    return desc, pose


def openvino_variant(paths: tuple[Path, Path], threads: int, bucket: int) -> tuple[DescFn, PoseFn]:
    try:
        import openvino as ov
    except ImportError as e:
        raise Unavailable(f"openvino not installed ({e})") from e
    core = ov.Core()
    props = {"INFERENCE_NUM_THREADS": threads, "INFERENCE_PRECISION_HINT": "f32", "PERFORMANCE_HINT": "LATENCY"}
    d = core.compile_model(core.read_model(str(paths[0])), "CPU", props)
    p = core.compile_model(core.read_model(str(paths[1])), "CPU", props)
    dreq, preq = d.create_infer_request(), p.create_infer_request()

    def desc(x):
        x = pad_points(x, bucket) if bucket > 1 else x
        return torch.from_numpy(dreq.infer([x.numpy()])[0].copy())

    def pose(a, b):
        return torch.from_numpy(preq.infer([a.contiguous().numpy(), b.contiguous().numpy()])[0].copy())

    return desc, pose


# ------------------------------------------------------------------------------------------------ measurement
VARIANTS = (
    "eager (no_grad, reference)",
    "eager inference_mode",
    "eager, glibc malloc keeps freed memory (mallopt)",
    "eager chunk 256",
    "eager chunk 512",
    "TorchScript trace+freeze",
    "TorchScript freeze+optimize_for_inference",
    "torch.compile (inductor, dynamic)",
    "torch.compile (inductor, dynamic, descriptor frozen)",
    "torch.compile (inductor, dynamic), no C++ compiler on PATH",
    "int8 dynamic quantization (Linear)",
    "ONNX Runtime CPU (dynamic axes)",
    "ONNX Runtime CPU (points padded to x64)",
    "OpenVINO CPU f32 (dynamic axes)",
    "OpenVINO CPU f32 (points padded to x64)",
)


def build_variant(
    name: str, net: BufferXNet, example: torch.Tensor, maps: tuple[torch.Tensor, torch.Tensor], threads: int
) -> tuple[DescFn, PoseFn]:
    """(descriptor function, 3DCCN function) of one variant; raises :class:`Unavailable`."""
    if name.startswith("eager"):
        if "mallopt" in name:
            keep_freed_memory()
        return eager(net, inference_mode="inference_mode" in name)
    if name.startswith("TorchScript"):
        return torchscript(net, example, maps, optimize="optimize_for_inference" in name)
    if name.startswith("torch.compile"):
        return compiled(net, freezing="frozen" in name)
    if name.startswith("int8"):
        return quantized(net)
    paths = export_onnx(net, example, maps, Path(tempfile.mkdtemp(prefix="bufferx-onnx-")))
    bucket = 64 if "padded" in name else 1
    if name.startswith("ONNX Runtime"):
        return onnxruntime_variant(paths, threads, bucket)
    return openvino_variant(paths, threads, bucket)


def network_flops(net: BufferXNet) -> tuple[float, float]:
    """Floating-point operations (2 per multiply-add) of the convolutions: per patch (descriptor) and per map pair
    (3DCCN, as it runs: 3-D convs as 2-D convs over (channel, row)-stacked channels)."""
    d, cfg = net.descriptor, net.descriptor.cfg
    H, W = cfg.height, cfg.sectors
    weights = d.radial_conv.weight.numel() + sum(layer.conv.weight.numel() for layer in d.cyl_convs)
    weights += sum(m.weight.numel() for m in d.attention if isinstance(m, torch.nn.Conv2d))
    pose, rows = net.pose, H - 2
    co, ci = pose.conv1.weight.shape[:2]
    macs = 2 * pose.reduce.weight.numel() * H * W
    macs += (co * (rows - 2)) * (ci * rows) * 9 * W * W + (co * (rows - 4)) * (ci * (rows - 2)) * 9 * W * W
    return 2.0 * weights * H * W, 2.0 * macs


def matmul_gflops(size: int = 2048, repeats: int = 3) -> float:
    """float32 matrix product throughput of torch on this machine at the current thread count (best of repeats)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2.0 * size**3 / best / 1e9


def run_pass(desc: DescFn, pose: PoseFn, chunks: list[torch.Tensor], map_p: torch.Tensor, map_q: torch.Tensor):
    t0 = time.perf_counter()
    d = torch.cat([desc(c) for c in chunks])
    t1 = time.perf_counter()
    s = torch.cat([pose(a, b) for a, b in zip(torch.split(map_p, POSE_CHUNK), torch.split(map_q, POSE_CHUNK))])
    return d.float(), s.float(), t1 - t0, time.perf_counter() - t1


def worker(name: str, inputs: Inputs, chunk_size: int, threads: int, repeats: int) -> dict:
    """One variant in a fresh process: first call (build + one chunk + one 3DCCN batch), then the best of
    ``repeats`` passes over every input; the outputs are returned for the comparison with eager."""
    from bufferx_o3d.networks import fuse_for_inference
    from bufferx_o3d.weights import load_network

    torch.set_num_threads(threads)
    size = int(name.split("chunk ")[1]) if "chunk " in name else chunk_size
    chunks = inputs.chunks(size)
    net = fuse_for_inference(load_network(BufferXConfig(), None))
    # Two distinct map tensors: traced or exported with one tensor for both inputs, the graph reads one input twice.
    example, maps = chunks[len(chunks) // 2], (inputs.map_p[:POSE_CHUNK], inputs.map_q[:POSE_CHUNK])
    t0 = time.perf_counter()
    try:
        desc, pose = build_variant(name, net, example, maps, threads)
        desc(chunks[0])
        pose(inputs.map_p[:POSE_CHUNK], inputs.map_q[:POSE_CHUNK])
    except Unavailable as e:
        return {"unavailable": str(e)}
    except Exception as e:  # a runtime that fails to build or run is a result, not fatal for the other variants
        return {"unavailable": f"{type(e).__name__}: {(str(e).splitlines() or [''])[0][:200]}"}
    first = time.perf_counter() - t0
    best_d = best_p = float("inf")
    passes = []
    for _ in range(repeats):
        d, s, td, tp = run_pass(desc, pose, chunks, inputs.map_p, inputs.map_q)
        best_d, best_p = min(best_d, td), min(best_p, tp)
        passes.append(td + tp)
    return {
        "first_call_s": first,
        "first_pass_s_per_1000": passes[0] / len(d) * 1000,
        "desc_s_per_1000": best_d / len(d) * 1000,
        "pose_s_per_1000": best_p / len(s) * 1000,
        "desc": d,
        "scores": s,
    }


def agreement(result: dict, reference: dict) -> dict:
    """Descriptor max abs difference and min cosine, yaw-offset (soft-argmax, sectors) max difference and share
    within 0.05 sector, against eager float32 on the same inputs."""
    d, d_ref = result["desc"], reference["desc"]
    yaw, yaw_ref = soft_argmax_offset(result["scores"]), soft_argmax_offset(reference["scores"])
    W = result["scores"].shape[-1]
    diff = (yaw - yaw_ref).abs()
    diff = torch.minimum(diff, W - diff)
    return {
        "max_abs": float((d - d_ref).abs().max()),
        "min_cos": float((d * d_ref).sum(-1).min()),
        "yaw_max": float(diff.max()),
        "yaw_agree": float((diff < 0.05).float().mean()),
    }


def table(rows: list[dict], pose_share: float) -> str:
    head = (
        "| variant | descriptor s / 1,000 patches | 3DCCN s / 1,000 pairs | networks speed-up | first call s "
        "| first pass s / 1,000 patches "
        "| desc. max abs diff | desc. min cosine | yaw max diff (sectors) | yaw within 0.05 |"
    )
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    base = rows[0]["desc_s_per_1000"] + rows[0]["pose_s_per_1000"] * pose_share
    for r in rows:
        if "unavailable" in r:
            lines.append(f"| {r['variant']} | unavailable: {r['unavailable']} | | | | | | | | |")
            continue
        total = r["desc_s_per_1000"] + r["pose_s_per_1000"] * pose_share
        lines.append(
            f"| {r['variant']} | {r['desc_s_per_1000']:.3f} | {r['pose_s_per_1000']:.3f} | {base / total:.2f}x "
            f"| {r['first_call_s']:.2f} | {r['first_pass_s_per_1000']:.3f} | {r['max_abs']:.1e} | {r['min_cos']:.6f} | {r['yaw_max']:.3f} "
            f"| {100 * r['yaw_agree']:.1f}% |"
        )
    return "\n".join(lines)


def save_inputs(inputs: Inputs, path: Path) -> None:
    torch.save(
        {
            "patches": [(p, torch.from_numpy(d)) for p, d in inputs.patches],
            "map_p": inputs.map_p,
            "map_q": inputs.map_q,
        },
        path,
    )


def load_inputs(path: Path) -> Inputs:
    blob = torch.load(path)
    return Inputs([(p, d.numpy()) for p, d in blob["patches"]], blob["map_p"], blob["map_q"])


def run_variants(names: list[str], inputs: Inputs, args: argparse.Namespace, work: Path) -> list[dict]:
    """Each variant in a worker process (files under ``work``); rows with the agreement against the first."""
    save_inputs(inputs, work / "inputs.pt")
    rows, reference = [], None
    for i, name in enumerate(names):
        result_path = work / f"result{i}.pt"
        # Each variant in a fresh process with a fresh inductor cache: first calls are measured cold, as a new user
        # gets them, and no variant inherits another's compiled state or global settings.
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(work / f"inductor{i}")}
        if "no C++ compiler" in name:  # what a user without g++ / clang++ / MSVC gets
            (work / "empty").mkdir(exist_ok=True)
            env["PATH"] = str(work / "empty")
            env.pop("CXX", None)
        command = [sys.executable, __file__, "--worker", name, "--inputs", str(work / "inputs.pt")]
        command += ["--result", str(result_path), "--threads", str(args.threads), "--repeats", str(args.repeats)]
        command += ["--chunk-size", str(args.chunk_size)]
        try:
            proc = subprocess.run(command, env=env, capture_output=True, text=True, timeout=args.timeout)
            result = torch.load(result_path) if result_path.exists() else None
            if result is None:
                tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
                result = {"unavailable": f"worker failed (exit {proc.returncode}): {tail[:200]}"}
        except subprocess.TimeoutExpired:
            result = {"unavailable": f"over {args.timeout:.0f} s"}
        if "unavailable" not in result:
            reference = reference if reference is not None else result
            result.update(agreement(result, reference))
        rows.append({"variant": name, **{k: v for k, v in result.items() if k not in ("desc", "scores")}})
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="threads of torch, ONNX Runtime and OpenVINO")
    ap.add_argument("--repeats", type=int, default=3, help="timed passes over all inputs per variant (best kept)")
    ap.add_argument("--seed", type=int, default=0, help="the pipeline seed that samples the patches")
    ap.add_argument("--chunk-size", type=int, default=BufferXConfig().patch.chunk_size)
    ap.add_argument("--variants", default="all", help="comma-separated variant names (default: all; eager first)")
    ap.add_argument("--timeout", type=float, default=1200, help="seconds per variant")
    ap.add_argument("--shared", type=Path, default=SHARED, help="folder of the real samples")
    ap.add_argument("--out", type=Path, default=None, help="also write the table to <out>/threads<N>.md")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)  # internal: one variant in this process
    ap.add_argument("--inputs", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--result", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        tempfile.tempdir = str(args.inputs.parent)  # exports and caches of this worker go with the run's folder
        torch.save(
            worker(args.worker, load_inputs(args.inputs), args.chunk_size, args.threads, args.repeats), args.result
        )
        return

    chosen = list(VARIANTS) if args.variants == "all" else [v.strip() for v in args.variants.split(",")]
    unknown = [v for v in chosen if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variants {unknown}; choose from {list(VARIANTS)}")
    names = [VARIANTS[0]] + [v for v in chosen if v != VARIANTS[0]]
    torch.set_num_threads(args.threads)
    inputs = collect_inputs(args.shared, args.seed, args.threads)
    from bufferx_o3d.networks import fuse_for_inference
    from bufferx_o3d.weights import load_network

    net = fuse_for_inference(load_network(BufferXConfig(), None))
    with tempfile.TemporaryDirectory(prefix="bufferx-runtimes-") as work:
        rows = run_variants(names, inputs, args, Path(work))
    if "unavailable" in rows[0]:
        raise SystemExit(f"eager torch failed: {rows[0]['unavailable']}")

    # The networks' time per registration weighs the 3DCCN by the matched pairs per patch of these inputs.
    patches = sum(len(p) for p, _ in inputs.patches)
    pose_share = len(inputs.map_p) / patches
    chunks = inputs.chunks(args.chunk_size)
    cpu = cpu_capability()
    flops_desc, flops_pose = network_flops(net)
    eager_rate = (flops_desc + flops_pose * pose_share) / (
        (rows[0]["desc_s_per_1000"] + rows[0]["pose_s_per_1000"] * pose_share) / 1000
    )
    peak = matmul_gflops()
    text = "\n".join(
        [
            "# Network runtimes on CPU, float32",
            "",
            f"CPU: {cpu.model}; capability {cpu.label} (torch: {torch.backends.cpu.get_cpu_capability()}); threads {args.threads}; torch {torch.__version__}; "
            f"precision float32; chunk size {args.chunk_size}.",
            "",
            f"Inputs: {patches} patches in {len(chunks)} chunks (point axis {min(c.shape[1] for c in chunks)}-"
            f"{max(c.shape[1] for c in chunks)}) and {len(inputs.map_p)} matched map pairs, from the real samples at "
            f"pipeline seed {args.seed}. Times: best of {args.repeats} passes, each variant in a fresh process. "
            "First call: building (tracing, compiling, exporting) and one call of each network. "
            f"Networks speed-up: descriptor + 3DCCN time per patch (here {pose_share:.3f} matched pairs per patch) "
            "against eager.",
            f"Convolutions: {flops_desc / 1e6:.1f} MFLOP per patch, {flops_pose / 1e6:.1f} MFLOP per map pair; eager "
            f"runs the networks at {eager_rate / 1e9:.0f} GFLOP/s (all of their time counted), against "
            f"{peak:.0f} GFLOP/s of a 2048 x 2048 float32 matrix product on the same threads.",
            "",
            table(rows, pose_share),
            "",
        ]
    )
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / f"threads{args.threads}.md").write_text(text)


if __name__ == "__main__":
    main()
