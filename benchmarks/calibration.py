"""Calibration of ``success``: right, silent wrong and refused results per method, and the margin threshold.

Pairs: the eleven simulated mirrors plus object scale (``--pairs`` each from ``--seed``), the shared real samples
(``--real``, default ``../shared/data``: the 3DMatch pair and KITTI scan 5 -> 0), and the pairs built to fool a
registration (:mod:`bufferx_o3d.sim.fooling`: uniform random cubes, a room against its own 90 / 180 deg turn, a
corridor of identical doors, a street of identical buildings; seed ``--seed``).

Methods: BUFFER-X ``accurate`` and ``fast`` run with the ambiguity check off (``ambiguity.min_margin = 0``), so that
each row holds the winner's pose ("before": what ``success`` said until the check existed) and its margin; "after"
is ``success and margin >= min_margin``, the shipped rule (the check changes ``success`` only, never the winner's
pose). FPFH + RANSAC and KISS-Matcher run at the voxel of their oracle sweep for the environment
(``docs/results/sim5-v2``: 0.025 m 3DMatch-like ... 0.4 m outdoors) and their own notion of a found pose.

A result is right when its pose meets the pair's criteria (the paper's per dataset), silent when it is reported as
a success and is not right, refused otherwise. Precision of ``success``: right among successes; recall: right among
the pairs that have a right answer to find (the fooling pairs have none the geometry can tell).

Rows go to ``--out`` (JSON lines) as they are done; a second run with the same ``--out`` skips the rows it holds.
``--choose`` (tuning seeds only) prints the threshold: below the smallest margin of a right winner (so that no
mirror loses a success), at the geometric middle between it and the largest wrong margin under it.

    python benchmarks/calibration.py --tuning --seed 5007 --pairs 2 --out runs/calibration-5007.jsonl --choose
    python benchmarks/calibration.py --pairs 3 --out runs/calibration-9000.jsonl      # test seed 9000, ~20 min
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from bufferx_o3d.benchmark.fooling import FOOLING, fooling_pair
from bufferx_o3d.benchmark.methods import FpfhRansac, KissMatcher, MethodUnavailable
from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.datasets.base import RegistrationPair
from bufferx_o3d.datasets.registry import PAPER_DATASETS, get_suite, sim_preset
from bufferx_o3d.datasets.samples import SAMPLE_MIRRORS, load_shared_samples
from bufferx_o3d.metrics import score_registration
from bufferx_o3d.pipeline import BufferX
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args

METHODS = ("accurate", "fast", "fpfh-ransac", "kiss-matcher")
MIRRORS = tuple(sim_preset(n) for n in PAPER_DATASETS) + ("objects-like",)
BASELINE_VOXEL = {
    "3dmatch-like": 0.025,
    "3dlomatch-like": 0.05,
    "scannetpp-iphone-like": 0.05,
    "scannetpp-faro-like": 0.2,
    "tiers-like": 0.2,
    "objects-like": 0.005,
    "uniform-cubes": 0.02,
    "turned-room-90": 0.05,
    "turned-room-180": 0.05,
    "door-corridor": 0.1,
}
"""the baselines' voxel per dataset: their oracle sweep's choice for FPFH + RANSAC (docs/results/sim5-v2), 0.4 m
for the outdoor mirrors and the street; objects 5 mm, cubes 2 cm, the fooling room 5 cm and the corridor 10 cm by
their scale (no sweep)"""


def baseline_voxel(dataset: str) -> float:
    return BASELINE_VOXEL.get(SAMPLE_MIRRORS.get(dataset, dataset), 0.4)


def pairs(seed: int, n: int, real: Path | None, fooling: bool, mirrors: tuple[str, ...]) -> Iterator[RegistrationPair]:
    for ds in get_suite("sim", [m[: -len("-like")] for m in mirrors], None, n, seed):
        for i in range(len(ds)):
            yield ds.load(i)
    if real is not None and real.is_dir():
        yield from load_shared_samples(real)
    if fooling:
        for name in FOOLING:
            yield fooling_pair(name, seed)


def kind(pair: RegistrationPair) -> str:
    if pair.dataset == "fooling":
        return pair.pair_id.split("/")[0]
    return pair.dataset


class Runner:
    """The four methods, built once."""

    def __init__(self, methods: tuple[str, ...]):
        self.bufferx = {}
        for m in methods:
            if m in ("accurate", "fast"):
                # the support check off, so that each row holds the winner and its margin (the keypoint budget's
                # stop rule has its own margin, keypoint_budget.decisive_margin); the repetition check runs, and
                # its refusals keep their winner (Runner.run)
                cfg = BufferXConfig.preset(m).with_overrides([("ambiguity", "min_margin", 0.0)])
                cfg.threads = 1
                self.bufferx[m] = BufferX(cfg, device="cpu")
        self.methods = methods
        self.min_margin = BufferXConfig().ambiguity.min_margin

    def run(self, method: str, pair: RegistrationPair) -> dict[str, Any]:
        t0 = time.perf_counter()
        row: dict[str, Any] = {"method": method}
        if method in self.bufferx:
            r = self.bufferx[method].register(pair.source, pair.target)
            riv = r.rivalry
            T, found = r.transformation, bool(r.success)
            if r.cause == "ambiguous":  # refused by the repetition check: the winner is what 'before' reports
                T, found = riv.winner.transformation, True
            rep = riv.repetition if riv else None
            row.update(
                cause=r.cause,
                repetition_margin=_num(rep.margin) if rep else None,
                repetition_shift=float(np.linalg.norm(rep.shift)) if rep and rep.shift is not None else None,
                repetition_turn=float(rep.turn_deg) if rep else None,
                margin=_num(r.margin),
                support_margin=_num(riv.support_margin) if riv else None,
                fitness_margin=_num(riv.fitness_margin) if riv else None,
                winner_inliers=riv.winner.num_inliers if riv else None,
                winner_fitness=riv.winner.fitness if riv else None,
                runner_up_inliers=riv.runner_up.num_inliers if riv and riv.runner_up else None,
                runner_up_fitness=riv.runner_up.fitness if riv and riv.runner_up else None,
                identity_fitness=riv.identity_fitness if riv else None,
            )
        else:
            v = baseline_voxel(kind(pair))
            m = FpfhRansac(v, max_points=20_000) if method == "fpfh-ransac" else KissMatcher(v, max_points=20_000)
            row.update(voxel_size=v)
            try:
                r = m.register(pair.source, pair.target)
                T, found = r.transformation, bool(r.found)
            except RuntimeError as exc:  # KISS-Matcher refuses some voxels ("Too small voxel size"): no pose
                T, found = np.eye(4), False
                row.update(error=str(exc))
        score = score_registration(T, pair.T_gt, pair.criteria, pair.info)
        row.update(
            found=found,
            right=bool(score.success),
            rte=_num(score.rte),
            rre=_num(score.rre),
            time=time.perf_counter() - t0,
        )
        return row


def _num(x: float) -> Any:
    return float(x) if math.isfinite(x) else ("inf" if x > 0 else None)


def margin_of(row: dict) -> float:
    """The decision's margin (:attr:`bufferx_o3d.ambiguity.Rivalry.margin`, the support ratio) of a BUFFER-X row."""
    m = row.get("support_margin")
    return math.inf if m == "inf" else (math.nan if m is None else float(m))


def repetition_margin_of(row: dict) -> float:
    """The repetition check's margin of a BUFFER-X row (inf for rows made before it existed, or without a shift)."""
    m = row.get("repetition_margin")
    return math.inf if m in ("inf", None) else float(m)


def success_after(row: dict, min_margin: float) -> bool:
    if "margin" not in row:
        return bool(row["found"])
    rep = BufferXConfig().ambiguity.min_repetition_margin
    return bool(row["found"]) and margin_of(row) >= min_margin and repetition_margin_of(row) >= rep


def table(rows: list[dict], min_margin: float) -> str:
    """The markdown table: per method, before and after the margin check (the baselines have one row)."""
    out = [
        "| method | success flag | pairs | right | silent wrong | refused | precision | recall |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        answerable = sum(r["answerable"] for r in mine)
        rep = BufferXConfig().ambiguity.min_repetition_margin
        flags = [
            ("before", lambda r: bool(r["found"])),
            (f"margin >= {min_margin:g}", lambda r: bool(r["found"]) and margin_of(r) >= min_margin),
            (f"... and repetition >= {rep:g}", None),
        ]
        for label, flag in flags if "margin" in mine[0] else [("its own", lambda r: bool(r["found"]))]:
            ok = [flag(r) if flag else success_after(r, min_margin) for r in mine]
            right = sum(o and r["right"] for o, r in zip(ok, mine))
            silent = sum(o and not r["right"] for o, r in zip(ok, mine))
            prec = f"{right / (right + silent):.3f}" if right + silent else "-"
            rec = f"{sum(o and r['right'] and r['answerable'] for o, r in zip(ok, mine)) / answerable:.3f}"
            out.append(
                f"| {method} | {label} | {len(mine)} | {right} | {silent} | {len(mine) - sum(ok)} | {prec} | {rec} |"
            )
    return "\n".join(out)


SILENT_COST = 2
"""a silent wrong pose counts as this many refused right ones: a wrong loop closure bends the map, a refused one
waits for the next candidate"""


def choose_threshold(rows: list[dict]) -> tuple[float, str]:
    """The threshold these (tuning) rows suggest: among the geometric middles between successive distinct margins
    of BUFFER-X winners, the one with the fewest errors, a silent wrong pose counting :data:`SILENT_COST` times a
    right pose refused; of several such, the middle one of the first run of them."""
    rows = [r for r in rows if "margin" in r and r["found"]]
    ms = sorted({margin_of(r) for r in rows if math.isfinite(margin_of(r))})
    candidates = [math.sqrt(a * b) for a, b in zip(ms, ms[1:])] or [1.0]

    def cost(t: float) -> int:
        silent = sum(not r["right"] and margin_of(r) >= t for r in rows)
        lost = sum(r["right"] and r["answerable"] and margin_of(r) < t for r in rows)
        return SILENT_COST * silent + lost

    costs = [cost(t) for t in candidates]
    best = min(costs)
    first = costs.index(best)
    last = first
    while last + 1 < len(costs) and costs[last + 1] == best:
        last += 1
    t = candidates[(first + last) // 2]
    silent = sum(not r["right"] and margin_of(r) >= t for r in rows)
    lost = sum(r["right"] and r["answerable"] and margin_of(r) < t for r in rows)
    return t, (
        f"threshold {t:.3g} (cost {best}: {silent} silent wrong x {SILENT_COST} + {lost} right refused, of "
        f"{sum(not r['right'] for r in rows)} wrong and {sum(r['right'] for r in rows)} right winners; the same cost "
        f"from {candidates[first]:.3g} to {candidates[last]:.3g})"
    )


def per_dataset(rows: list[dict], min_margin: float) -> str:
    """Success rate [%] per dataset and BUFFER-X preset, before and after the margin check."""
    rows = [r for r in rows if "margin" in r]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    out = ["| dataset | " + " | ".join(f"{m} before | {m} after" for m in methods) + " |"]
    out.append("|---|" + "---:|" * (2 * len(methods)))
    for d in dict.fromkeys(r["dataset"] for r in rows):
        cells = []
        for m in methods:
            mine = [r for r in rows if r["dataset"] == d and r["method"] == m]
            before = sum(r["found"] and r["right"] for r in mine)
            after = sum(success_after(r, min_margin) and r["right"] for r in mine)
            cells += [f"{before}/{len(mine)}", f"{after}/{len(mine)}"]
        out.append(f"| {d} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def sweep(rows: list[dict], thresholds: list[float]) -> str:
    """Per threshold: the BUFFER-X results that stay silent wrong and the right ones it refuses."""
    rows = [r for r in rows if "margin" in r and r["found"]]
    out = ["| threshold | silent wrong | right refused | right kept |", "|---:|---:|---:|---:|"]
    for t in thresholds:
        silent = sum(not r["right"] and margin_of(r) >= t for r in rows)
        lost = sum(r["right"] and r["answerable"] and margin_of(r) < t for r in rows)
        kept = sum(r["right"] and margin_of(r) >= t for r in rows)
        out.append(f"| {t:g} | {silent} | {lost} | {kept} |")
    return "\n".join(out)


def band(rows: list[dict], t: float) -> str:
    """How many BUFFER-X margins fall within a factor 2 of the threshold ``t``."""
    ms = [margin_of(r) for r in rows if "margin" in r and r["found"]]
    near = [m for m in ms if t / 2 < m < 2 * t]
    return f"{len(near)} of {len(ms)} BUFFER-X margins within a factor 2 of the threshold {t:.3g}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3, help="pairs per simulated mirror")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--mirrors", default=",".join(MIRRORS), help="simulated mirrors (comma-separated presets)")
    ap.add_argument("--real", type=Path, default=Path("../shared/data"), help="folder of the shared real samples")
    ap.add_argument("--no-fooling", action="store_true", help="leave out the pairs built to fool it")
    ap.add_argument("--out", type=Path, required=True, help="JSON lines, one per (pair, method); resumable")
    ap.add_argument("--choose", action="store_true", help="print the threshold these rows suggest (tuning only)")
    ap.add_argument("--report", action="store_true", help="only print the table of the rows in --out")
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    seed = seed_from_args(args)
    if args.choose and not args.tuning:
        ap.error("--choose takes the threshold from tuning seeds only: add --tuning")
    methods = tuple(m for m in args.methods.split(",") if m)
    if unknown := set(methods) - set(METHODS):
        ap.error(f"unknown methods {sorted(unknown)}; choose from {', '.join(METHODS)}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    done = [json.loads(line) for line in args.out.read_text().splitlines()] if args.out.exists() else []
    have = {(r["pair_id"], r["method"]) for r in done}
    rows = list(done)
    if not args.report:
        import torch

        torch.set_num_threads(1)
        runner = Runner(methods)
        mirrors = tuple(m for m in args.mirrors.split(",") if m)
        with args.out.open("a") as f:
            for pair in pairs(seed, args.pairs, args.real, not args.no_fooling, mirrors):
                for method in methods:
                    if (pair.pair_id, method) in have:
                        continue
                    try:
                        row = runner.run(method, pair)
                    except MethodUnavailable as exc:
                        print(f"{method}: {exc}", flush=True)
                        continue
                    row.update(
                        pair_id=pair.pair_id,
                        dataset=kind(pair),
                        seed=seed,
                        answerable=bool(pair.meta.get("answerable", True)),
                    )
                    f.write(json.dumps(row) + "\n")
                    f.flush()
                    rows.append(row)
                    print(
                        f"{pair.pair_id:34s} {method:12s} {'right' if row['right'] else 'WRONG'} "
                        f"found {row['found']!s:5s} margin {row.get('support_margin', '-')!s:.6s} "
                        f"RTE {row['rte'] or 0:.2f} RRE {row['rre'] or 0:.1f} {row['time']:.1f}s",
                        flush=True,
                    )
    min_margin = BufferXConfig().ambiguity.min_margin
    print(f"\nseed {seed}, {len({r['pair_id'] for r in rows})} pairs\n")
    print(table(rows, min_margin))
    print("\n" + per_dataset(rows, min_margin))
    print("\n" + band(rows, min_margin))
    if args.choose:
        print("\n" + choose_threshold(rows)[1])
        print("\n" + sweep(rows, [1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0, 2.2, 2.5, 3.0]))


if __name__ == "__main__":
    main()
