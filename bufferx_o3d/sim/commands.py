"""CLI commands (registered by ``bufferx_o3d.cli`` as ``bufferx simulate`` and ``bufferx render``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from ..io import read_log, read_point_cloud
from ..progress import progress_bar
from ..transforms import transform_points
from .export import export_3dmatch, export_kitti
from .generate import generate_pairs, generate_sequence
from .presets import PRESETS, get_preset
from .render import render_clouds, render_pair

console = Console()


PRESET_COLUMNS = ("preset", "mirrors", "sensor(s)", "platform", "scale [m]", "pairs by", "criteria")


def preset_rows() -> list[tuple[str, ...]]:
    """One row of :data:`PRESET_COLUMNS` per preset."""
    rows = []
    for p in PRESETS.values():
        crit = ", ".join(f"{k} {v:g}" for k, v in p.criteria.items())
        rows.append(
            (p.name, p.mirrors, ", ".join(p.sensors), p.platform, f"{p.scale_m:g}", p.describe()["pair_rule"], crit)
        )
    return rows


def print_presets(as_json: bool = False) -> None:
    """The presets: what each mirrors, sensors, platform, scale, pair rule and criteria.

    On a terminal a table; piped (no TTY), one tab-separated line per preset under a header line, nothing cut;
    with ``as_json`` a JSON list of the presets' full descriptions (as in the manifests).
    """
    if as_json:
        typer.echo(json.dumps([p.describe() for p in PRESETS.values()], indent=1))
    elif not sys.stdout.isatty():
        for row in (PRESET_COLUMNS, *preset_rows()):
            typer.echo("\t".join(row))
    else:
        table = Table(title="simulator presets")
        for col in PRESET_COLUMNS:
            table.add_column(col)
        for row in preset_rows():
            table.add_row(*row)
        console.print(table)


def simulate(
    preset: str = typer.Option("3dmatch-like", "--preset", "-p", help="preset name (see --list)"),
    pairs: int = typer.Option(10, "--pairs", "-n", min=0, help="number of scan pairs (3DMatch layout)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="output folder"),
    seed: int = typer.Option(0, "--seed", help="same seed, byte-identical output"),
    sequence: int = typer.Option(0, "--sequence", min=0, help="also write a KITTI-layout sequence of N frames"),
    renders: int = typer.Option(0, "--renders", min=0, help="PNG renders of the first N pairs"),
    list_presets: bool = typer.Option(False, "--list", help="print the presets and exit (piped: tab-separated rows)"),
    as_json: bool = typer.Option(False, "--json", help="with --list: print the presets as JSON"),
) -> None:
    """Simulate scan pairs (and optionally a sequence) with exact ground truth for a preset."""
    if list_presets:
        print_presets(as_json)
        return
    try:
        get_preset(preset)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--preset") from None
    if out is None:
        raise typer.BadParameter("an output folder is needed", param_hint="--out")
    if pairs == 0 and sequence == 0:
        raise typer.BadParameter("nothing to do: ask for --pairs and/or --sequence", param_hint="--pairs")
    if pairs:
        with progress_bar(console=console) as bar:
            task = bar.add_task(f"{preset} pairs", total=pairs)
            made = generate_pairs(preset, pairs, seed, progress=lambda k: bar.update(task, completed=k))
        export_3dmatch(made, out / "pairs", seed)
        for k, p in enumerate(made[:renders]):
            render_pair(
                out / "renders" / f"pair_{k:03d}.png",
                p.source,
                p.target,
                p.T_gt,
                title=f"{preset} pair {k}: overlap {p.overlap:.2f}",
            )
        console.print(f"wrote {len(made)} pairs to {out / 'pairs'}")
    if sequence:
        with progress_bar(console=console) as bar:
            task = bar.add_task(f"{preset} sequence", total=sequence)
            seq = generate_sequence(preset, sequence, seed, progress=lambda k: bar.update(task, completed=k))
        export_kitti(seq, out / "sequence")
        console.print(f"wrote a {sequence}-frame sequence to {out / 'sequence'}")


def render(
    inputs: List[Path] = typer.Argument(..., help="one or two cloud files, or a 3DMatch scene folder with gt.log"),
    out: Path = typer.Option(..., "--out", "-o", help="PNG file to write"),
    pair: int = typer.Option(0, "--pair", min=0, help="with a scene folder: which gt.log entry to show"),
    transform: Optional[Path] = typer.Option(None, "--transform", help="4x4 text matrix applied to the first cloud"),
    title: str = typer.Option("", "--title"),
    max_points: int = typer.Option(60_000, "--max-points", min=100),
) -> None:
    """Render a scan, or a pair aligned by its ground truth, to PNG (top view and perspective)."""
    if len(inputs) == 1 and inputs[0].is_dir():
        folder = inputs[0]
        entries = list(read_log(folder / "gt.log").items())
        if pair >= len(entries):
            raise typer.BadParameter(f"{folder}/gt.log has {len(entries)} pairs", param_hint="--pair")
        (i, j), T = entries[pair]
        src = read_point_cloud(folder / f"cloud_bin_{j}.ply")
        tgt = read_point_cloud(folder / f"cloud_bin_{i}.ply")
        render_pair(out, src, tgt, T, title=title or f"{folder.name}: cloud {j} -> cloud {i}", max_points=max_points)
    elif len(inputs) in (1, 2):
        clouds = [read_point_cloud(p) for p in inputs]
        T = np.eye(4)
        if transform is not None:
            if not transform.exists():
                raise FileNotFoundError(f"transform file not found: {transform}")
            T = np.loadtxt(transform)
            if T.shape != (4, 4):
                raise typer.BadParameter(f"{transform} holds shape {T.shape}, not 4x4", param_hint="--transform")
        if len(clouds) == 1:
            render_clouds(out, [transform_points(T, clouds[0])], title=title, max_points=max_points)
        else:
            render_pair(out, clouds[0], clouds[1], T, title=title, max_points=max_points)
    else:
        raise typer.BadParameter("give one or two clouds, or one scene folder", param_hint="INPUTS")
    console.print(f"wrote {out}")
