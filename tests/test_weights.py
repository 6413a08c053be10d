import pytest
import torch

from bufferx_o3d.config import BufferXConfig, PatchConfig
from bufferx_o3d.weights import WeightsError, load_network, read_checkpoint, save_checkpoint, untrained_network


def test_checkpoint_round_trip_keeps_outputs(tmp_path):
    cfg = BufferXConfig()
    net = untrained_network(cfg, seed=1)
    path = save_checkpoint(net, cfg, tmp_path / "w.pt", {"steps": 3})
    loaded = load_network(cfg, path)
    x = torch.rand(4, 512, 3) - 0.5
    with torch.no_grad():
        assert torch.allclose(net.descriptor(x)[0], loaded.descriptor(x)[0])
    assert read_checkpoint(path)["meta"]["steps"] == 3


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="weights file not found"):
        load_network(BufferXConfig(), tmp_path / "nope.pt")


def test_truncated_file_is_reported_as_corrupt(tmp_path):
    cfg = BufferXConfig()
    path = save_checkpoint(untrained_network(cfg), cfg, tmp_path / "w.pt")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(WeightsError, match="corrupt or truncated"):
        load_network(cfg, path)


def test_tampered_weights_fail_the_checksum(tmp_path):
    cfg = BufferXConfig()
    path = save_checkpoint(untrained_network(cfg), cfg, tmp_path / "w.pt")
    blob = torch.load(path, weights_only=True)
    key = next(iter(blob["state_dict"]))
    blob["state_dict"][key] = blob["state_dict"][key] + 1
    torch.save(blob, path)
    with pytest.raises(WeightsError, match="checksum"):
        load_network(cfg, path)


def test_mismatched_network_settings_say_which(tmp_path):
    cfg = BufferXConfig()
    path = save_checkpoint(untrained_network(cfg), cfg, tmp_path / "w.pt")
    other = BufferXConfig(patch=PatchConfig(sectors=24))
    with pytest.raises(WeightsError, match="sectors"):
        load_network(other, path)


def test_not_a_checkpoint(tmp_path):
    path = tmp_path / "w.pt"
    torch.save({"hello": 1}, path)
    with pytest.raises(WeightsError, match="not a BUFFER-X checkpoint"):
        read_checkpoint(path)


def test_checkpoints_with_retired_signature_fields_still_load(tmp_path):
    # The sim3dmatch weights store points_per_cell, a setting no network reads any more; it must not block loading,
    # while a real difference (another number of sectors) still does.
    from bufferx_o3d.weights import RETIRED_SIGNATURE_KEYS, bundled_weights_available, resolve_weights

    cfg = BufferXConfig()
    path = save_checkpoint(untrained_network(cfg), cfg, tmp_path / "old.pt")
    blob = read_checkpoint(path)
    blob["network_signature"] = {**blob["network_signature"], "points_per_cell": 10}
    torch.save(blob, path)
    load_network(cfg, path)
    with pytest.raises(WeightsError, match="sectors"):
        load_network(BufferXConfig(patch=PatchConfig(sectors=16)), path)
    if bundled_weights_available():
        assert set(read_checkpoint(resolve_weights("sim3dmatch"))["network_signature"]) & RETIRED_SIGNATURE_KEYS
        load_network(cfg, "sim3dmatch")
