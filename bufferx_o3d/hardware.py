"""What the machine can do, decided in one place: the networks' precision and the thread counts.

bf16 autocast is fast only where the processor executes bf16 natively: x86 CPUs with AVX512-BF16 or AMX, CUDA
devices that report bf16 support. Elsewhere (AVX2-only x86, AVX-512 without BF16, ARM) PyTorch emulates bf16
through conversions, and the networks ran 6-9x slower than in float32 on an AVX2 AMD EPYC
(docs/results/speed-precision/), so ``precision="auto"`` picks float32 there.

Nothing here runs at import; every query is cached for the life of the process.
"""

from __future__ import annotations

import functools
import os
import platform
from dataclasses import dataclass
from typing import Callable, Literal, Optional

import torch

Precision = Literal["auto", "bf16", "fp32"]


@dataclass(frozen=True)
class CpuCapability:
    """The instruction-set features of this CPU that matter for the networks."""

    model: str
    machine: str  # platform.machine(): x86_64, AMD64, arm64, aarch64, ...
    avx2: bool = False
    avx512: bool = False
    avx512_bf16: bool = False
    amx: bool = False

    @property
    def is_x86(self) -> bool:
        return self.machine.lower() in ("x86_64", "amd64", "i386", "i686", "x86")

    @property
    def native_bf16(self) -> bool:
        """bf16 runs in hardware: AVX512-BF16 or AMX tiles (x86 only; other CPUs: see :func:`choose_precision`)."""
        return self.is_x86 and (self.avx512_bf16 or self.amx)

    @property
    def label(self) -> str:
        """The widest relevant feature, as speed tables state it: AMX, AVX-512 BF16, AVX-512, AVX2, or the arch."""
        if not self.is_x86:
            return self.machine or "unknown"
        if self.amx:
            return "AMX"
        if self.avx512_bf16:
            return "AVX-512 BF16"
        if self.avx512:
            return "AVX-512"
        return "AVX2" if self.avx2 else "x86 (no AVX2)"

    def describe(self) -> str:
        """``'AMD EPYC (AVX2)'``: the model and its capability, for results and reports."""
        return f"{self.model} ({self.label})"


def _cpuinfo_flags() -> tuple[str, set[str]]:
    """Model name and feature flags from /proc/cpuinfo (Linux); empty where it does not exist."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            text = f.read(1 << 20)
    except OSError:
        return "", set()
    model, flags = "", set()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key in ("model name", "hardware", "cpu model") and not model:
            model = value.strip()
        elif key in ("flags", "features") and not flags:
            flags = set(value.split())
    return model, flags


def _torch_query(name: str) -> Optional[bool]:
    """One of ``torch.cpu._is_*_supported`` (cpuinfo-based, every OS); None where this torch lacks it."""
    fn = getattr(torch.cpu, name, None)
    if fn is None:
        return None
    try:
        return bool(fn())
    except Exception:  # a torch build without the query's backend
        return None


@functools.lru_cache(maxsize=1)
def cpu_capability() -> CpuCapability:
    """This CPU's capability, asked once: torch's own queries first, /proc/cpuinfo's flags where torch has none."""
    model, flags = _cpuinfo_flags()
    model = model or platform.processor() or platform.machine() or "unknown CPU"

    def has(query: str, *cpu_flags: str) -> bool:
        answer = _torch_query(query)
        return answer if answer is not None else any(f in flags for f in cpu_flags)

    return CpuCapability(
        model=" ".join(model.split()),
        machine=platform.machine(),
        avx2=has("_is_avx2_supported", "avx2"),
        avx512=has("_is_avx512_supported", "avx512f"),
        avx512_bf16=has("_is_avx512_bf16_supported", "avx512_bf16"),
        amx=has("_is_amx_tile_supported", "amx_bf16", "amx_tile"),
    )


def cuda_native_bf16() -> bool:
    """Whether the current CUDA device executes bf16 natively (compute capability 8.0, Ampere, and newer).

    ``torch.cuda.is_bf16_supported()`` also answers True where a bf16 tensor can merely be made, as on a V100 or
    T4 that emulate it, unless asked with ``including_emulation=False``; on a torch without that keyword the
    compute capability answers."""
    try:
        return bool(torch.cuda.is_bf16_supported(including_emulation=False))
    except TypeError:  # a torch from before the keyword
        return bool(torch.version.hip) or torch.cuda.get_device_capability() >= (8, 0)


def choose_precision(
    requested: Precision,
    device: torch.device,
    capability: Optional[CpuCapability] = None,
    cuda_bf16: Optional[Callable[[], bool]] = None,
) -> Literal["bf16", "fp32"]:
    """The precision the networks run in: ``requested`` unless it is ``'auto'``, which picks

    - on CUDA: bf16 when the device executes it natively (Ampere and newer, :func:`cuda_native_bf16`), else fp32
      (a V100 or T4 emulates it);
    - on an x86 CPU: bf16 with AVX512-BF16 or AMX, fp32 otherwise (AVX2 and plain AVX-512 emulate bf16);
    - on any other CPU (ARM, ...): fp32. Some ARM cores have bf16 dot products, but PyTorch's CPU autocast
      does not reliably use them for these convolutions, so fp32 is the safe choice.

    ``capability`` and ``cuda_bf16`` replace the machine's own answers (tests).
    """
    if requested not in ("auto", "bf16", "fp32"):
        raise ValueError(f"unknown precision {requested!r}; choose auto, bf16 or fp32")
    if requested != "auto":
        return requested
    if device.type == "cuda":
        supported = cuda_bf16 if cuda_bf16 is not None else cuda_native_bf16
        return "bf16" if supported() else "fp32"
    if device.type == "cpu":
        cap = capability if capability is not None else cpu_capability()
        return "bf16" if cap.native_bf16 else "fp32"
    return "fp32"


def apply_threads(threads: Optional[int]) -> int:
    """Set torch's and Open3D's thread counts for this process (``None`` or 0: leave them as they are, all cores
    by default); returns the count torch now uses. Processes that run side by side should each take
    ``cores / processes`` threads: two processes with two threads each on two cores ran about 10x slower than one."""
    if threads:
        if threads < 0:
            raise ValueError(f"threads must be positive or 0 (all cores), got {threads}")
        import open3d as o3d

        torch.set_num_threads(int(threads))
        o3d.utility.set_max_threads(int(threads))
    return torch.get_num_threads()


def machine_summary(device: torch.device, precision: str) -> dict:
    """What a timing was measured on: device, CPU model and capability, threads, precision (for reports)."""
    cap = cpu_capability()
    summary = {
        "cpu": cap.model,
        "capability": cap.label,
        "threads": torch.get_num_threads(),
        "cores": os.cpu_count() or 1,
        "precision": precision,
        "device": str(device),
    }
    if device.type == "cuda":
        summary["gpu"] = torch.cuda.get_device_name(device)
    return summary
