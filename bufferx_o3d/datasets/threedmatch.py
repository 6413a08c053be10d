"""3DMatch and 3DLoMatch: ``<scene>/cloud_bin_<i>.ply`` fragments with ``gt.log`` and ``gt.info`` per scene.

Success is Zeng et al.'s criterion, the RMSE of ground-truth correspondences below 0.2 m computed from ``gt.info``
(Table A2). 3DLoMatch (Huang et al., Predator) reuses the 3DMatch fragments with its own ``gt.log``/``gt.info``
of 10-30 % overlap pairs, so its ground truth usually lives in another folder: pass it as ``gt_root``.
Without ``gt.info`` files the pairs are scored by RTE < 0.3 m and RRE < 15 deg (the recall that BUFFER's and
BUFFER-X's test scripts also print).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from bufferx_o3d.datasets.base import LogPairDataset, require_dir
from bufferx_o3d.io import PathLike
from bufferx_o3d.metrics import SuccessCriteria

SCENES = (
    "7-scenes-redkitchen",
    "sun3d-home_at-home_at_scan1_2013_jan_1",
    "sun3d-home_md-home_md_scan9_2012_sep_30",
    "sun3d-hotel_uc-scan3",
    "sun3d-hotel_umd-maryland_hotel1",
    "sun3d-hotel_umd-maryland_hotel3",
    "sun3d-mit_76_studyroom-76-1studyroom2",
    "sun3d-mit_lab_hj-lab_hj_tea_nov_2_2012_scan1_erika",
)
"""The eight 3DMatch test scenes (1,623 pairs in 3DMatch, 1,781 in 3DLoMatch)."""

RMSE_CRITERIA = SuccessCriteria(rmse=0.2)
POSE_CRITERIA = SuccessCriteria(rte=0.3, rre=15.0)


def load_threedmatch(
    root: PathLike,
    gt_root: Optional[PathLike] = None,
    scenes: Optional[Sequence[str]] = None,
    name: str = "3dmatch",
    skip_consecutive: bool = False,
) -> LogPairDataset:
    """3DMatch-layout pairs under ``root`` (ground truth under ``gt_root``, default ``root``).

    ``scenes``: default every scene folder of ``gt_root`` with a ``gt.log``. ``skip_consecutive`` keeps only
    pairs ``j > i + 1``, as the official 3DMatch recall does; the paper's pair counts include them.
    """
    root = require_dir(Path(root), f"{name} fragments root")
    gt = require_dir(Path(gt_root), f"{name} ground-truth root") if gt_root is not None else root
    if scenes is None:
        scenes = sorted(p.name for p in gt.iterdir() if (p / "gt.log").is_file())
        if not scenes:
            raise FileNotFoundError(f"no <scene>/gt.log under {gt}")
    use_info = all((gt / s / "gt.info").is_file() for s in scenes)
    return LogPairDataset.from_scenes(
        name,
        RMSE_CRITERIA if use_info else POSE_CRITERIA,
        scenes,
        log_dir=lambda s: gt / s,
        fragment_path=lambda s, i: root / s / f"cloud_bin_{i}.ply",
        use_info=use_info,
        skip_consecutive=skip_consecutive,
    )
