"""A few real training steps on a tiny cached set: the loss moves, checkpoints resume, weights load."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.seeds import parse_seed_range
from bufferx_o3d.train.data import read_shard
from bufferx_o3d.train.trainer import Trainer, TrainSettings
from bufferx_o3d.weights import checkpoint_meta, load_network


def _settings(**kw) -> TrainSettings:
    base = dict(
        desc_steps=2, pose_steps=2, batch_size=24, validation_pairs=24, checkpoint_minutes=100, validate_minutes=100
    )
    return TrainSettings(**{**base, **kw})


def _fixed_loss(trainer: Trainer, batch) -> float:
    trainer.net.train()
    with torch.no_grad():
        return trainer._desc_losses(batch)[0].item()


def test_steps_lower_the_loss_on_a_batch_and_resume_exactly(tiny_cache, tmp_path):
    cfg = BufferXConfig()
    t = Trainer(cfg, _settings(), tiny_cache / "train", tmp_path / "run", tiny_cache / "val", resume=False)
    batch = t.val
    before = _fixed_loss(t, batch)
    for _ in range(3):
        stats = t.train_step()
    assert np.isfinite(stats["loss"]) and t.step == 3
    assert _fixed_loss(t, batch) < before
    t.save_state()
    with open(tmp_path / "run" / "log.jsonl", "a") as f:  # steps logged after the save, and a torn line
        f.write('{"stage": "desc", "step": 3}\n{"stage": "desc", "step": 4}\n{"stage": "de')
    again = Trainer(cfg, _settings(), tiny_cache / "train", tmp_path / "run", tiny_cache / "val", resume=True)
    steps = [json.loads(line)["step"] for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert steps == [3]  # the resumed run logs step 4 again, once
    assert again.step == 3 and again.stage == 0
    for a, b in zip(t.net.state_dict().values(), again.net.state_dict().values()):
        assert torch.equal(a, b)
    assert t.train_step()["loss"] == pytest.approx(again.train_step()["loss"], rel=1e-5)  # same rng streams


def test_a_short_run_finishes_both_stages_and_writes_loadable_weights(tiny_cache, tmp_path):
    cfg = BufferXConfig()
    out = tmp_path / "run"
    final = Trainer(cfg, _settings(), tiny_cache / "train", out, tiny_cache / "val", meta={"preset": "test"}).run(
        show_progress=False
    )
    log = (out / "log.jsonl").read_text().splitlines()
    assert any('"stage": "pose"' in line for line in log) and any('"stage": "desc"' in line for line in log)
    meta = checkpoint_meta(final)
    assert meta["preset"] == "test" and meta["steps"] >= 2 and "val_pose_yaw_acc" in meta["validation"]
    net = load_network(cfg, final)
    assert not net.training
    # The frozen descriptor of stage Pose is the one stage Desc left.
    state = torch.load(out / "last.pt", weights_only=False)
    assert state["stage"] == 2


def test_the_budget_is_in_steps_and_an_interrupted_run_resumes_to_the_same_weights(room_pair, tmp_path):
    """Training is a function of the command, not of the machine's speed nor of where a run was stopped: a run
    stopped at step 3 and resumed ends with the weights of the run that was never stopped, data pool included
    (shards owed on a schedule in steps, polled every 2 steps here)."""
    from types import SimpleNamespace

    from bufferx_o3d.train.data import build_shards

    pair = SimpleNamespace(source=room_pair[0], target=room_pair[1], T_gt=room_pair[2])
    cfg = BufferXConfig()
    shards = [build_shards([pair], tmp_path / "train", f"s{i}", cfg, seed=i, num_keypoints=24) for i in range(3)]
    build_shards([pair], tmp_path / "val", "v", cfg, seed=9, num_keypoints=24)
    asked = []

    def source(step: int, stage: int):
        asked.append(step)
        return shards[: 1 + min(step, 6) // 2]

    settings = _settings(desc_steps=6, pose_steps=2, shard_poll_steps=2, batch_size=16, validation_pairs=16)

    def trainer(out, resume=True):
        return Trainer(cfg, settings, tmp_path / "train", out, tmp_path / "val", resume=resume, shard_source=source)

    whole = trainer(tmp_path / "whole")
    whole.run(show_progress=False)
    assert whole.step == 8 and whole.stage_steps == [6, 2] and len(whole.data) == 3 * len(read_shard(shards[0]))

    class Stop(Exception):
        pass

    def stop_at_3(t: Trainer) -> None:
        if t.step == 3:
            t.save_state()
            raise Stop

    with pytest.raises(Stop):
        trainer(tmp_path / "cut").run(show_progress=False, between_steps=stop_at_3)
    asked.clear()
    resumed = trainer(tmp_path / "cut")
    assert asked == [2]  # the pool of the last poll before step 3
    resumed.run(show_progress=False)
    assert resumed.stage_steps == [6, 2]
    for a, b in zip(whole.net.state_dict().values(), resumed.net.state_dict().values()):
        assert torch.equal(a, b)


def test_settings_and_seed_ranges_are_checked():
    with pytest.raises(ValueError, match="desc_steps"):
        TrainSettings(desc_steps=0)
    with pytest.raises(ValueError, match="pose_steps"):
        TrainSettings(pose_steps=0)
    assert parse_seed_range("1000-1002", "train") == range(1000, 1003)
    with pytest.raises(ValueError, match="test seed"):
        parse_seed_range("8990-9010", "tuning")
