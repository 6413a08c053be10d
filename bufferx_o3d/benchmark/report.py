"""Tables, files and plots of a benchmark run: a Markdown report like the paper's Table 1, CSV/JSON of every
pair, and figures (success rate per dataset and method, error distributions, time per stage).

Success rate is the share of test pairs meeting the dataset's criteria; RTE and RRE are averaged over the
successful pairs only (the paper's definitions). Ranks are per dataset by success rate, ties sharing the mean of
their ranks, and averaged over datasets as in Table 1's last column.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Iterable, Optional, Sequence

import numpy as np

from bufferx_o3d.benchmark.methods import LABELS, ORACLE_SUFFIX
from bufferx_o3d.datasets.registry import HETERO_DATASETS, PAPER_DATASETS, display_name

METHOD_ORDER = (
    "fpfh-ransac",
    "fpfh-ransac+oracle",
    "fpfh-fgr",
    "fpfh-fgr+oracle",
    "kiss-matcher",
    "kiss-matcher+oracle",
    "bufferx-km",
    "bufferx-rm",
    "bufferx-fast-full",
    "bufferx-fast",
    "bufferx-balanced",
    "bufferx-fast-fp32",
    "bufferx-fast-bf16",
    "bufferx-fp32",
    "bufferx-bf16",
    "bufferx-paper",
    "bufferx-full",
    "bufferx-raw",
    "bufferx",
)
"""Table rows: baselines (default, then oracle voxel) first and ours last, as in the paper."""


def method_label(key: str) -> str:
    base = key[: -len(ORACLE_SUFFIX)] if key.endswith(ORACLE_SUFFIX) else key
    return LABELS.get(base, base) + (" + oracle" if key.endswith(ORACLE_SUFFIX) else "")


def _mean(values: Iterable[Optional[float]]) -> Optional[float]:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.mean(vals)) if vals else None


def _median(values: Iterable[Optional[float]]) -> Optional[float]:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.median(vals)) if vals else None


def summarize(records: Sequence[dict]) -> dict[tuple[str, str], dict]:
    """Per ``(dataset, method)``: pairs, successes, success rate [%], mean and median RTE [cm] / RRE [deg] on successes,
    mean time per pair [s] and per stage, peak memory [MiB], errors, voxel sizes used."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        groups.setdefault((r["dataset"], r["method"]), []).append(r)
    out = {}
    for key, rs in groups.items():
        ok = [r for r in rs if r["success"]]
        stages: dict[str, list[float]] = {}
        for r in rs:
            for stage, t in (r.get("timings") or {}).items():
                stages.setdefault(stage, []).append(float(t))
        voxels = sorted({round(float(r["voxel_size"]), 6) for r in rs if r.get("voxel_size") is not None})
        out[key] = {
            "dataset": key[0],
            "method": key[1],
            "pairs": len(rs),
            "successes": len(ok),
            "success_rate": 100.0 * len(ok) / len(rs),
            "rte_cm": None if not ok else 100.0 * _mean(r["rte"] for r in ok),
            "rre_deg": _mean(r["rre"] for r in ok),
            "rte_median_cm": None if not ok else 100.0 * _median(r["rte"] for r in ok),
            "rre_median_deg": _median(r["rre"] for r in ok),
            "time_s": _mean(r.get("total_time") for r in rs),
            "stage_time_s": {k: float(np.sum(v)) / len(rs) for k, v in stages.items()},
            "peak_rss_mb": max((float(r.get("peak_rss_mb") or 0.0) for r in rs), default=0.0),
            "errors": sum(1 for r in rs if r.get("error")),
            "voxel_sizes": voxels,
        }
    return out


def ordered_methods(records: Sequence[dict]) -> list[str]:
    present = {r["method"] for r in records}
    return [m for m in METHOD_ORDER if m in present] + sorted(present - set(METHOD_ORDER))


def ordered_datasets(records: Sequence[dict]) -> list[str]:
    """Table 1's column order (real names or their ``-like`` mirrors), then any others as they come."""
    present = list(dict.fromkeys(r["dataset"] for r in records))
    order = {n: k for k, n in enumerate(PAPER_DATASETS + HETERO_DATASETS)}
    rank = {d: order.get(d, order.get(d.removesuffix("-like"), len(order))) for d in present}
    return sorted(present, key=lambda d: (rank[d], present.index(d)))


def average_ranks(
    summary: dict[tuple[str, str], dict], datasets: Sequence[str], methods: Sequence[str]
) -> dict[str, float]:
    """Mean over datasets of each method's rank by success rate (1 = best; ties share their mean rank)."""
    ranks: dict[str, list[float]] = {m: [] for m in methods}
    for d in datasets:
        rates = {m: summary[(d, m)]["success_rate"] for m in methods if (d, m) in summary}
        ordered = sorted(rates.values(), reverse=True)
        for m, rate in rates.items():
            first = ordered.index(rate) + 1
            ties = ordered.count(rate)
            ranks[m].append(first + (ties - 1) / 2.0)
    return {m: float(np.mean(v)) for m, v in ranks.items() if v}


def _fmt(value: Optional[float], digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def success_table(summary: dict, datasets: Sequence[str], methods: Sequence[str]) -> str:
    """Markdown: success rate [%] per dataset (columns) and method (rows), best in bold, plus average rank."""
    ranks = average_ranks(summary, datasets, methods)
    best = {
        d: max((summary[(d, m)]["success_rate"] for m in methods if (d, m) in summary), default=None) for d in datasets
    }
    best_rank = min(ranks.values(), default=None)
    lines = [
        "| Method | " + " | ".join(display_name(d) for d in datasets) + " | Avg. rank |",
        "|---|" + "---:|" * (len(datasets) + 1),
    ]
    for m in methods:
        cells = []
        for d in datasets:
            s = summary.get((d, m))
            if s is None:
                cells.append("n/a")
                continue
            text = _fmt(s["success_rate"])
            cells.append(f"**{text}**" if s["success_rate"] == best[d] else text)
        rank = ranks.get(m)
        rank_text = _fmt(rank)
        cells.append(f"**{rank_text}**" if rank is not None and rank == best_rank else rank_text)
        lines.append(f"| {method_label(m)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def error_table(summary: dict, datasets: Sequence[str], methods: Sequence[str]) -> str:
    """Markdown: median RTE [cm] / RRE [deg] over successful pairs (the paper's tables give medians too)."""
    lines = ["| Method | " + " | ".join(display_name(d) for d in datasets) + " |", "|---|" + "---:|" * len(datasets)]
    for m in methods:
        cells = []
        for d in datasets:
            s = summary.get((d, m))
            cells.append("n/a" if s is None else f"{_fmt(s['rte_median_cm'], 1)} / {_fmt(s['rre_median_deg'])}")
        lines.append(f"| {method_label(m)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def timing_table(records: Sequence[dict], methods: Sequence[str]) -> str:
    """Markdown: per method, mean time per pair [s] split by stage, and the peak memory of a worker [MiB]."""
    lines = [
        "| Method | pairs | time / pair [s] | by stage [s] | peak RSS [MiB] | peak above start [MiB] |",
        "|---|---:|---:|---|---:|---:|",
    ]
    for m in methods:
        rs = [r for r in records if r["method"] == m]
        if not rs:
            continue
        stages: dict[str, float] = {}
        for r in rs:
            for k, t in (r.get("timings") or {}).items():
                stages[k] = stages.get(k, 0.0) + float(t) / len(rs)
        split = ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if v >= 0.005) or "-"
        peak = max(float(r.get("peak_rss_mb") or 0.0) for r in rs)
        delta = max(float(r.get("peak_delta_mb") or 0.0) for r in rs)
        lines.append(
            f"| {method_label(m)} | {len(rs)} | {_fmt(_mean(r.get('total_time') for r in rs))} | "
            f"{split} | {peak:.0f} | {delta:.0f} |"
        )
    return "\n".join(lines)


SPEED_REFERENCES = ("fpfh-ransac+oracle", "fpfh-ransac")
"""the method times are compared with in :func:`speed_table`, the first one present"""


def speed_table(records: Sequence[dict], methods: Sequence[str]) -> str:
    """Markdown: per method, success over all pairs, median RTE / RRE over its successes, median time per pair and
    its ratio to FPFH + RANSAC
    (oracle voxel when it ran) on the same pairs, median time per stage, and peak memory.

    Only pairs that every listed method ran are counted, so the medians compare like with like.
    """
    ran = {m: {(r["dataset"], r["pair_id"]) for r in records if r["method"] == m} for m in methods}
    ran = {m: p for m, p in ran.items() if p}
    if not ran:
        return ""
    common = set.intersection(*ran.values())
    ref = next((m for m in SPEED_REFERENCES if m in ran), None)
    rows = {m: [r for r in records if r["method"] == m and (r["dataset"], r["pair_id"]) in common] for m in ran}
    med = {m: float(np.median([float(r["total_time"]) for r in rs])) if rs else float("nan") for m, rs in rows.items()}
    ref_label = method_label(ref) if ref else "-"
    lines = [
        f"| Method | pairs | success [%] | median RTE [cm] / RRE [deg] | median time / pair [s] | x {ref_label} "
        f"| median by stage [s] | peak RSS [MiB] |",
        "|---|---:|---:|---:|---:|---:|---|---:|",
    ]
    for m in methods:
        rs = rows.get(m)
        if not rs:
            continue
        stages = list(dict.fromkeys(k for r in rs for k in (r.get("timings") or {})))  # pipeline order
        split = ", ".join(
            f"{k} {v:.2f}"
            for k in stages
            if (v := float(np.median([float((r.get("timings") or {}).get(k, 0.0)) for r in rs]))) >= 0.005
        )
        ratio = f"{med[m] / med[ref]:.2f}" if ref and med[ref] > 0 else "-"
        success = 100.0 * sum(bool(r["success"]) for r in rs) / len(rs)
        ok = [r for r in rs if r["success"]]
        rte, rre = _median(100.0 * float(r["rte"]) for r in ok), _median(r["rre"] for r in ok)
        peak = max(float(r.get("peak_rss_mb") or 0.0) for r in rs)
        lines.append(
            f"| {method_label(m)} | {len(rs)} | {success:.0f} | {_fmt(rte, 1)} / {_fmt(rre)} | {med[m]:.2f} "
            f"| {ratio} | {split or '-'} | {peak:.0f} |"
        )
    return "\n".join(lines)


def oracle_table(oracle: dict[str, dict[str, dict]]) -> str:
    """Markdown: the voxel size each baseline got per dataset, and its successes in the sweep."""
    if not oracle:
        return ""
    bases = sorted({b for v in oracle.values() for b in v})
    lines = ["| Dataset | " + " | ".join(LABELS.get(b, b) for b in bases) + " |", "|---|" + "---:|" * len(bases)]
    for d, choices in oracle.items():
        cells = []
        for b in bases:
            c = choices.get(b)
            cells.append("-" if c is None else f"{c['voxel_size']:g} m ({c['successes']}/{c['pairs']})")
        lines.append(f"| {display_name(d)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


CSV_FIELDS = (
    "dataset",
    "pair_id",
    "method",
    "label",
    "success",
    "found",
    "rte",
    "rre",
    "rmse",
    "voxel_size",
    "total_time",
    "peak_rss_mb",
    "peak_delta_mb",
    "overlap",
    "error",
)


def write_csv(path: Path, records: Sequence[dict]) -> Path:
    """Every pair and method, one row each; stage times as ``t_<stage>`` columns."""
    stages = sorted({k for r in records for k in (r.get("timings") or {})})
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(CSV_FIELDS) + [f"t_{s}" for s in stages])
        for r in records:
            t = r.get("timings") or {}
            w.writerow([r.get(f) for f in CSV_FIELDS] + [t.get(s) for s in stages])
    return path


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def plot_success_rates(path: Path, summary: dict, datasets: Sequence[str], methods: Sequence[str]) -> Path:
    """Grouped bars: success rate per dataset, one bar per method."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(max(6.0, 1.1 * len(datasets) + 2), 4.2), layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(datasets))
    for k, (m, c) in enumerate(zip(methods, _colors(len(methods)))):
        rates = [summary[(d, m)]["success_rate"] if (d, m) in summary else 0.0 for d in datasets]
        ax.bar(
            x - 0.4 + width * (k + 0.5),
            rates,
            width,
            label=method_label(m),
            color=c,
            hatch="//" if m.endswith(ORACLE_SUFFIX) else None,
            edgecolor="white",
            linewidth=0.3,
        )
    ax.set_xticks(x, [display_name(d) for d in datasets], rotation=30, ha="right")
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncols=3, loc="upper center", bbox_to_anchor=(0.5, -0.32), frameon=False)
    fig.savefig(path, dpi=130)
    return path


def plot_errors(path: Path, records: Sequence[dict], methods: Sequence[str]) -> Path:
    """Cumulative distributions of RTE and RRE over every pair where the method returned a pose."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, key, unit in ((axes[0], "rte", "RTE [m]"), (axes[1], "rre", "RRE [deg]")):
        for m, c in zip(methods, _colors(len(methods))):
            rs = [r for r in records if r["method"] == m]
            vals = np.sort([max(float(r[key]), 1e-4) for r in rs if r.get("found") and r.get(key) is not None])
            if len(vals) and rs:
                ax.step(
                    vals,
                    np.arange(1, len(vals) + 1) / len(rs) * 100,
                    where="post",
                    color=c,
                    linestyle="--" if m.endswith(ORACLE_SUFFIX) else "-",
                    label=method_label(m),
                    linewidth=2.2 if m.startswith("bufferx") else 1.2,
                )
        ax.set_xscale("log")
        ax.set_xlabel(unit)
        ax.set_ylabel("pairs with a smaller error [%]")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="lower right")
    fig.savefig(path, dpi=130)
    return path


def plot_timings(path: Path, records: Sequence[dict], methods: Sequence[str]) -> Path:
    """Stacked bars: mean time per pair of each method, split by stage."""
    from matplotlib.figure import Figure

    means: dict[str, dict[str, float]] = {}
    for m in methods:
        rs = [r for r in records if r["method"] == m]
        for r in rs:
            for k, t in (r.get("timings") or {}).items():
                means.setdefault(m, {}).setdefault(k, 0.0)
                means[m][k] += float(t) / len(rs)
    stages = list(dict.fromkeys(k for m in methods for k in means.get(m, {})))
    fig = Figure(figsize=(8, 0.45 * len(methods) + 2.0), layout="constrained")
    ax = fig.add_subplot()
    left = np.zeros(len(methods))
    for s, c in zip(stages, _colors(len(stages))):
        vals = np.array([means.get(m, {}).get(s, 0.0) for m in methods])
        ax.barh(range(len(methods)), vals, left=left, color=c, label=s)
        left += vals
    ax.set_yticks(range(len(methods)), [method_label(m) for m in methods])
    ax.invert_yaxis()
    ax.set_xlabel("mean time per pair [s]")
    ax.legend(fontsize=7, ncols=6, loc="upper center", bbox_to_anchor=(0.5, -0.18), frameon=False)
    fig.savefig(path, dpi=130)
    return path


def _settings_lines(settings: dict) -> list[str]:
    opts = settings.get("options") or {}
    if not opts:
        return []
    cap = opts.get("baseline_max_points")
    grid = ", ".join(f"{v:g}" for v in settings.get("voxel_grid") or [])
    return [
        f"Baselines: fixed voxel {opts.get('default_voxel'):g} m, or the oracle voxel from {{{grid}}} m chosen on "
        f"{settings.get('calibration_pairs')} calibration pair(s) per dataset; at most "
        f"{cap if cap else 'all'} points per cloud after voxelization; RANSAC {opts.get('ransac_iterations')} "
        f"iterations (BUFFER-X's solver too); seed {opts.get('seed')}.",
        "",
    ]


def _precision_lines(precision: dict) -> list[str]:
    if not precision:
        return []
    listed = ", ".join(f"{method_label(k)} {v}" for k, v in precision.items())
    return [f"Networks' precision: {listed}.", ""]


def write_report(
    out: Path, records: Sequence[dict], oracle: dict, meta: dict, command: Optional[str] = None
) -> dict[str, Path]:
    """Write ``report.md``, ``pairs.csv``, ``pairs.json``, ``summary.json`` and the figures under ``out``."""
    out = Path(out)
    if not records:
        raise ValueError("no scored pairs to report")
    datasets, methods = ordered_datasets(records), ordered_methods(records)
    summary = summarize(records)
    ranks = average_ranks(summary, datasets, methods)
    files = {
        "csv": write_csv(out / "pairs.csv", records),
        "success_plot": plot_success_rates(out / "success_rates.png", summary, datasets, methods),
        "error_plot": plot_errors(out / "errors.png", records, methods),
        "timing_plot": plot_timings(out / "timings.png", records, methods),
    }
    (out / "pairs.json").write_text(json.dumps(list(records), indent=1))
    (out / "summary.json").write_text(
        json.dumps(
            {"per_dataset": [dict(v) for v in summary.values()], "average_rank": ranks, "oracle": oracle, "run": meta},
            indent=2,
        )
    )
    files["json"], files["summary"] = out / "pairs.json", out / "summary.json"
    criteria = {r["dataset"]: r.get("criteria") or {} for r in records}
    crit_text = "; ".join(
        f"{display_name(d)}: "
        + ", ".join(
            f"{k.upper()} {'<=' if k == 'rmse' else '<'} {v:g}" + (" deg" if k == "rre" else " m") for k, v in c.items()
        )
        for d, c in criteria.items()
    )
    lines = ["# Generalization benchmark", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [
        f"Started {meta.get('started', '?')}, wall time {_fmt((meta.get('wall_time_s') or 0) / 60, 1)} min, "
        f"engine {meta.get('engine', '?')} with {meta.get('workers', '?')} workers "
        f"on a machine with {meta.get('cpu_count', '?')} CPUs"
        + (f" ({meta['cpu']}, {meta.get('capability', '?')})" if meta.get("cpu") else "")
        + ", one thread per worker.",
        "",
        *_precision_lines(meta.get("precision") or {}),
        *_settings_lines(meta.get("settings") or {}),
        "## Success rate [%]",
        "",
        success_table(summary, datasets, methods),
        "",
        f"Success criteria: {crit_text}.",
        "",
        "## Median RTE [cm] / RRE [deg] on successful pairs",
        "",
        error_table(summary, datasets, methods),
        "",
        "## Time per pair and memory",
        "",
        timing_table(records, methods),
        "",
        "## Speed: medians on the pairs every method ran",
        "",
        speed_table(records, methods),
        "",
    ]
    if oracle:
        lines += [
            "## Oracle voxel sizes (chosen on calibration pairs, not the test pairs)",
            "",
            oracle_table(oracle),
            "",
        ]
    notes = []
    for m, why in (meta.get("unavailable") or {}).items():
        notes.append(f"- {method_label(m)} was not run: {why}")
    errors = [r for r in records if r.get("error")]
    if errors:
        notes.append(f"- {len(errors)} registrations raised an error and count as failures (see pairs.csv)")
    untrained = {r["method"] for r in records if (r.get("details") or {}).get("trained_weights") is False}
    for m in sorted(untrained):
        notes.append(f"- {method_label(m)} ran with an untrained network: its numbers say nothing about BUFFER-X")
    if notes:
        lines += ["## Notes", "", *notes, ""]
    lines += ["![success rates](success_rates.png)", "", "![errors](errors.png)", "", "![timings](timings.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
    files["markdown"] = out / "report.md"
    return files
