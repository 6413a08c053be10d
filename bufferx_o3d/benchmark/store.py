"""Scored pairs on disk, one JSON object per line, so that a rerun can skip what is already done.

Lines are appended and flushed one by one; a line cut short by an interrupted run is ignored on reading.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Hashable, Iterable


def _clean(value: Any) -> Any:
    """JSON-safe copy: NaN/inf become None, numpy scalars and arrays become Python numbers and lists."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "tolist"):
        return _clean(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class RecordStore:
    """A JSONL file of records identified by ``key(record)``."""

    def __init__(self, path: Path, key: Callable[[dict], Hashable]):
        self.path = Path(path)
        self.key = key

    def load(self) -> list[dict]:
        if not self.path.is_file():
            return []
        records = []
        for line in self.path.read_text().splitlines():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return records

    def done(self) -> set:
        return {self.key(r) for r in self.load()}

    def append(self, records: Iterable[dict]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        cut = False
        if self.path.is_file() and self.path.stat().st_size > 0:
            with open(self.path, "rb") as fh:
                fh.seek(-1, 2)
                cut = fh.read(1) != b"\n"
        with open(self.path, "a") as fh:
            if cut:
                fh.write("\n")
            for r in records:
                fh.write(json.dumps(_clean(r)) + "\n")
            fh.flush()


def result_key(r: dict) -> tuple[str, str, str]:
    return (r["dataset"], r["pair_id"], r["method"])


def calibration_key(r: dict) -> tuple[str, str, str, float]:
    return (r["dataset"], r["pair_id"], r["method"], float(r["voxel_size"]))
