"""The seed plan: which simulator seeds train, which tune, which test.

Every simulated scene is drawn from a seed, so the seed decides which role a scene may play. The
ranges are disjoint and enforced where seeds come in:

* ``train`` (1000-4999): scenes the networks learn from. ``bufferx train`` and the patch-pair cache
  builder accept these and nothing else.
* ``tuning`` (0-999 and 5000-8999): validation and every design decision (presets, thresholds,
  which checkpoint ships). 5000-5999 hold the validation patch pairs of the training curve and the
  pairs of ``bufferx validate``; 0-999 are for tuning benchmark runs (``bufferx benchmark --split
  tuning``, default seed 0). Earlier benchmark runs at seeds 0 and 1 informed decisions, which is
  why those seeds are tuning seeds.
* ``test`` (9000-9999): the benchmark's reported pairs (``bufferx benchmark`` defaults to seed 9000).
  Nothing is trained or tuned on them. The benchmark's calibration pairs (the oracle voxel sweep)
  come from ``seed + 1_000_003`` and so lie outside every range, never in training.

Seeds outside all ranges (the demo's 424242, the tests' fixtures) are free for examples and tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Optional


@dataclass(frozen=True)
class SeedSplit:
    """A named set of seed intervals ``[start, stop)``."""

    name: str
    intervals: tuple[tuple[int, int], ...]
    default: int

    def __contains__(self, seed: object) -> bool:
        return isinstance(seed, int) and any(a <= seed < b for a, b in self.intervals)

    def describe(self) -> str:
        return " and ".join(f"{a}-{b - 1}" for a, b in self.intervals)


TRAIN = SeedSplit("train", ((1000, 5000),), default=1000)
TUNING = SeedSplit("tuning", ((0, 1000), (5000, 9000)), default=0)
TEST = SeedSplit("test", ((9000, 10_000),), default=9000)
SPLITS: dict[str, SeedSplit] = {s.name: s for s in (TRAIN, TUNING, TEST)}

VALIDATION_SEEDS = range(5000, 6000)
"""The tuning seeds that hold validation pairs (the training curve and ``bufferx validate``)."""


class SeedPlanError(ValueError):
    """A seed was asked to play a role the seed plan gives to another split."""


def split_of(seed: int) -> Optional[str]:
    """The name of the split ``seed`` belongs to, or ``None`` for a seed outside the plan."""
    for split in SPLITS.values():
        if seed in split:
            return split.name
    return None


def get_split(name: str) -> SeedSplit:
    if name not in SPLITS:
        raise SeedPlanError(f"unknown seed split {name!r}; choose one of: {', '.join(SPLITS)}")
    return SPLITS[name]


def check_seeds(seeds: Iterable[int], split: str, purpose: str) -> list[int]:
    """Return ``seeds`` as a list when every one lies in ``split``; otherwise raise :class:`SeedPlanError`
    naming the first seed that does not, the split it belongs to, and the range to use instead."""
    want = get_split(split)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise SeedPlanError(f"{purpose}: no seeds given")
    for s in seeds:
        if s not in want:
            other = split_of(s)
            where = f"a {other} seed" if other else "outside the seed plan"
            raise SeedPlanError(
                f"{purpose} takes {want.name} seeds ({want.describe()}), but seed {s} is {where}; "
                f"see bufferx_o3d/seeds.py for the plan"
            )
    return seeds


def parse_seed_range(text: str, split: Optional[str] = None, purpose: str = "seeds") -> range:
    """``"1000-1999"`` -> ``range(1000, 2000)``; a single number is a one-seed range. With ``split``,
    every seed of the range must belong to that split (:func:`check_seeds`)."""
    try:
        lo, _, hi = text.strip().partition("-")
        first, last = int(lo), int(hi or lo)
    except ValueError:
        raise ValueError(f"seed range must look like 1000-1999, got {text!r}") from None
    if last < first:
        raise ValueError(f"seed range {text!r} is empty")
    out = range(first, last + 1)
    if split is not None:
        # the ends and every interval boundary inside decide membership; check those, not 10^4 seeds
        edges = {first, last} | {b for iv in get_split(split).intervals for b in iv if first <= b <= last}
        edges |= {b - 1 for iv in get_split(split).intervals for b in iv if first <= b - 1 <= last}
        check_seeds(sorted(edges), split, purpose)
    return out


def benchmark_seed(seed: Optional[int], split: str = "test") -> int:
    """The dataset seed of a benchmark run: ``split``'s default when ``seed`` is None, else ``seed``
    after checking it belongs to ``split`` (reported runs: ``test``; decisions: ``tuning``)."""
    if split not in ("test", "tuning"):
        raise SeedPlanError(f"a benchmark runs on test or tuning seeds, not {split!r}")
    want = get_split(split)
    if seed is None:
        return want.default
    check_seeds([seed], split, f"a {split} benchmark")
    return int(seed)


def add_benchmark_seed_arguments(parser) -> None:
    """``--seed`` and ``--tuning`` for the argparse scripts in ``benchmarks/`` (see :func:`seed_from_args`)."""
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help=f"dataset seed (default: {TEST.default}, the first test seed; with --tuning: {TUNING.default})",
    )
    parser.add_argument(
        "--tuning",
        action="store_true",
        help=f"run on tuning seeds ({TUNING.describe()}) to take a decision; "
        f"the default is the test seeds ({TEST.describe()}) for reported figures",
    )


def seed_from_args(args) -> int:
    """The checked seed of a script that called :func:`add_benchmark_seed_arguments`; a seed outside the split
    raises :class:`SeedPlanError` naming the allowed ranges (library code does not exit the process)."""
    return benchmark_seed(args.seed, "tuning" if args.tuning else "test")
