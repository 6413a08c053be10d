"""Training and validation on the network's device: resume state read on the CPU, maps indexed on their device.

The CUDA cases run where torch sees a GPU and are skipped otherwise; the CPU cases run the same code paths
(the resume state is read with map_location="cpu" on every device, the match index follows the maps' device).
"""

from __future__ import annotations

import pytest
import torch

from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.train.trainer import Trainer, TrainSettings
from bufferx_o3d.train.validate import matching_metrics
from bufferx_o3d.weights import bundled_weights_available, load_network

DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA"))]


@pytest.mark.parametrize("device", DEVICES)
def test_a_run_resumes_on_its_device_with_the_same_random_streams(tiny_cache, tmp_path, device):
    settings = TrainSettings(
        desc_steps=2,
        pose_steps=2,
        batch_size=16,
        validation_pairs=16,
        checkpoint_minutes=100,
        validate_minutes=100,
        device=device,
        precision="fp32",
    )
    t = Trainer(BufferXConfig(), settings, tiny_cache / "train", tmp_path, tiny_cache / "val", resume=False)
    t.train_step()
    t.save_state()
    again = Trainer(BufferXConfig(), settings, tiny_cache / "train", tmp_path, tiny_cache / "val", resume=True)
    assert again.step == 1 and next(again.net.parameters()).device.type == device
    state = again.optimizer.state_dict()["state"]
    assert all(v.device.type == device for s in state.values() for k, v in s.items() if k != "step")
    saved = torch.load(tmp_path / "last.pt", map_location="cpu", weights_only=False)["torch_rng"]
    assert torch.equal(torch.random.get_rng_state(), saved)  # restored from the CPU copy on every device
    a, b = t.train_step()["loss"], again.train_step()["loss"]
    assert a == pytest.approx(b, rel=1e-4)


@pytest.mark.skipif(not bundled_weights_available(), reason="no bundled weights")
@pytest.mark.parametrize("device", DEVICES)
def test_matching_metrics_run_with_the_network_on_its_device(room_pair, device):
    source, target, T_gt = room_pair
    net = load_network(BufferXConfig(), device=device)  # trained: some matches are inliers, so the yaw path runs
    m = matching_metrics(net, BufferXConfig(), source, target, T_gt, num_keypoints=256)
    assert m["num_matches"] > 0 and m["inlier_ratio"] > 0
    assert 0.0 <= m["yaw_accuracy"] <= 1.0  # not NaN: the 3DCCN ran on maps indexed on their device
