"""The common pair type and the two dataset shapes every layout reduces to.

A dataset is a light, picklable list of pair descriptions (paths, poses); clouds are read only when a pair is
loaded, so a benchmark can hand pair indices to worker processes. Two shapes cover the standard layouts:

- :class:`LogPairDataset`: fragments listed pairwise in a 3DMatch-style ``gt.log`` (3DMatch, 3DLoMatch, ETH,
  ScanNet++), optionally with ``gt.info`` information matrices.
- :class:`SequencePairDataset`: scans of sequences with per-scan poses, pairs chosen by travelled distance
  (KITTI, WOD, KAIST, TIERS, MIT, Oxford, a user's own folder).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Sequence

import numpy as np

from bufferx_o3d.datasets.pairing import select_pairs_by_distance
from bufferx_o3d.io import read_info, read_log, read_point_cloud, read_poses
from bufferx_o3d.metrics import SuccessCriteria
from bufferx_o3d.transforms import as_transform


@dataclass
class RegistrationPair:
    """One test pair: ``target ~ T_gt[:3, :3] @ source + T_gt[:3, 3]``, each cloud in its own sensor frame."""

    dataset: str
    pair_id: str
    source: np.ndarray
    target: np.ndarray
    T_gt: np.ndarray
    criteria: SuccessCriteria
    info: Optional[np.ndarray] = None
    """6x6 information matrix of the pair's correspondences (target frame), for the 3DMatch RMSE"""
    meta: dict = field(default_factory=dict)


class PairDataset(ABC):
    """A named list of registration pairs with shared success criteria."""

    name: str
    criteria: SuccessCriteria
    loads_in_worker: bool = True
    """True when loading a pair is cheap to repeat anywhere (files); False when the pairs are made once in the
    asking process (simulated pairs) and should be passed on as arrays."""

    @abstractmethod
    def __len__(self) -> int: ...

    @abstractmethod
    def pair_id(self, index: int) -> str:
        """A stable identifier of pair ``index`` (used to resume a benchmark)."""

    @abstractmethod
    def load(self, index: int) -> RegistrationPair:
        """Read pair ``index`` from disk (or make it)."""

    def prepare(self) -> None:
        """Do the one-off work before pairs can be loaded (simulated sets: make them); safe from any thread."""

    @property
    def ready(self) -> bool:
        """True when :meth:`load` returns without first making the pairs."""
        return True

    def __getitem__(self, index: int) -> RegistrationPair:
        return self.load(self._check_index(index))

    def __iter__(self) -> Iterator[RegistrationPair]:
        for i in range(len(self)):
            yield self.load(i)

    def _check_index(self, index: int) -> int:
        n = len(self)
        if not isinstance(index, (int, np.integer)) or not -n <= index < n:
            raise IndexError(f"{self.name}: pair index {index} out of range for {n} pairs")
        return int(index) % n

    def calibration_pairs(self, n: int) -> "PairDataset":
        """``n`` pairs kept apart from :meth:`test_indices` for tuning baselines (the oracle voxel sweep)."""
        if n < 0:
            raise ValueError(f"{self.name}: the number of calibration pairs must be >= 0, got {n}")
        if n >= len(self):
            raise ValueError(f"{self.name}: {len(self)} pairs leave none for testing after {n} calibration pairs")
        return Subset(self, list(range(len(self) - n, len(self))))

    def test_indices(self, n: Optional[int], calibration: int = 0) -> list[int]:
        """Up to ``n`` pair indices spread evenly over the pairs not reserved for calibration (all when None)."""
        available = len(self) - calibration
        if available <= 0:
            raise ValueError(f"{self.name}: no pairs left for testing ({len(self)} pairs, {calibration} reserved)")
        if n is None or n >= available:
            return list(range(available))
        if n <= 0:
            raise ValueError(f"{self.name}: pairs per dataset must be positive, got {n}")
        return sorted({int(round(x)) for x in np.linspace(0, available - 1, n)})


class Subset(PairDataset):
    """A view of some pairs of another dataset (same name and criteria)."""

    def __init__(self, base: PairDataset, indices: Sequence[int]):
        self.base = base
        self.indices = [base._check_index(i) for i in indices]
        self.name = base.name
        self.criteria = base.criteria
        self.loads_in_worker = base.loads_in_worker

    def __len__(self) -> int:
        return len(self.indices)

    def pair_id(self, index: int) -> str:
        return self.base.pair_id(self.indices[self._check_index(index)])

    def load(self, index: int) -> RegistrationPair:
        return self.base.load(self.indices[self._check_index(index)])

    def prepare(self) -> None:
        self.base.prepare()

    @property
    def ready(self) -> bool:
        return self.base.ready


def require_file(path: Path, what: str) -> Path:
    """``path`` if it is a file, else a ``FileNotFoundError`` saying which file of which layout is missing."""
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    return path


def require_dir(path: Path, what: str) -> Path:
    if not path.is_dir():
        raise FileNotFoundError(f"{what} not found: {path}")
    return path


@dataclass(frozen=True)
class LogEntry:
    scene: str
    source_path: Path
    target_path: Path
    T_gt: np.ndarray
    info: Optional[np.ndarray]
    key: str


class LogPairDataset(PairDataset):
    """Pairs of fragments listed in per-scene ``gt.log`` files (Redwood/3DMatch trajectory format).

    ``log_maps_target_to_source``: 3DMatch and ETH store, for a line ``i j n``, the transform taking fragment ``j``
    into fragment ``i``'s frame; with source ``i`` and target ``j`` the ground truth is its inverse. Logs written
    the other way round (the ScanNet++ benchmark files of BUFFER-X) set it False.
    """

    def __init__(
        self,
        name: str,
        criteria: SuccessCriteria,
        entries: Sequence[LogEntry],
    ):
        if not entries:
            raise ValueError(f"{name}: no pairs found")
        self.name = name
        self.criteria = criteria
        self.entries = list(entries)

    @classmethod
    def from_scenes(
        cls,
        name: str,
        criteria: SuccessCriteria,
        scenes: Sequence[str],
        log_dir: Callable[[str], Path],
        fragment_path: Callable[[str, int], Path],
        log_maps_target_to_source: bool = True,
        use_info: bool = False,
        skip_consecutive: bool = False,
    ) -> "LogPairDataset":
        """Collect the pairs of ``scenes``: ``log_dir(scene)`` holds ``gt.log`` (and ``gt.info`` if ``use_info``),
        ``fragment_path(scene, i)`` is fragment ``i``. ``skip_consecutive`` drops pairs ``j = i + 1`` as the
        official 3DMatch recall does."""
        entries = []
        for scene in scenes:
            folder = log_dir(scene)
            log = read_log(require_file(folder / "gt.log", f"{name} ground truth (scene {scene})"))
            info = (
                read_info(require_file(folder / "gt.info", f"{name} information matrices (scene {scene})"))
                if use_info
                else {}
            )
            for (i, j), T in log.items():
                if skip_consecutive and j - i <= 1:
                    continue
                if use_info and (i, j) not in info:
                    raise ValueError(f"{folder / 'gt.info'}: no information matrix for pair {i} {j} of gt.log")
                entries.append(
                    LogEntry(
                        scene=scene,
                        source_path=fragment_path(scene, i),
                        target_path=fragment_path(scene, j),
                        T_gt=np.linalg.inv(T) if log_maps_target_to_source else T,
                        info=info.get((i, j)),
                        key=f"{scene}/{i}_{j}",
                    )
                )
        return cls(name, criteria, entries)

    def __len__(self) -> int:
        return len(self.entries)

    def pair_id(self, index: int) -> str:
        return self.entries[self._check_index(index)].key

    def load(self, index: int) -> RegistrationPair:
        e = self.entries[self._check_index(index)]
        return RegistrationPair(
            dataset=self.name,
            pair_id=e.key,
            source=read_point_cloud(require_file(e.source_path, f"{self.name} fragment")),
            target=read_point_cloud(require_file(e.target_path, f"{self.name} fragment")),
            T_gt=e.T_gt.copy(),
            criteria=self.criteria,
            info=None if e.info is None else e.info.copy(),
            meta={"scene": e.scene, "source_path": str(e.source_path), "target_path": str(e.target_path)},
        )


@dataclass(frozen=True)
class Scan:
    """One scan of a sequence: its file and its pose ``T_world_sensor``."""

    path: Path
    pose: np.ndarray
    frame: int


@dataclass(frozen=True)
class SequencePair:
    sequence: str
    source: Scan
    target: Scan
    key: str


class SequencePairDataset(PairDataset):
    """Pairs of scans from posed sequences; ``T_gt = inv(T_world_target) @ T_world_source``.

    ``reader(path)`` reads one scan (default :func:`bufferx_o3d.io.read_point_cloud`). ``refine``: an optional
    ``(source, target, T_init) -> T`` applied to each ground truth at load (KITTI's ICP refinement).
    """

    def __init__(
        self,
        name: str,
        criteria: SuccessCriteria,
        pairs: Sequence[SequencePair],
        reader: Callable[[Path], np.ndarray] = read_point_cloud,
        refine: Optional[Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]] = None,
    ):
        if not pairs:
            raise ValueError(f"{name}: no pairs found (are the sequences long enough for the pair distance?)")
        self.name = name
        self.criteria = criteria
        self.pairs = list(pairs)
        self.reader = reader
        self.refine = refine

    def __len__(self) -> int:
        return len(self.pairs)

    def pair_id(self, index: int) -> str:
        return self.pairs[self._check_index(index)].key

    def load(self, index: int) -> RegistrationPair:
        p = self.pairs[self._check_index(index)]
        source = self.reader(require_file(p.source.path, f"{self.name} scan"))
        target = self.reader(require_file(p.target.path, f"{self.name} scan"))
        T_gt = np.linalg.inv(p.target.pose) @ p.source.pose
        if self.refine is not None:
            T_gt = self.refine(source, target, T_gt)
        return RegistrationPair(
            dataset=self.name,
            pair_id=p.key,
            source=source,
            target=target,
            T_gt=as_transform(T_gt, f"{self.name} ground truth {p.key}"),
            criteria=self.criteria,
            meta={
                "sequence": p.sequence,
                "source_frame": p.source.frame,
                "target_frame": p.target.frame,
                "distance": float(np.linalg.norm(p.source.pose[:3, 3] - p.target.pose[:3, 3])),
                "source_path": str(p.source.path),
                "target_path": str(p.target.path),
            },
        )


def scan_frames(folder: Path, suffix: str) -> dict[int, Path]:
    """Scans named by frame number (``000123.bin``) in ``folder``: ``{frame: path}``."""
    found: dict[int, Path] = {}
    for path in folder.glob(f"*{suffix}"):
        if path.stem.isdigit():
            found[int(path.stem)] = path
    if not found:
        raise FileNotFoundError(f"no scans named <frame>{suffix} in {folder}")
    return found


def sequence_pairs(
    sequence: str,
    scans: dict[int, Path],
    poses: np.ndarray,
    min_distance: float,
    pose_of: Callable[[np.ndarray], np.ndarray] = lambda P: P,
    window: int = 100,
) -> list[SequencePair]:
    """Pairs of one sequence by the FCGF distance rule (:func:`select_pairs_by_distance`).

    ``poses[k]`` is the pose of frame ``k`` (``pose_of`` maps it to ``T_world_sensor``, e.g. KITTI's calibration);
    frames without a scan file are never paired.
    """
    if len(poses) < max(scans) + 1:
        raise ValueError(
            f"{sequence}: {len(poses)} poses but scans up to frame {max(scans)}; the poses file is too short"
        )
    sensor_poses = np.stack([pose_of(P) for P in poses])
    frames = sorted(scans)
    out = []
    for a, b in select_pairs_by_distance(sensor_poses[:, :3, 3], frames, min_distance, window):
        out.append(
            SequencePair(
                sequence=sequence,
                source=Scan(scans[a], sensor_poses[a], a),
                target=Scan(scans[b], sensor_poses[b], b),
                key=f"{sequence}/{a}_{b}",
            )
        )
    return out


def resolve_sequences(
    root: Path,
    requested: Optional[Sequence[str]],
    default: Optional[Sequence[str]],
    is_sequence: Callable[[Path], bool],
    what: str,
) -> list[str]:
    """Sequence names: ``requested`` or ``default`` (each must exist), or every sub-folder passing ``is_sequence``."""
    require_dir(root, f"{what} root")
    names = requested if requested is not None else default
    if names is None:
        found = sorted(p.name for p in root.iterdir() if p.is_dir() and is_sequence(p))
        if not found:
            raise FileNotFoundError(f"no {what} sequences found under {root}")
        return found
    for name in names:
        require_dir(root / name, f"{what} sequence {name!r}")
    return list(names)


def as_criteria(criteria: Any) -> SuccessCriteria:
    """A :class:`SuccessCriteria` from itself or a mapping such as ``{'rte': 2.0, 'rre': 5.0}``."""
    if isinstance(criteria, SuccessCriteria):
        return criteria
    if isinstance(criteria, dict):
        return SuccessCriteria.from_dict(criteria)
    raise TypeError(f"criteria: expected SuccessCriteria or a dict, got {type(criteria).__name__}")


def posed_sequence_pairs(
    what: str,
    root: Path,
    sequences: Optional[Sequence[str]],
    default_sequences: Optional[Sequence[str]],
    scans_dir: str,
    suffix: str,
    poses_file: str,
    min_distance: float,
    prefix: str = "",
) -> list[SequencePair]:
    """Pairs of the layout shared by most LiDAR sets: ``root/<seq>/<scans_dir>/<frame><suffix>`` with
    ``root/<seq>/<poses_file>`` (poses ``T_world_sensor``, one KITTI line per frame); keys ``prefix<seq>/a_b``."""
    root = Path(root)
    names = resolve_sequences(root, sequences, default_sequences, lambda p: (p / poses_file).is_file(), what)
    pairs: list[SequencePair] = []
    for seq in names:
        scans = scan_frames(require_dir(root / seq / scans_dir, f"{what} scan folder"), suffix)
        poses = read_poses(require_file(root / seq / poses_file, f"{what} poses"))
        pairs += sequence_pairs(f"{prefix}{seq}", scans, poses, min_distance)
    return pairs
