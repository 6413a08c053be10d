"""ScanNet++ (Yeshwanth et al.) as prepared for BUFFER-X: iPhone fragments and virtual FARO scans.

- iPhone: ``<scene>/iphone/tsdf/cloud_bin_<i>.ply`` (50 fused depth frames each, pairs with >= 40 % overlap) and
  ``<scene>/iphone/gt.log``.
- FARO: ``<scene>/scans/trans_faro_1800x900_scanner_<i>.ply`` (per-scanner clouds ray cast from the merged map)
  and ``<scene>/scans/gt.log``.

Unlike 3DMatch, these logs store the source-to-target transform of line ``i j`` directly (as BUFFER-X's loaders
read them). Success: RTE < 0.3 m and RRE < 15 deg for both (Table A2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from bufferx_o3d.datasets.base import LogPairDataset, require_dir
from bufferx_o3d.io import PathLike
from bufferx_o3d.metrics import SuccessCriteria

CRITERIA = SuccessCriteria(rte=0.3, rre=15.0)


def _scenes(root: Path, sub: str, scenes: Optional[Sequence[str]], what: str) -> list[str]:
    if scenes is not None:
        for s in scenes:
            require_dir(root / s / sub, f"{what} scene {s!r}")
        return list(scenes)
    found = sorted(p.name for p in root.iterdir() if (p / sub / "gt.log").is_file())
    if not found:
        raise FileNotFoundError(f"no <scene>/{sub}/gt.log under {root}")
    return found


def load_scannetpp_iphone(root: PathLike, scenes: Optional[Sequence[str]] = None) -> LogPairDataset:
    """ScanNet++ iPhone fragment pairs under ``root`` (default: every scene with ``iphone/gt.log``)."""
    root = require_dir(Path(root), "ScanNet++ iPhone root")
    return LogPairDataset.from_scenes(
        "scannetpp-iphone",
        CRITERIA,
        _scenes(root, "iphone", scenes, "ScanNet++ iPhone"),
        log_dir=lambda s: root / s / "iphone",
        fragment_path=lambda s, i: root / s / "iphone" / "tsdf" / f"cloud_bin_{i}.ply",
        log_maps_target_to_source=False,
    )


def load_scannetpp_faro(root: PathLike, scenes: Optional[Sequence[str]] = None) -> LogPairDataset:
    """ScanNet++ FARO scan pairs under ``root`` (default: every scene with ``scans/gt.log``)."""
    root = require_dir(Path(root), "ScanNet++ FARO root")
    return LogPairDataset.from_scenes(
        "scannetpp-faro",
        CRITERIA,
        _scenes(root, "scans", scenes, "ScanNet++ FARO"),
        log_dir=lambda s: root / s / "scans",
        fragment_path=lambda s, i: root / s / "scans" / f"trans_faro_1800x900_scanner_{i}.ply",
        log_maps_target_to_source=False,
    )
