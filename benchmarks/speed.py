"""Speed of the BUFFER-X presets next to the tuned baselines, same process, same pairs.

1. The benchmark harness in speed mode (one worker, one thread, a discarded warm-up per method) on the
   simulated mirrors: ``--pairs`` test pairs per dataset; the baselines get their oracle voxel from a sweep on
   ``--calibration-pairs`` held-out pairs per dataset, exactly as in ``bufferx benchmark``.
2. The real samples in ``../shared/data`` when present (the 3DMatch pair; KITTI scan 5 onto scan 0), every
   method warm in this process, the baselines at the oracle voxel of the matching simulated mirror.
3. bf16 against fp32: the cosine similarity of the descriptors of the very same patches (every scale of every
   pair above), and the success of ``bufferx-bf16`` against ``bufferx-fp32`` (and of the fast preset's two).

The tables state the CPU model and capability (AVX2, AVX-512, AVX-512 BF16, AMX), the threads and the
precision each BUFFER-X method ran in: ``bufferx`` and ``bufferx-fast`` run ``precision="auto"``, which is fp32 on
a CPU without native bf16; the ``-bf16`` methods force bf16 autocast (emulated, so slow, on such a CPU).

Prints Markdown tables and writes them to ``<out>/speed.md``; the harness's own report is in ``<out>/``.

    .venv/bin/python benchmarks/speed.py --pairs 2 --out runs/speed
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from bufferx_o3d.benchmark.methods import BUFFERX_METHODS, MethodOptions, parse_methods
from bufferx_o3d.benchmark.report import speed_table, write_report
from bufferx_o3d.benchmark.runner import BenchmarkSettings, MethodRun, run_benchmark, run_method, use_single_thread
from bufferx_o3d.bootstrapping import estimate
from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.datasets.base import RegistrationPair
from bufferx_o3d.datasets.registry import PAPER_DATASETS, get_suite
from bufferx_o3d.datasets.samples import SAMPLE_MIRRORS, load_shared_samples
from bufferx_o3d.pipeline import BufferX
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def descriptor_agreement(pairs: list[RegistrationPair], seed: int = 0) -> list[dict]:
    """Per pair: cosine of bf16 and fp32 descriptors of the same patches, over every scale of both clouds."""
    bf16, fp32 = BufferX(BufferXConfig(precision="bf16")), BufferX(BufferXConfig(precision="fp32"))
    rows = []
    for pair in pairs:
        rng = np.random.default_rng(seed)
        src, tgt = pair.source - pair.source.mean(0), pair.target - pair.target.mean(0)
        boot = estimate(src, tgt, bf16.config.bootstrapping, rng)
        cos = []
        for cloud in boot.voxelized(src, tgt):
            for scale in bf16.config.scales:
                patches = bf16.sample_patches(cloud, boot.radii[scale], rng, boot.gravity_aligned)
                d16, _ = bf16.describe(patches)
                d32, _ = fp32.describe(patches)
                cos.append((d16 * d32).sum(-1))
        c = torch.cat(cos)
        rows.append(
            {
                "pair": f"{pair.dataset}/{pair.pair_id}",
                "patches": len(c),
                "mean": float(c.mean()),
                "min": float(c.min()),
                "p01": float(torch.quantile(c, 0.01)),
            }
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2, help="test pairs per simulated dataset")
    ap.add_argument("--calibration-pairs", type=int, default=1)
    ap.add_argument("--datasets", default=",".join(PAPER_DATASETS))
    ap.add_argument("--methods", default="speed")
    add_benchmark_seed_arguments(ap)
    ap.add_argument("--shared", type=Path, default=SHARED, help="folder of the real samples (skipped if absent)")
    ap.add_argument("--out", type=Path, default=Path("runs/speed"))
    args = ap.parse_args()
    args.seed = seed_from_args(args)

    specs = tuple(parse_methods(args.methods))
    options = MethodOptions(seed=args.seed)
    settings = BenchmarkSettings(
        methods=specs,
        options=options,
        pairs_per_dataset=args.pairs,
        calibration_pairs=args.calibration_pairs,
        workers=1,
        warmup=True,
    )
    datasets = get_suite("sim", args.datasets.split(","), None, args.pairs, args.seed)
    run = run_benchmark(datasets, settings, args.out)
    write_report(
        args.out,
        run.records,
        run.oracle,
        run.meta,
        command=f"benchmarks/speed.py --pairs {args.pairs} --calibration-pairs {args.calibration_pairs}",
    )
    keys = [s.key for s in specs if s.key not in run.unavailable]
    sections = ["## Simulated mirrors", "", speed_table(run.records, keys), ""]

    samples = load_shared_samples(args.shared) if args.shared.is_dir() else []
    sample_records: list[dict] = []
    if samples:
        use_single_thread()
        for pair in samples:
            mirror = SAMPLE_MIRRORS[pair.dataset]
            for spec in specs:
                if spec.key in run.unavailable:
                    continue
                voxel = run.oracle[mirror][spec.base]["voxel_size"] if spec.oracle and mirror in run.oracle else None
                if spec.oracle and voxel is None:
                    continue
                sample_records.append(run_method(pair, MethodRun(spec, voxel), options, warmup=True))
        sections += [
            "## Real samples (../shared/data), baselines at the simulated mirror's oracle voxel",
            "",
            speed_table(sample_records, keys),
            "",
        ]
        sections += [
            "Per pair: "
            + "; ".join(
                f"{r['dataset']} {r['method']} {r['total_time']:.2f} s {'ok' if r['success'] else 'FAIL'}"
                for r in sample_records
            ),
            "",
        ]

    all_records = list(run.records) + sample_records
    sections += ["## All pairs", "", speed_table(all_records, keys), ""]
    if any(s.base in BUFFERX_METHODS for s in specs):
        agree = descriptor_agreement(samples + [d.load(0) for d in datasets], args.seed)
        sections += [
            "## bf16 vs fp32 descriptors (same patches)",
            "",
            "| pair | patches | mean cosine | 1% quantile | min |",
            "|---|---:|---:|---:|---:|",
            *[f"| {a['pair']} | {a['patches']} | {a['mean']:.6f} | {a['p01']:.6f} | {a['min']:.6f} |" for a in agree],
            "",
        ]
        by = {(r["dataset"], r["pair_id"], r["method"]): r["success"] for r in all_records}
        ran = run.meta["precision"]
        for bf16, auto in (("bufferx-bf16", "bufferx"), ("bufferx-fast-bf16", "bufferx-fast")):
            fp32 = auto if ran.get(auto) == "fp32" else f"{auto}-fp32"  # 'auto' ran fp32 on this CPU, or forced
            both = [(by[(d, p, bf16)], by[(d, p, fp32)]) for (d, p, m) in by if m == bf16 and (d, p, fp32) in by]
            if both:
                sections.append(
                    f"Success of {bf16} {sum(a for a, _ in both)}/{len(both)}, of {fp32} "
                    f"{sum(b for _, b in both)}/{len(both)} on the same pairs."
                )
    text = "\n".join(
        [
            "# Speed: BUFFER-X presets vs FPFH + RANSAC and KISS-Matcher (one thread each)",
            "",
            f"CPU {run.meta['cpu']} ({run.meta['capability']}), one thread per method, torch {torch.__version__}; "
            "networks' precision: " + ", ".join(f"{k} {v}" for k, v in run.meta["precision"].items()) + ".",
            "",
            f"Wall time of the simulated part {run.meta['wall_time_s'] / 60:.1f} min.",
            "",
            *sections,
        ]
    )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "speed.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
