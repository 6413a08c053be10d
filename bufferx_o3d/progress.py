"""The one rich progress bar of the command line (simulation, training, benchmark)."""

from __future__ import annotations

from typing import Optional

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


def progress_bar(enabled: bool = True, console: Optional[Console] = None, counts: bool = True) -> Progress:
    """``description | bar | done/total | elapsed | ETA``; ``counts=False`` drops ``done/total`` (for a bar whose
    total is a time budget rather than a number of items). Use it as a context manager."""
    columns = [TextColumn("[bold]{task.description}"), BarColumn()]
    if counts:
        columns.append(MofNCompleteColumn())
    columns += [TextColumn("elapsed"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn()]
    return Progress(*columns, console=console, disable=not enabled)
