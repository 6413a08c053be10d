"""Peak resident memory of a block of code, without psutil.

On Linux the kernel's high-water mark (``VmHWM`` in ``/proc/self/status``) can be reset by writing ``5`` to
``/proc/self/clear_refs``, which gives a true per-block peak in a long-lived worker. Elsewhere the process
lifetime peak of ``resource.getrusage`` is the best available, and :attr:`PeakMemory.exact` says so.
"""

from __future__ import annotations

import resource
import sys
from pathlib import Path
from types import TracebackType
from typing import Optional

_STATUS = Path("/proc/self/status")
_CLEAR_REFS = Path("/proc/self/clear_refs")


def _status_mb(key: str) -> Optional[float]:
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def reset_peak() -> bool:
    """Reset the kernel's peak-RSS mark of this process; False where that is not possible."""
    try:
        _CLEAR_REFS.write_text("5")
        return True
    except OSError:
        return False


def peak_rss_mb() -> float:
    """Peak resident set size of this process in MiB (since the last :func:`reset_peak` where supported)."""
    hwm = _status_mb("VmHWM")
    if hwm is not None:
        return hwm
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def current_rss_mb() -> float:
    """Resident set size now, in MiB (the peak where the current value is not readable)."""
    rss = _status_mb("VmRSS")
    return rss if rss is not None else peak_rss_mb()


class PeakMemory:
    """``with PeakMemory() as m: ...`` then ``m.peak_mb`` (whole process) and ``m.delta_mb`` (above the start)."""

    def __enter__(self) -> "PeakMemory":
        self.exact = reset_peak()
        self.start_mb = current_rss_mb()
        self.peak_mb = self.delta_mb = 0.0
        return self

    def __exit__(
        self,
        exc_type: Optional[type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        self.peak_mb = peak_rss_mb()
        self.delta_mb = max(self.peak_mb - self.start_mb, 0.0)
