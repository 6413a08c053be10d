"""The checks every cloud passes on entry, and the refusal they raise (numpy only).

The lowest layer of the package: :mod:`~bufferx_o3d.io` checks what it reads and converts with these,
:mod:`~bufferx_o3d.diagnosis` builds its later refusals on :class:`Refusal`, and nothing here imports either, so
file I/O does not depend on the diagnosis or its configuration types.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_POINTS = 16
"""the fewest points a cloud may have to be registered (fewer are refused before anything runs) or to be kept as a
scan of a pipeline"""


@dataclass(frozen=True)
class Refusal:
    """The first cause that stops a registration, the message naming it, and other causes that hold too."""

    cause: str
    message: str
    also: tuple[str, ...] = ()

    def __str__(self) -> str:
        return self.message


class RefusalError(ValueError):
    """An input that cannot be registered; ``refusal.cause`` names why (see :mod:`bufferx_o3d.diagnosis`)."""

    def __init__(self, refusal: Refusal):
        super().__init__(refusal.message)
        self.refusal = refusal

    @property
    def cause(self) -> str:
        return self.refusal.cause


def refuse(cause: str, message: str) -> RefusalError:
    """The error to raise for ``cause``, with ``message`` naming it."""
    return RefusalError(Refusal(cause, message))


def check_values(points: np.ndarray, name: str, min_points: int) -> None:
    """Raise :class:`RefusalError` for NaN / inf coordinates (``non_finite``), an empty cloud and fewer than
    ``min_points`` points (``too_few_points``)."""
    if points.shape[0] == 0:
        raise refuse("too_few_points", f"{name} is empty (0 points)")
    if not np.isfinite(points).all():  # one flat pass; a per-row all(axis=1) is ~25x slower on (N, 3)
        bad = int((~np.isfinite(points).all(axis=1)).sum())
        raise refuse(
            "non_finite",
            f"{name}: {bad} of {len(points)} points have NaN or inf coordinates; remove them first "
            f"(e.g. pts[np.isfinite(pts).all(axis=1)])",
        )
    if points.shape[0] < min_points:
        raise refuse("too_few_points", f"{name} has {points.shape[0]} points; at least {min_points} are needed")
