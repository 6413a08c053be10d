"""The ``bufferx`` command line.

Exit codes: 0 a pose was found, 1 registration ran but found no pose, 2 bad input or usage.
Errors go to stderr on one line.
"""

from __future__ import annotations

import importlib
import json
import math
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Optional, Union

import click
import typer
from typer.core import TyperGroup

if TYPE_CHECKING:
    import numpy as np

LAZY_COMMANDS = {
    "simulate": ("bufferx_o3d.sim.commands", "simulate"),
    "train": ("bufferx_o3d.train.commands", "train"),
    "validate": ("bufferx_o3d.train.commands", "validate"),
    "model-card": ("bufferx_o3d.train.model_card", "model_card"),
    "render": ("bufferx_o3d.sim.commands", "render"),
    "benchmark": ("bufferx_o3d.benchmark.commands", "benchmark"),
    "slam": ("bufferx_o3d.pipelines.commands", "slam"),
    "map": ("bufferx_o3d.pipelines.commands", "map_recordings"),
}
"""the commands that live beside the core (simulator, training, benchmark, pipelines): their modules are imported only
when the command runs or its help is asked for, so that ``bufferx register`` starts without them"""


class LazyGroup(TyperGroup):
    """A typer group that builds the :data:`LAZY_COMMANDS` from their modules on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(super().list_commands(ctx)) + [n for n in LAZY_COMMANDS if n not in self.commands]

    def get_command(self, ctx: click.Context, name: str) -> Optional[click.Command]:
        if name not in self.commands and name in LAZY_COMMANDS:
            module, attr = LAZY_COMMANDS[name]
            single = typer.Typer(add_completion=False)
            single.command(name)(getattr(importlib.import_module(module), attr))
            self.add_command(typer.main.get_command(single), name)
        return super().get_command(ctx, name)


app = typer.Typer(
    cls=LazyGroup, add_completion=False, no_args_is_help=True, help="BUFFER-X zero-shot point cloud registration."
)

EXIT_OK, EXIT_NO_POSE, EXIT_BAD_INPUT = 0, 1, 2
PRECISION_DEFAULT = "auto"
PRECISION_HELP = (
    "The networks' precision: auto (bf16 only where the hardware runs it natively: AVX512-BF16 / AMX CPUs, "
    "bf16 CUDA devices; fp32 elsewhere), bf16 or fp32."
)
THREADS_HELP = (
    "torch and Open3D threads (0: all cores). When several registrations run in parallel processes, give each "
    "cores / processes threads."
)


def _precision_choice(value: str) -> str:
    if value not in ("auto", "bf16", "fp32"):
        raise typer.BadParameter(f"{value!r} is not one of 'auto', 'bf16', 'fp32'")
    return value


def _fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


@contextmanager
def quiet_libraries() -> Iterator[None]:
    """Keep library noise off the terminal while a command runs, so that its own one line is all the user reads:
    Python warnings (NumPy, torch) are dropped, the ``bufferx_o3d`` logger's reader messages too (failed reads are
    the command's error already, see :func:`bufferx_o3d.io.native_output_captured`), and Open3D prints errors only."""
    import logging
    import warnings

    import open3d as o3d

    logger = logging.getLogger("bufferx_o3d")
    handler, propagate = logging.NullHandler(), logger.propagate
    with warnings.catch_warnings(), o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        warnings.simplefilter("ignore")
        logger.addHandler(handler)
        logger.propagate = False
        try:
            yield
        finally:
            logger.removeHandler(handler)
            logger.propagate = propagate


def _version_callback(value: bool) -> None:
    if value:
        from . import __version__

        typer.echo(f"bufferx-o3d {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="Print the version."
    ),
) -> None:
    """BUFFER-X: register point clouds from any sensor with no parameter to tune."""


def _finite_or_none(value: float) -> Optional[float]:
    return float(value) if math.isfinite(value) else None


def _margin(value: float) -> Optional[Union[float, str]]:
    """JSON has no infinity: 'inf' when nothing far competes, None when no pose was weighed."""
    if math.isinf(value):
        return "inf"
    return _finite_or_none(value)


def _hypothesis(h) -> Optional[dict]:
    import numpy as np

    if h is None:
        return None
    return {
        "transformation": np.asarray(h.transformation).tolist(),
        "num_inliers": int(h.num_inliers),
        "fitness": float(h.fitness),
    }


def _repetition(rep) -> Optional[dict]:
    """The repetition check (bufferx_o3d.ambiguity.Repetition): its margin, the best far shift and both fitnesses."""
    if rep is None:
        return None
    return {
        "margin": _margin(rep.margin),
        "shift": None if rep.shift is None else [float(x) for x in rep.shift],
        "winner_fitness": float(rep.winner_fitness),
        "shifted_fitness": float(rep.shifted_fitness),
        "turn_deg": float(rep.turn_deg),
        "turn_axis": None if rep.turn_axis is None else [float(x) for x in rep.turn_axis],
    }


def _report(result, transformation: np.ndarray, as_json: bool, extra: Optional[dict] = None) -> None:
    import numpy as np

    info = {
        "success": bool(result.success),
        "transformation": np.asarray(transformation).tolist(),
        "num_inliers": int(result.num_inliers),
        "num_matches": int(result.num_matches),
        "voxel_size": float(result.voxel_size),
        "radii": result.radii,
        "gravity_aligned": bool(result.gravity_aligned),
        "scales_used": list(result.scales_used),
        "refined": bool(result.refined),
        "fitness": _finite_or_none(result.fitness),
        "inlier_rmse": _finite_or_none(result.inlier_rmse),
        "timings": {k: round(v, 4) for k, v in result.timings.items()},
        "precision": result.precision,
        "hardware": result.hardware,
        "message": result.message,
        "cause": result.cause,
        "margin": _margin(result.margin),
        "runner_up": _hypothesis(result.runner_up),
        "repetition": _repetition(result.rivalry.repetition if result.rivalry is not None else None),
        **(extra or {}),
    }
    if as_json:
        typer.echo(json.dumps(info))
        return
    np.set_printoptions(precision=6, suppress=True)
    typer.echo("transformation (source -> target):")
    typer.echo(str(np.asarray(transformation)))
    typer.echo(
        f"success: {info['success']}  inliers: {info['num_inliers']}/{info['num_matches']}  "
        f"voxel: {info['voxel_size']:.4f} m  radii: " + ", ".join(f"{k} {v:.3f} m" for k, v in result.radii.items())
    )
    if result.success and info["fitness"] is not None:
        typer.echo(
            f"refined: {info['refined']}  fitness: {info['fitness']:.3f}  inlier RMSE: {info['inlier_rmse']:.4f} m"
            + (f"  ({result.message})" if result.message else "")
        )
    if result.rivalry is not None:
        typer.echo(f"runner-up: {result.rivalry.describe()}")
    if extra:
        typer.echo("  ".join(f"{k}: {v}" for k, v in extra.items()))
    typer.echo(
        "time: "
        + ", ".join(f"{k} {v:.2f}s" for k, v in result.timings.items())
        + f"  total {sum(result.timings.values()):.2f}s  ({result.precision} on {result.hardware})"
    )
    if not result.success:
        typer.echo(f"no pose found: {result.message}", err=True)


@app.command()
def register(
    source: Path = typer.Argument(..., help="Source cloud (.ply .pcd .xyz .bin .npy .txt)."),
    target: Path = typer.Argument(..., help="Target cloud."),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="Write the 4x4 pose here (text)."),
    device: str = typer.Option("auto", help="cpu, cuda or auto."),
    precision: str = typer.Option(PRECISION_DEFAULT, help=PRECISION_HELP, callback=_precision_choice),
    threads: int = typer.Option(0, min=0, help=THREADS_HELP),
    preset: str = typer.Option(
        "accurate", help="accurate (the default), paper (Table A1 exactly, no refinement), balanced or fast."
    ),
    keypoints: Optional[int] = typer.Option(None, help="FPS keypoints per scale (default: the preset's)."),
    refinement: Optional[str] = typer.Option(
        None,
        help="Local refinement after the solver: point_to_plane, generalized_icp or none (the solver's pose); "
        "default: the preset's (point_to_plane; none for paper).",
    ),
    weights: Optional[Path] = typer.Option(
        None, help="Checkpoint file or bundled name, e.g. sim3dmatch (default: the bundled weights)."
    ),
    visualize: Optional[Path] = typer.Option(None, "--visualize", help="Write a before/after PNG here."),
    seed: int = typer.Option(0, help="Random seed (results are reproducible for a seed)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of text."),
) -> None:
    """Register SOURCE onto TARGET and print the 4x4 transformation."""
    import numpy as np

    from .config import BufferXConfig
    from .io import read_point_cloud
    from .pipeline import BufferX

    with quiet_libraries():
        try:
            src = read_point_cloud(source)
            tgt = read_point_cloud(target)
            cfg = BufferXConfig.preset(preset)
            cfg.seed, cfg.precision, cfg.threads = seed, precision, threads
            if refinement is not None:
                cfg.refinement = refinement
            if keypoints is not None:
                cfg.patch.num_keypoints = keypoints
            result = BufferX(cfg, device=device, weights=weights).register(src, tgt)
        except (ValueError, FileNotFoundError, ImportError) as exc:
            _fail(str(exc).replace("\n", " "))
        _report(result, result.transformation, as_json)
        if output is not None:
            np.savetxt(output, result.transformation, fmt="%.9f")
        if visualize is not None:
            from .visualize import render_registration

            render_registration(src, tgt, result.transformation, visualize, title=f"{source.name} -> {target.name}")
    raise typer.Exit(EXIT_OK if result.success else EXIT_NO_POSE)


@app.command()
def demo(
    out: Path = typer.Option(Path("out/demo"), help="Folder for the generated pair, pose and picture."),
    preset: str = typer.Option("3dmatch-like", help="Simulator preset of the pair."),
    seed: int = typer.Option(424242, help="Scene seed (not one the bundled weights were trained on)."),
    device: str = typer.Option("auto", help="cpu, cuda or auto."),
    precision: str = typer.Option(PRECISION_DEFAULT, help=PRECISION_HELP, callback=_precision_choice),
    threads: int = typer.Option(0, min=0, help=THREADS_HELP),
) -> None:
    """Simulate a scan pair, register it with the bundled weights and compare with the ground truth."""
    import numpy as np

    from .config import BufferXConfig
    from .io import write_point_cloud
    from .pipeline import BufferX
    from .sim import generate_pairs
    from .transforms import rotation_error, translation_error
    from .visualize import render_registration

    try:
        cfg = BufferXConfig(precision=precision, threads=threads)
    except ValueError as exc:
        _fail(str(exc).replace("\n", " "))
    pair = generate_pairs(preset, 1, seed)[0]
    out.mkdir(parents=True, exist_ok=True)
    write_point_cloud(out / "source.ply", pair.source)
    write_point_cloud(out / "target.ply", pair.target)
    np.savetxt(out / "gt.txt", pair.T_gt, fmt="%.9f")
    result = BufferX(cfg, device=device).register(pair.source, pair.target)
    T = result.transformation
    rte, rre = translation_error(T, pair.T_gt), rotation_error(T, pair.T_gt)
    ok = result.success and rte < pair.criteria["rte"] and rre < pair.criteria["rre"]
    _report(result, T, False, {"RTE [m]": f"{rte:.3f}", "RRE [deg]": f"{rre:.2f}", "within criteria": ok})
    np.savetxt(out / "pose.txt", T, fmt="%.9f")
    png = render_registration(pair.source, pair.target, T, out / "before_after.png", title=f"{preset} seed {seed}")
    typer.echo(f"wrote {out / 'source.ply'}, {out / 'target.ply'}, {out / 'pose.txt'}, {png}")
    raise typer.Exit(EXIT_OK if ok else EXIT_NO_POSE)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
