"""Dataset names -> loaders, and the benchmark suites (``sim``: simulated mirrors, ``real``: files on disk)."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from bufferx_o3d.datasets.base import PairDataset
from bufferx_o3d.datasets.eth import load_eth
from bufferx_o3d.datasets.generic import load_generic
from bufferx_o3d.datasets.kaist import load_kaist, load_kaist_hetero
from bufferx_o3d.datasets.kitti import load_kitti
from bufferx_o3d.datasets.mit import load_mit
from bufferx_o3d.datasets.oxford import load_oxford
from bufferx_o3d.datasets.scannetpp import load_scannetpp_faro, load_scannetpp_iphone
from bufferx_o3d.datasets.sim import SimDataset
from bufferx_o3d.datasets.threedmatch import load_threedmatch
from bufferx_o3d.datasets.tiers import load_tiers, load_tiers_hetero
from bufferx_o3d.datasets.wod import load_wod
from bufferx_o3d.io import PathLike

PAPER_DATASETS = (
    "3dmatch",
    "3dlomatch",
    "scannetpp-iphone",
    "scannetpp-faro",
    "tiers",
    "kitti",
    "wod",
    "kaist",
    "mit",
    "eth",
    "oxford",
)
"""The eleven datasets of the paper's Table 1, in its column order."""
HETERO_DATASETS = ("tiers-hetero", "kaist-hetero")

LOADERS: dict[str, Callable[..., PairDataset]] = {
    "3dmatch": load_threedmatch,
    "3dlomatch": partial(load_threedmatch, name="3dlomatch"),
    "scannetpp-iphone": load_scannetpp_iphone,
    "scannetpp-faro": load_scannetpp_faro,
    "tiers": load_tiers,
    "tiers-hetero": load_tiers_hetero,
    "kitti": load_kitti,
    "wod": load_wod,
    "kaist": load_kaist,
    "kaist-hetero": load_kaist_hetero,
    "mit": load_mit,
    "eth": load_eth,
    "oxford": load_oxford,
    "generic": load_generic,
}

DISPLAY_NAMES = {
    "3dmatch": "3DMatch",
    "3dlomatch": "3DLoMatch",
    "scannetpp-iphone": "ScanNet++i",
    "scannetpp-faro": "ScanNet++F",
    "tiers": "TIERS",
    "tiers-hetero": "TIERS-hetero",
    "kitti": "KITTI",
    "wod": "WOD",
    "kaist": "KAIST",
    "kaist-hetero": "KAIST-hetero",
    "mit": "MIT",
    "eth": "ETH",
    "oxford": "Oxford",
    "generic": "generic",
    "objects": "objects",
}


def list_datasets() -> list[str]:
    """Names accepted by :func:`get_dataset`: the file layouts, then their simulated mirrors (``<name>-like``)."""
    return list(LOADERS) + [sim_preset(n) for n in (*PAPER_DATASETS, *HETERO_DATASETS, "objects")]


def sim_preset(name: str) -> str:
    """The simulator preset mirroring dataset ``name`` (``'kitti'`` -> ``'kitti-like'``)."""
    return name if name.endswith("-like") else f"{name}-like"


def display_name(name: str) -> str:
    """Table heading of a dataset: ``'3dmatch'`` -> ``'3DMatch'``, ``'kitti-like'`` -> ``'KITTI-like'``."""
    base = name[: -len("-like")] if name.endswith("-like") else name
    return DISPLAY_NAMES.get(base, base) + ("-like" if name.endswith("-like") else "")


def get_dataset(name: str, root: Optional[PathLike] = None, **kwargs: Any) -> PairDataset:
    """The dataset ``name`` (see :func:`list_datasets`).

    File layouts need ``root`` and pass ``kwargs`` to their loader (e.g. ``sequences=``); simulated mirrors
    (``'kitti-like'``) take ``n_pairs`` (default 5) and ``seed`` (default 0) instead.
    """
    if name.endswith("-like"):
        if root is not None:
            raise ValueError(f"{name} is simulated; it takes no root folder")
        return SimDataset(name, n_pairs=kwargs.pop("n_pairs", 5), seed=kwargs.pop("seed", 0), **kwargs)
    if name not in LOADERS:
        raise ValueError(f"unknown dataset {name!r}; choose from {', '.join(list_datasets())}")
    if root is None:
        raise ValueError(f"dataset {name!r} is read from files: give its root folder")
    return LOADERS[name](Path(root), **kwargs)


SUITES = ("sim", "real")


def get_suite(
    suite: str,
    names: Optional[Sequence[str]] = None,
    root: Optional[PathLike] = None,
    pairs_per_dataset: int = 5,
    seed: int = 0,
) -> list[PairDataset]:
    """The datasets of a benchmark suite, by default the paper's eleven (:data:`PAPER_DATASETS`).

    ``'sim'``: simulated mirrors, ``pairs_per_dataset`` pairs each from ``seed``, no downloads. ``'real'``: the
    file layouts, dataset ``name`` read from ``root/<name>`` (e.g. ``root/kitti/sequences/08``).
    """
    names = list(PAPER_DATASETS if names is None else names)
    if suite == "sim":
        if root is not None:
            raise ValueError("the sim suite is generated; it takes no root folder")
        return [SimDataset(sim_preset(n), pairs_per_dataset, seed) for n in names]
    if suite == "real":
        if root is None:
            raise ValueError("the real suite reads files: give the root folder holding one sub-folder per dataset")
        return [get_dataset(n, Path(root) / n) for n in names]
    raise ValueError(f"unknown suite {suite!r}; choose from {', '.join(SUITES)}")
