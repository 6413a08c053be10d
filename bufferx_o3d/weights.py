"""Versioned checkpoints: save, load, verify, and the bundled weights.

A checkpoint is a ``torch.save`` dict with the format version, the network signature (the
config fields the architecture depends on) and its hash, the state dict, training metadata, and a
SHA-256 of the serialized state dict so that a damaged or half-written file is caught with a
message saying what is wrong and how to fix it.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any, Optional, Union

import torch

from .config import BufferXConfig
from .networks import BufferXNet

FORMAT_VERSION = 1
RETIRED_SIGNATURE_KEYS = frozenset({"points_per_cell"})
"""network-signature fields that older checkpoints store but no network setting reads any more (the bundled
weights have ``points_per_cell``): ignored when a checkpoint is matched to a config"""
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
NAMED_WEIGHTS: dict[str, str] = {
    "sim3dmatch": "bufferx_sim3dmatch.pt",  # paper protocol: trained on the 3DMatch-like preset only
    "all-sensors": "bufferx_all_sensors.pt",  # every simulated sensor family (bufferx train's default mixture)
}
"""Checkpoints bundled with the package, by name (``weights="sim3dmatch"``)."""
DEFAULT_WEIGHTS = "all-sensors"
"""The name the pipeline loads when no weights are given."""
BUNDLED_WEIGHTS = WEIGHTS_DIR / NAMED_WEIGHTS[DEFAULT_WEIGHTS]


class WeightsError(ValueError):
    """A checkpoint is missing, corrupt, or does not fit the configured network."""


def _state_digest(state: dict[str, torch.Tensor]) -> str:
    buf = io.BytesIO()
    torch.save({k: v.detach().cpu() for k, v in sorted(state.items())}, buf)
    return hashlib.sha256(buf.getvalue()).hexdigest()


def save_checkpoint(
    net: BufferXNet, config: BufferXConfig, path: Union[str, os.PathLike], meta: Optional[dict[str, Any]] = None
) -> Path:
    """Write ``net`` atomically (temp file + rename) with version, signature, checksum and ``meta``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    blob = {
        "format_version": FORMAT_VERSION,
        "network_signature": config.network_signature(),
        "network_hash": config.network_hash(),
        "state_dict": state,
        "sha256": _state_digest(state),
        "meta": dict(meta or {}),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: Union[str, os.PathLike]) -> dict[str, Any]:
    """Read and verify a checkpoint file; raise :class:`WeightsError` saying what is wrong."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"weights file not found: {path}. Train one with 'bufferx train' or omit the path to use the bundled weights."
        )
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise WeightsError(
            f"{path}: not a readable BUFFER-X checkpoint (corrupt or truncated file: {type(exc).__name__}). "
            "Re-download or re-train it."
        ) from None
    if not isinstance(blob, dict) or "state_dict" not in blob or "format_version" not in blob:
        raise WeightsError(f"{path}: not a BUFFER-X checkpoint (no format_version/state_dict)")
    if blob["format_version"] != FORMAT_VERSION:
        raise WeightsError(
            f"{path}: checkpoint format version {blob['format_version']}, this bufferx_o3d reads version "
            f"{FORMAT_VERSION}; install the bufferx_o3d release that wrote it or re-train"
        )
    if _state_digest(blob["state_dict"]) != blob.get("sha256"):
        raise WeightsError(f"{path}: checksum mismatch, the weights are damaged; re-download or re-train them")
    return blob


def resolve_weights(weights: Union[str, os.PathLike, None] = None) -> Path:
    """The checkpoint file meant by ``weights``: a bundled name (:data:`NAMED_WEIGHTS`), a path, or ``None``
    for the default. An unknown name that is no file raises ``FileNotFoundError`` listing the names."""
    if weights is None:
        return BUNDLED_WEIGHTS
    text = os.fspath(weights)
    if text in NAMED_WEIGHTS:
        path = WEIGHTS_DIR / NAMED_WEIGHTS[text]
        if not path.is_file():
            raise FileNotFoundError(
                f"bundled weights {text!r} ({path.name}) are not installed; "
                f"available: {', '.join(n for n in NAMED_WEIGHTS if (WEIGHTS_DIR / NAMED_WEIGHTS[n]).is_file())}"
            )
        return path
    path = Path(text)
    if not path.exists() and path.suffix == "" and os.sep not in text:
        raise FileNotFoundError(f"weights {text!r}: neither a bundled name ({', '.join(NAMED_WEIGHTS)}) nor a file")
    return path


def weights_digest(weights: Union[str, os.PathLike, None] = None) -> str:
    """SHA-256 of the checkpoint file meant by ``weights`` (:func:`resolve_weights`): what a cache of results keys
    on, so that weights re-trained under the same name or path are not taken for the old ones."""
    path = resolve_weights(weights)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_network(
    config: BufferXConfig, path: Union[str, os.PathLike, None] = None, device: Union[str, torch.device] = "cpu"
) -> BufferXNet:
    """Build the networks for ``config`` and load ``path``: a file, a bundled name such as ``"sim3dmatch"``
    (:data:`NAMED_WEIGHTS`), or ``None`` for the default bundled weights.

    Without a path and without bundled weights, raises :class:`WeightsError`, never returns an
    untrained network silently; use :func:`untrained_network` for that on purpose.
    """
    if path is None:
        if not bundled_weights_available():
            raise WeightsError(
                f"no bundled weights at {BUNDLED_WEIGHTS}; train them with 'bufferx train' or pass weights=PATH"
            )
    path = resolve_weights(path)
    blob = read_checkpoint(path)
    width = int(blob["network_signature"].get("network_width", 1))
    if width != config.patch.network_width:  # the width is the checkpoint's to say; the sampling settings are not
        config = config.model_copy(update={"patch": config.patch.model_copy(update={"network_width": width})})
    if not signature_matches(blob, config):
        raise WeightsError(
            f"{path}: trained for network settings {blob['network_signature']}, but the config asks for "
            f"{config.network_signature()}; use the matching patch settings or re-train"
        )
    net = BufferXNet(config.patch)
    try:
        net.load_state_dict(blob["state_dict"])
    except RuntimeError as exc:
        raise WeightsError(
            f"{path}: the weights do not fit this network version ({str(exc).splitlines()[0]})"
        ) from None
    return net.to(device).eval()


def signature_matches(blob: dict[str, Any], config: BufferXConfig) -> bool:
    """Whether a checkpoint read by :func:`read_checkpoint` was trained for ``config``'s network settings: its
    stored signature, less :data:`RETIRED_SIGNATURE_KEYS`, equals ``config.network_signature()``."""
    stored = blob.get("network_signature")
    if not isinstance(stored, dict):
        return blob.get("network_hash") == config.network_hash()
    return {k: v for k, v in stored.items() if k not in RETIRED_SIGNATURE_KEYS} == config.network_signature()


def untrained_network(config: BufferXConfig, device: Union[str, torch.device] = "cpu", seed: int = 0) -> BufferXNet:
    """A freshly initialised network (for tests of shapes and symmetries, and as training's start)."""
    gen_state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    net = BufferXNet(config.patch)
    torch.random.set_rng_state(gen_state)
    return net.to(device).eval()


def bundled_weights_available() -> bool:
    return BUNDLED_WEIGHTS.is_file()


def checkpoint_meta(path: Union[str, os.PathLike, None] = None) -> dict[str, Any]:
    """The training metadata stored with a checkpoint (default: the bundled one)."""
    return dict(read_checkpoint(resolve_weights(path))["meta"])
