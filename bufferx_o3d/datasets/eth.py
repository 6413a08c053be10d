"""ETH (Pomerleau et al.), the four sequences of BUFFER's protocol: ``<scene>/Hokuyo_<i>.ply`` + ``<scene>/gt.log``.

The ``gt.log`` follows 3DMatch's convention (the matrix of line ``i j`` takes scan ``j`` into scan ``i``).
Success: RTE < 0.3 m and RRE < 2 deg (Table A2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from bufferx_o3d.datasets.base import LogPairDataset, require_dir
from bufferx_o3d.io import PathLike
from bufferx_o3d.metrics import SuccessCriteria

SCENES = ("gazebo_summer", "gazebo_winter", "wood_autmn", "wood_summer")
"""The sequences used by BUFFER and BUFFER-X (``wood_autmn`` is spelled as in the released data)."""
CRITERIA = SuccessCriteria(rte=0.3, rre=2.0)


def load_eth(root: PathLike, scenes: Optional[Sequence[str]] = None) -> LogPairDataset:
    """ETH pairs under ``root`` (default scenes: :data:`SCENES`)."""
    root = require_dir(Path(root), "ETH root")
    scenes = SCENES if scenes is None else scenes
    for s in scenes:
        require_dir(root / s, f"ETH scene {s!r}")
    return LogPairDataset.from_scenes(
        "eth",
        CRITERIA,
        scenes,
        log_dir=lambda s: root / s,
        fragment_path=lambda s, i: root / s / f"Hokuyo_{i}.ply",
    )
