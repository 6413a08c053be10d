"""The output folder of one ``bufferx slam`` / ``bufferx map`` run: results written under temporary names in
``OUT/.partial-<pid>`` and moved into ``OUT`` together at the end, so that a run that fails or is stopped leaves none
of its results half-written; the files an earlier run wrote and this one did not are removed then."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

CACHE = ".cache"
"""the cache folder in ``OUT`` (:mod:`.run_cache`)"""
RESULTS_LIST = "results.json"
"""in ``OUT/.cache``: the files the last finished run wrote (replaced ones from before are removed)"""


class Results:
    """The files of one run, written into ``OUT/.partial-<pid>`` and moved into ``OUT`` by :meth:`commit`."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.tmp = out / f".partial-{os.getpid()}"
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp.mkdir(parents=True)
        self.names: list[str] = []

    def path(self, name: str) -> Path:
        self.names.append(name)
        return self.tmp / name

    def commit(self) -> None:
        listing = self.out / CACHE / RESULTS_LIST
        before = json.loads(listing.read_text()) if listing.is_file() else []
        for name in before:
            if name not in self.names:
                (self.out / name).unlink(missing_ok=True)
        for name in self.names:
            os.replace(self.tmp / name, self.out / name)
        listing.parent.mkdir(parents=True, exist_ok=True)
        listing.write_text(json.dumps(self.names))
        shutil.rmtree(self.tmp, ignore_errors=True)

    def discard(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)

    def finish(self, summary: list[str], notes: list[str], timings: dict[str, float], t_start: float) -> list[str]:
        """Add the times and the file list to ``summary``, write it as ``summary.txt`` (with the warnings) and move
        every result into ``OUT``; returns the summary's lines."""
        summary = summary + [
            timing_line(timings),
            f"wall time {time.perf_counter() - t_start:.1f} s; results in {self.out}: "
            + " ".join(self.names + ["summary.txt"]),
        ]
        self.path("summary.txt").write_text("\n".join(summary + [f"warning: {n}" for n in notes]) + "\n")
        self.commit()
        return summary

    def __enter__(self) -> "Results":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        self.discard()  # after commit() nothing is left to discard; after an error, the partial results go


def timing_line(timings: dict[str, float]) -> str:
    total = sum(timings.values())
    return "time: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + f"; total {total:.1f} s"
