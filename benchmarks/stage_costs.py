"""Where one registration's arithmetic and time go, stage by stage, per preset: multiply-accumulates (exact,
independent of load) and the median wall time per stage.

Per pair and configuration: patches described, mutual matches, and per stage the work done --

- networks (descriptor, 3DCCN): multiply-accumulates counted by ``torch.utils.flop_counter`` (FLOPs / 2) over the
  convolutions and matrix products;
- matching: the descriptor similarity matrix (K_p x K_q x D MACs per scale and step);
- consensus: hypotheses x matches per call, about 15 multiply-adds each (a 3x3 rotation, a translation, the squared
  error and the distance to the pivot);
- sampling: FPS distance updates (keypoints x candidates per cloud and scale, Open3D), the neighbours the radius
  searches return, and the patch covariances (N_patch x 6 MACs per patch); bootstrapping: its FPS of N_r queries
  and the N_r x support distances of the radius estimate;
- solver (RANSAC on the consensus inliers) and refinement (ICP on at most ``source_points``): time only.

Each configuration is a preset, optionally with the keypoint budget switched off (``name-full``: every N_FPS
keypoint at once, the reference path); configurations take turns on each pair (``--repeats`` rounds, medians), all
in one process, so that a loaded machine slows them alike. Pairs: the real samples in ``../shared/data`` and the
first ``--pairs`` simulated pairs of ``--datasets`` at a tuning seed.

    OMP_NUM_THREADS=1 taskset -c 1 .venv/bin/python benchmarks/stage_costs.py --tuning --seed 5002 \\
        --configs accurate,accurate-full,fast,fast-full --out docs/results/stage-costs.md
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.datasets.registry import get_suite
from bufferx_o3d.datasets.samples import load_shared_samples
from bufferx_o3d.hardware import cpu_capability
from bufferx_o3d.metrics import score_registration
from bufferx_o3d.pipeline import STAGES, BufferX
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CONSENSUS_OPS = 15  # multiply-adds per (hypothesis, match): rotation 9, translation and error 3, pivot distance 3


def config_of(name: str) -> BufferXConfig:
    """``accurate``, ``fast``, ... (:meth:`BufferXConfig.preset`); a ``-full`` suffix switches the keypoint budget
    off (every N_FPS keypoint at once)."""
    preset, full = (name[: -len("-full")], True) if name.endswith("-full") else (name, False)
    cfg = BufferXConfig.preset(preset)
    return cfg.with_overrides((("keypoint_budget", "initial", None),)) if full else cfg


class CountingBufferX(BufferX):
    """:class:`BufferX` that tallies the work of the stages whose arithmetic torch does not count."""

    def reset(self) -> None:
        self.work = {k: 0.0 for k in ("patches", "neighbours", "covariance", "matches", "matching", "consensus")}

    def describe(self, patches):
        self.work["patches"] += len(patches.keypoints)
        self.work["neighbours"] += float(patches.counts.sum())
        self.work["covariance"] += 6.0 * self.config.patch.num_patch_points * len(patches.keypoints)
        return super().describe(patches)

    def match_scale(self, fp, fq, timings):
        m = super().match_scale(fp, fq, timings)
        self.work["matching"] += float(len(fp.keypoints) * len(fq.keypoints) * fp.descriptors.shape[1])
        self.work["matches"] += len(m.source_points)
        return m

    def cross_scale_consensus(self, matches, voxel_size, spacing, timings):
        search = super().cross_scale_consensus(matches, voxel_size, spacing, timings)
        self.work["consensus"] += CONSENSUS_OPS * float(search.num_matches) ** 2
        return search


def fps_work(bx: BufferX, pair, seed: int) -> tuple[float, float]:
    """FPS distance updates of (bootstrapping, sampling): n keypoints x min(cloud, candidates x n) per FPS."""
    from bufferx_o3d.bootstrapping import estimate

    cfg = bx.config
    rng = np.random.default_rng(seed)
    src, tgt = pair.source - pair.source.mean(0), pair.target - pair.target.mean(0)
    boot = estimate(src, tgt, cfg.bootstrapping, rng)
    sv, tv = boot.voxelized(src, tgt)
    b = cfg.bootstrapping
    nr = b.num_radius_points
    boot_work = nr * min(max(len(sv), len(tv)), b.radius_fps_candidates * nr or 10**12) + nr * b.max_radius_support
    n = cfg.patch.num_keypoints
    per_cloud = sum(n * min(len(c), (cfg.patch.fps_candidates * n) or len(c)) for c in (sv, tv))
    return float(boot_work), float(per_cloud * len(cfg.scales))


def measure(bx: CountingBufferX, pair, repeats_times: list[dict]) -> dict:
    """One counted registration (FLOPs per network, the work tallies); ``repeats_times`` holds the timed runs."""
    bx.reset()
    with FlopCounterMode(display=False) as fc:
        r = bx.register(pair.source, pair.target)
    flops = fc.get_flop_counts()

    def macs(module: str) -> float:
        return sum(flops.get(module, {}).values()) / 2.0

    s = score_registration(r.transformation, pair.T_gt, pair.criteria, pair.info)
    return {
        "ok": bool(s.success),
        "work": dict(bx.work),
        "descriptor_mac": macs("MiniSpinNet"),
        "pose_mac": macs("CostVolumeNet"),
        "global_mac": macs("Global"),
        "times": {k: float(np.median([t[k] for t in repeats_times])) for k in STAGES},
        "total": float(np.median([sum(t.values()) for t in repeats_times])),
    }


def fmt(x: float) -> str:
    for unit, div in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(x) >= div:
            return f"{x / div:.2f} {unit}"
    return f"{x:.0f}"


def table(name: str, m: dict, boot_fps: float, sample_fps: float) -> list[str]:
    w, t = m["work"], m["times"]
    rows = [
        ("bootstrapping", f"FPS + radius estimate {fmt(boot_fps)} distances"),
        (
            "sampling",
            f"FPS {fmt(sample_fps)} distances; radius search {fmt(w['neighbours'])} neighbours; "
            f"covariances {fmt(w['covariance'])} MAC",
        ),
        ("descriptor", f"{fmt(m['descriptor_mac'])} MAC ({w['patches']:.0f} patches)"),
        ("matching", f"{fmt(w['matching'])} MAC"),
        ("pose", f"{fmt(m['pose_mac'])} MAC ({w['matches']:.0f} cost volumes)"),
        ("consensus", f"~{fmt(w['consensus'])} MAC"),
        ("solver", "RANSAC on the consensus inliers"),
        ("refinement", "ICP"),
    ]
    out = [f"| {name} | stage | work | time [s] | share |", "|---|---|---|---:|---:|"]
    for stage, work in rows:
        out.append(f"| | {stage} | {work} | {t[stage]:.3f} | {100 * t[stage] / max(m['total'], 1e-9):.0f}% |")
    out.append(
        f"| | **total** | {fmt(m['global_mac'])} MAC in torch | {m['total']:.3f} | {'ok' if m['ok'] else 'FAIL'} |"
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", default="accurate,accurate-full,fast,fast-full")
    ap.add_argument("--datasets", default="3dmatch,kitti")
    ap.add_argument("--pairs", type=int, default=1, help="simulated pairs per dataset")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--shared", type=Path, default=SHARED)
    ap.add_argument("--out", type=Path, default=None, help="also write the tables to this Markdown file")
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    seed = seed_from_args(args)
    names = [c.strip() for c in args.configs.split(",") if c.strip()]
    engines = {n: CountingBufferX(config_of(n)) for n in names}
    pairs = load_shared_samples(args.shared) if args.shared.is_dir() else []
    for d in get_suite("sim", args.datasets.split(","), None, args.pairs, seed):
        pairs += [d.load(i) for i in range(len(d))]
    some = next(iter(engines.values()))
    lines = [
        "# Stage costs of one registration",
        "",
        f"CPU {cpu_capability().describe()}, {torch.get_num_threads()} thread(s), precision {some.precision}, "
        f"torch {torch.__version__}; dataset seed {seed}; median of {args.repeats} timed runs per configuration, "
        "taking turns; MACs from one counted run.",
        "",
    ]
    for pair in pairs:
        times: dict[str, list[dict]] = {n: [] for n in names}
        for bx in engines.values():  # warm-up: allocations and kernel selection
            bx.reset()
            bx.register(pair.source, pair.target)
        for _ in range(args.repeats):
            for n, bx in engines.items():
                bx.reset()
                times[n].append(bx.register(pair.source, pair.target).timings)
        lines += [f"## {pair.dataset} / {pair.pair_id}", ""]
        for n, bx in engines.items():
            boot_fps, sample_fps = fps_work(bx, pair, bx.config.seed)
            lines += table(n, measure(bx, pair, times[n]), boot_fps, sample_fps) + [""]
        print("\n".join(lines[-40:]), flush=True)
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
