"""Success, precision and CPU time of config variants of one preset, same pairs, same process: the tool for
taking a default on tuning seeds.

Each variant is a name and dotted config overrides on the preset, e.g. ``fps8=patch.fps_candidates:8``; the
preset itself runs first as ``base``. The variants take turns on each pair, so that a loaded machine slows them
alike, and every registration starts from the same pipeline seed. Prints one row per variant (successes under
each dataset's criteria, median RTE / RRE over successes, median time and its ratio to ``base``, median time by
stage, source keypoints described per pair, per dataset too) and the pairs whose outcome differs from ``base``.

    .venv/bin/python benchmarks/config_variants.py --tuning --seed 5002 --pairs 4 \\
        --variant fps8=patch.fps_candidates:8,bootstrapping.radius_fps_candidates:8
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np
import torch

from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.datasets.registry import PAPER_DATASETS, get_suite
from bufferx_o3d.metrics import score_registration
from bufferx_o3d.pipeline import BufferX
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text  # a bare string such as a method name


def parse_variant(spec: str, preset: str) -> tuple[str, BufferXConfig]:
    """``name=section.field:value,...`` (or ``field:value`` for a top-level field) -> (name, the preset's config with
    the overrides, validated by :meth:`BufferXConfig.with_overrides`)."""
    name, _, body = spec.partition("=")
    if not name or not body:
        raise ValueError(f"a variant is name=section.field:value[,...], got {spec!r}")
    overrides = []
    for item in body.split(","):
        key, sep, text = item.partition(":")
        if not sep:
            raise ValueError(f"variant {name!r}: {item!r} is not section.field:value")
        section, _, field = key.strip().rpartition(".")
        overrides.append((section, field, _value(text.strip())))
    try:
        return name, BufferXConfig.preset(preset).with_overrides(overrides)
    except ValueError as exc:
        raise ValueError(f"variant {name!r}: {exc}") from None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="accurate", help="the base preset; the variants override it")
    ap.add_argument("--variant", action="append", default=[], help="name=section.field:value[,...] (repeatable)")
    ap.add_argument("--pairs", type=int, default=2, help="simulated pairs per dataset")
    ap.add_argument("--datasets", default=",".join(PAPER_DATASETS))
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    seed = seed_from_args(args)
    torch.set_num_threads(1)
    try:
        variants = [("base", BufferXConfig.preset(args.preset))] + [parse_variant(v, args.preset) for v in args.variant]
    except ValueError as e:  # pydantic's ValidationError is a ValueError too
        ap.error(str(e))
    pipelines = {name: BufferX(cfg) for name, cfg in variants}
    rows: dict[str, list[dict]] = {name: [] for name, _ in variants}
    warm = True
    for dataset in get_suite("sim", args.datasets.split(","), None, args.pairs, seed):
        for i in range(len(dataset)):
            pair = dataset.load(i)
            if warm:  # the first registration of a process pays for allocations and kernel selection
                for bx in pipelines.values():
                    bx.register(pair.source, pair.target)
                warm = False
            for name, bx in pipelines.items():
                r = bx.register(pair.source, pair.target)
                s = score_registration(r.transformation, pair.T_gt, pair.criteria, pair.info)
                rows[name].append(
                    {
                        "pair": pair.pair_id,
                        "ok": s.success,
                        "rte": s.rte,
                        "rre": s.rre,
                        "total": sum(r.timings.values()),
                        "dataset": dataset.name,
                        "keypoints": sum(r.keypoints_used.values()),
                    }
                    | r.timings
                )
            print(
                f"{pair.pair_id}: "
                + ", ".join(f"{n} {'ok' if rows[n][-1]['ok'] else 'FAIL'} {rows[n][-1]['total']:.2f} s" for n in rows),
                flush=True,
            )
    base = float(np.median([r["total"] for r in rows["base"]]))
    stages = [k for k in rows["base"][0] if k not in ("pair", "ok", "rte", "rre", "total", "dataset", "keypoints")]
    print()
    print(f"Preset {args.preset}, seed {seed}, {len(rows['base'])} pairs, one thread, bundled weights.")
    print()
    print(
        "| variant | overrides | success | median RTE / RRE | median time / pair | x base | keypoints / pair "
        "(mean) | by stage (median) |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---|")
    for (name, _), spec in zip(variants, ["-"] + [v.partition("=")[2] for v in args.variant]):
        rs = rows[name]
        ok = [r for r in rs if r["ok"]]
        med = float(np.median([r["total"] for r in rs]))
        err = (
            f"{100 * np.median([r['rte'] for r in ok]):.1f} cm / {np.median([r['rre'] for r in ok]):.2f} deg"
            if ok
            else "-"
        )
        by = ", ".join(f"{k} {np.median([r[k] for r in rs]):.2f}" for k in stages)
        kp = np.mean([r["keypoints"] for r in rs])
        print(
            f"| {name} | `{spec}` | {len(ok)} / {len(rs)} | {err} | {med:.2f} s | {med / base:.2f} | {kp:.0f} | {by} |"
        )
    datasets = list(dict.fromkeys(r["dataset"] for r in rows["base"]))
    print("\nSource keypoints described per pair (all scales; mean over the dataset's pairs):\n")
    print("| variant | " + " | ".join(datasets) + " |")
    print("|---|" + "---:|" * len(datasets))
    for name, rs in rows.items():
        means = [np.mean([r["keypoints"] for r in rs if r["dataset"] == d]) for d in datasets]
        print(f"| {name} | " + " | ".join(f"{m:.0f}" for m in means) + " |")
    for name in list(rows)[1:]:
        changed = [(a["pair"], a["ok"], b["ok"]) for a, b in zip(rows["base"], rows[name]) if a["ok"] != b["ok"]]
        if changed:
            print(
                f"\n{name} against base: "
                + "; ".join(f"{p} {'ok' if a else 'fail'} -> {'ok' if b else 'fail'}" for p, a, b in changed)
            )


if __name__ == "__main__":
    main()
