"""The hardware decisions: the networks' precision from the CPU / CUDA capability, the thread knob."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.cli import app
from bufferx_o3d.hardware import CpuCapability, apply_threads, choose_precision, cpu_capability

CPU, CUDA = torch.device("cpu"), torch.device("cuda")


def cap(**flags) -> CpuCapability:
    return CpuCapability(model="test CPU", machine=flags.pop("machine", "x86_64"), **flags)


@pytest.mark.parametrize(
    "capability, expected",
    [
        (cap(avx2=True), "fp32"),  # AMD EPYC / most laptops and CI runners: bf16 is emulated
        (cap(avx2=True, avx512=True), "fp32"),  # Skylake / Cascade Lake Xeon: AVX-512 but no BF16
        (cap(avx2=True, avx512=True, avx512_bf16=True), "bf16"),  # Cooper Lake, Zen 4
        (cap(avx2=True, avx512=True, avx512_bf16=True, amx=True), "bf16"),  # Sapphire Rapids and newer
        (cap(avx2=True, amx=True), "bf16"),
        (cap(), "fp32"),  # an x86 CPU without AVX2
        (cap(machine="aarch64"), "fp32"),  # ARM: no native path PyTorch's CPU autocast is known to use
        (cap(machine="arm64", avx512_bf16=True, amx=True), "fp32"),  # x86 flags mean nothing off x86
    ],
)
def test_auto_precision_on_a_cpu_follows_its_capability(capability, expected):
    assert choose_precision("auto", CPU, capability=capability) == expected


@pytest.mark.parametrize("supported, expected", [(True, "bf16"), (False, "fp32")])
def test_auto_precision_on_cuda_asks_whether_the_device_has_bf16(supported, expected):
    asked = []
    answer = choose_precision("auto", CUDA, capability=cap(), cuda_bf16=lambda: asked.append(1) or supported)
    assert answer == expected and asked == [1]


@pytest.mark.parametrize(
    "native, emulated, expected",
    [(True, True, "bf16"), (False, True, "fp32"), (False, False, "fp32")],
    ids=["ampere-and-newer", "v100-t4-emulated", "none"],
)
def test_auto_precision_on_cuda_asks_for_native_bf16_not_emulation(monkeypatch, native, emulated, expected):
    # torch's rule: native support, or with including_emulation (the default) a bf16 tensor that can be made
    def is_bf16_supported(including_emulation: bool = True) -> bool:
        return native or (including_emulation and emulated)

    monkeypatch.setattr(torch.cuda, "is_bf16_supported", is_bf16_supported)
    assert choose_precision("auto", CUDA, capability=cap()) == expected


@pytest.mark.parametrize("capability, expected", [((7, 5), "fp32"), ((8, 0), "bf16"), ((9, 0), "bf16")])
def test_on_a_torch_without_the_emulation_keyword_the_compute_capability_answers(monkeypatch, capability, expected):
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: True)  # the old signature, counting emulation
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: capability)
    monkeypatch.setattr(torch.version, "hip", None)
    assert choose_precision("auto", CUDA, capability=cap()) == expected


@pytest.mark.parametrize("requested", ["bf16", "fp32"])
def test_an_explicit_precision_is_kept_whatever_the_hardware(requested):
    assert choose_precision(requested, CPU, capability=cap(avx2=True)) == requested
    assert choose_precision(requested, CPU, capability=cap(amx=True, avx512_bf16=True)) == requested


def test_an_unknown_precision_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="auto, bf16 or fp32"):
        choose_precision("fp16", CPU)
    with pytest.raises(ValueError, match="precision"):
        BufferXConfig(precision="fp16")


def test_auto_on_this_machine_agrees_with_its_cpu_flags(forced_precision):
    if forced_precision != "auto":
        pytest.skip("--precision replaces the CPU capability in this run")
    text = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    if not text:
        pytest.skip("no /proc/cpuinfo to compare with")
    flags = set(re.search(r"^flags\s*:(.*)$", text, re.M).group(1).split()) if "flags" in text else set()
    if not flags:
        pytest.skip("no x86 flags in /proc/cpuinfo")
    native = bool({"avx512_bf16", "amx_bf16"} & flags)
    assert cpu_capability().avx2 == ("avx2" in flags)
    assert choose_precision("auto", CPU) == ("bf16" if native else "fp32")
    assert BufferX(BufferXConfig()).precision == ("bf16" if native else "fp32")


def test_configs_written_with_the_old_bf16_flag_still_load():
    assert BufferXConfig.model_validate({"bf16": True}).precision == "auto"  # its documented meaning
    assert BufferXConfig.model_validate({"bf16": False}).precision == "fp32"
    assert BufferXConfig.model_validate(BufferXConfig(precision="bf16").model_dump()).precision == "bf16"
    with pytest.raises(ValueError, match="bf16 must be true or false"):
        BufferXConfig.model_validate({"bf16": "yes please"})


def test_the_result_says_which_precision_and_hardware_ran(room_pair):
    src, tgt, _ = room_pair
    for precision, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        cfg = BufferXConfig.preset("fast").with_overrides(
            [("patch", "num_keypoints", 200), ("", "precision", precision)]
        )
        reg = BufferX(cfg)
        assert reg.compute_dtype == dtype
        result = reg.register(src[:3000], tgt[:3000])
        assert result.precision == precision
        assert "threads" in result.hardware and cpu_capability().label in result.hardware


def test_threads_set_torch_and_open3d_for_the_process(monkeypatch):
    import open3d as o3d

    before, before_o3d = torch.get_num_threads(), o3d.utility.get_max_threads()
    wanted = before + 1  # a count torch did not have (conftest sets each worker's share of the cores)
    asked, set_open3d = [], o3d.utility.set_max_threads
    monkeypatch.setattr(o3d.utility, "set_max_threads", lambda n: asked.append(n) or set_open3d(n))
    try:
        BufferX(BufferXConfig(threads=wanted))
        assert torch.get_num_threads() == wanted and asked == [wanted]
        if hasattr(os, "sched_getaffinity"):  # Open3D takes at most the cores the process may run on
            assert o3d.utility.get_max_threads() == min(wanted, len(os.sched_getaffinity(0)))
        assert apply_threads(0) == wanted and asked == [wanted]  # 0 leaves them as they are
    finally:
        torch.set_num_threads(before)
        set_open3d(before_o3d)
    with pytest.raises(ValueError):
        BufferXConfig(threads=-1)


def test_the_cli_reports_precision_and_takes_threads(tmp_path, room_pair):
    from bufferx_o3d.io import write_point_cloud

    src, tgt, _ = room_pair
    a, b = write_point_cloud(tmp_path / "a.ply", src[:3000]), write_point_cloud(tmp_path / "b.ply", tgt[:3000])
    before = torch.get_num_threads()
    try:
        args = ["register", str(a), str(b), "--preset", "fast", "--precision", "fp32", "--threads", "1", "--json"]
        run = CliRunner().invoke(app, args)
    finally:
        torch.set_num_threads(before)
    assert run.exit_code in (0, 1), run.output
    info = json.loads(run.stdout.strip().splitlines()[-1])
    assert info["precision"] == "fp32" and "1 threads" in info["hardware"]
    assert np.asarray(info["transformation"]).shape == (4, 4)
    bad = CliRunner().invoke(app, ["register", str(a), str(b), "--precision", "fp16"])
    assert bad.exit_code == 2 and "'fp16' is not one of 'auto', 'bf16', 'fp32'" in bad.stderr
