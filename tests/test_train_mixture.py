"""Training mixtures, the inline cache schedule, shard metadata, the generated model card and named weights."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.sim.presets import list_presets
from bufferx_o3d.train.commands import InlineCache
from bufferx_o3d.train.data import build_shards, data_version, shard_meta
from bufferx_o3d.train.mixture import MIXTURES, mixture_presets, shard_plan
from bufferx_o3d.train.model_card import read_log, render_model_card, render_run_progress, validation_curve
from bufferx_o3d.train.trainer import Trainer, TrainSettings
from bufferx_o3d.weights import (
    BUNDLED_WEIGHTS,
    NAMED_WEIGHTS,
    bundled_weights_available,
    checkpoint_meta,
    load_network,
    resolve_weights,
)

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_the_default_mixture_covers_every_sensor_family():
    presets = mixture_presets("all-sensors")
    assert set(presets) == set(list_presets())  # every simulated preset, so every sensor family and platform
    assert mixture_presets("3dmatch-like") == ("3dmatch-like",)
    with pytest.raises(ValueError, match="unknown training mixture"):
        mixture_presets("kitti")
    plan = shard_plan(["a", "b"], range(1000, 1003))
    assert plan[:3] == [("a", 1000), ("b", 1000), ("a", 1001)]  # seed by seed: a cut-short cache covers all


def test_the_inline_cache_schedule_is_in_steps_and_stops_with_stage_desc(tmp_path):
    inline = InlineCache(MIXTURES["all-sensors"], range(1000, 1010), tmp_path, BufferXConfig(), 14, 60)
    assert inline.owed(0, 0) == 14 and inline.owed(59, 0) == 14 and inline.owed(60, 0) == 15
    assert inline.owed(10**9, 0) == len(inline.plan) == 140
    capped = InlineCache(MIXTURES["all-sensors"], range(1000, 1010), tmp_path, BufferXConfig(), 14, 60, desc_steps=600)
    assert capped.owed(600, 0) == capped.owed(6000, 1) == 24  # stage Pose keeps what stage Desc ended with


def test_shards_carry_their_data_version(room_pair, tmp_path):
    pair = SimpleNamespace(source=room_pair[0], target=room_pair[1], T_gt=room_pair[2])
    path = build_shards(
        [pair],
        tmp_path,
        "x",
        BufferXConfig(),
        seed=0,
        num_keypoints=16,
        meta={"preset": "p", "data_version": data_version()},
    )
    assert shard_meta(path) == {"preset": "p", "data_version": data_version()}
    assert len(data_version()) == 12
    plain = build_shards([pair], tmp_path, "y", BufferXConfig(), seed=0, num_keypoints=16)
    assert shard_meta(plain) == {}


def test_the_model_card_is_generated_from_checkpoint_and_log(room_pair, tmp_path):
    pair = SimpleNamespace(source=room_pair[0], target=room_pair[1], T_gt=room_pair[2])
    cfg = BufferXConfig()
    build_shards(
        [pair, pair],
        tmp_path / "train",
        "3dmatch-like_seed01000",
        cfg,
        seed=0,
        num_keypoints=24,
        meta={"data_version": "abc"},
    )
    build_shards([pair], tmp_path / "val", "v", cfg, seed=1, num_keypoints=24)
    settings = TrainSettings(
        desc_steps=3, pose_steps=2, batch_size=16, validation_pairs=16, checkpoint_minutes=100, validate_minutes=0.0
    )
    calls = []
    final = Trainer(
        cfg,
        settings,
        tmp_path / "train",
        tmp_path / "run",
        tmp_path / "val",
        meta={"preset": "3dmatch-like", "train_seeds": [1000, 1000]},
    ).run(show_progress=False, between_steps=lambda t: calls.append(t.step))
    assert calls and calls[0] == 1  # the hook runs after each step
    meta = checkpoint_meta(final)
    assert meta["data_versions"] == ["abc"]
    curve = validation_curve(read_log(tmp_path / "run" / "log.jsonl"))
    assert curve
    card = render_model_card(final, tmp_path / "run" / "log.jsonl")
    assert "## Validation curve" in card and "3dmatch-like 1" in card and "`abc`" in card
    last = curve[-1]
    assert f"| {last['step']} | {last['stage']} |" in card  # the last validation is always in the table
    params = sum(p.numel() for p in load_network(cfg, final).parameters())
    assert f"{params:,} parameters" in card
    progress = render_run_progress(tmp_path / "run")
    assert "| Stage | done (step" in progress and "## Validation curve" in progress
    with pytest.raises(FileNotFoundError, match="no resume state"):
        render_run_progress(tmp_path)


@pytest.mark.skipif(not bundled_weights_available(), reason="no bundled weights")
def test_the_committed_model_card_is_the_generated_one():
    log = DOCS / "results" / "weights-v2" / "log.jsonl"  # the training log of the bundled weights' run
    assert (DOCS / "model-card.md").read_text() == render_model_card(BUNDLED_WEIGHTS, log), (
        "docs/model-card.md differs from the card generated from the bundled weights; regenerate it with "
        "'bufferx model-card --log docs/results/weights-v2/log.jsonl --out docs/model-card.md'"
    )


def test_the_committed_rebuild_matches_its_card_and_the_current_simulator():
    """docs/results/weights-v2-simfix holds `bufferx train` run on the current simulator: its card is the one
    generated from its checkpoint and log, and its data version is the one this code would build."""
    run = DOCS / "results" / "weights-v2-simfix"
    assert (run / "model-card.md").read_text() == render_model_card(run / "bufferx.pt", run / "log.jsonl")
    meta = checkpoint_meta(run / "bufferx.pt")
    assert meta["data_versions"] == [data_version()], (
        "the simulator or train/data.py changed since the rebuild in docs/results/weights-v2-simfix; "
        "rerun `bufferx train` or say in docs/training.md which commit rebuilds it"
    )
    net = load_network(BufferXConfig(), run / "bufferx.pt")
    assert sum(p.numel() for p in net.parameters()) == 101_866


@pytest.mark.skipif(not bundled_weights_available(), reason="no bundled weights")
def test_bundled_weights_are_selectable_by_name():
    assert resolve_weights("all-sensors") == BUNDLED_WEIGHTS == resolve_weights(None)
    assert resolve_weights("sim3dmatch") != BUNDLED_WEIGHTS and resolve_weights("sim3dmatch").is_file()
    assert set(NAMED_WEIGHTS) >= {"sim3dmatch", "all-sensors"}
    a, b = load_network(BufferXConfig(), "all-sensors"), load_network(BufferXConfig())
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    c = load_network(BufferXConfig(), "sim3dmatch")
    assert not all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), c.state_dict().values()))
    with pytest.raises(FileNotFoundError, match="neither a bundled name"):
        resolve_weights("nonsense")
    from bufferx_o3d.pipeline import BufferX

    assert BufferX(weights="sim3dmatch").net is not None


def test_batches_weigh_every_preset_alike_however_many_pairs_it_has():
    from bufferx_o3d.train.trainer import balanced_indices, preset_groups

    rng = np.random.default_rng(0)
    ids = np.concatenate([np.full(5000, 1), np.full(200, 2), np.full(20, 3)]) * 100_000_000 + 1000 * 1000
    counts = np.zeros(3)
    for _ in range(50):
        idx = balanced_indices(ids, 240, rng)
        assert len(idx) == 240 and len(np.unique(idx)) == 240
        counts += np.bincount(preset_groups(ids[idx]) - 1, minlength=3)
    assert counts[2] == 50 * 20  # the small preset gives all its pairs
    assert abs(counts[0] - counts[1]) < 0.1 * counts[0]  # the rest split evenly, not 25:1
    assert len(balanced_indices(ids[:10], 240, rng)) == 10


def test_a_wider_network_trains_saves_and_loads_with_the_default_config(tmp_path, room_pair):
    from bufferx_o3d.networks import BufferXNet
    from bufferx_o3d.weights import save_checkpoint, untrained_network

    narrow, wide = BufferXConfig(), BufferXConfig(patch={"network_width": 3})
    assert narrow.network_signature() == {k: v for k, v in wide.network_signature().items() if k != "network_width"}
    assert "network_width" not in narrow.network_signature()  # default-width checkpoints keep their hash
    n1 = sum(BufferXNet(narrow.patch).num_parameters().values())
    n3 = sum(BufferXNet(wide.patch).num_parameters().values())
    assert n3 > 6 * n1 and 0.6e6 < n3 < 1.0e6
    net = untrained_network(wide)
    path = save_checkpoint(net, wide, tmp_path / "wide.pt", {"preset": "x"})
    loaded = load_network(BufferXConfig(), path)  # the checkpoint says its width
    assert sum(p.numel() for p in loaded.parameters()) == n3
    from bufferx_o3d.pipeline import BufferX

    source, target, _ = room_pair
    few = BufferXConfig.preset("fast").with_overrides([("patch", "num_keypoints", 200)])  # the wide net runs in it
    assert BufferX(few, weights=path).register(source, target).transformation.shape == (4, 4)


def test_validation_reports_the_match_accuracy_of_every_preset(room_pair, tiny_cache, tmp_path):
    from bufferx_o3d.train.data import _pair_id

    pair = SimpleNamespace(source=room_pair[0], target=room_pair[1], T_gt=room_pair[2])
    cfg = BufferXConfig()
    build_shards(
        [pair, pair],
        tmp_path / "val",
        "v",
        cfg,
        seed=3,
        num_keypoints=24,
        pair_ids=[_pair_id("3dmatch-like", 5000, 0), _pair_id("kitti-like", 5000, 0)],
    )
    settings = TrainSettings(
        desc_steps=2, pose_steps=2, batch_size=16, validation_pairs=40, checkpoint_minutes=100, validate_minutes=0.0
    )
    t = Trainer(cfg, settings, tiny_cache / "train", tmp_path / "run", tmp_path / "val")
    stats = t.validate()
    assert {"val_match_acc/3dmatch-like", "val_match_acc/kitti-like"} <= set(stats)
    assert all(0.0 <= stats[k] <= 1.0 for k in stats if k.startswith("val_match_acc/"))
    final = t.run(show_progress=False)
    card = render_model_card(final, tmp_path / "run" / "log.jsonl")
    assert "Match accuracy among each preset's validation pairs" in card and "| kitti-like |" in card
    assert (
        Trainer(cfg, settings, tiny_cache / "train", tmp_path / "r2", tiny_cache / "val")
        .validate()
        .keys()
        .isdisjoint({"val_match_acc/3dmatch-like"})
    )  # shards without preset codes: no per-preset figures


def test_the_inline_cache_skips_a_scene_the_simulator_cannot_make_once(tmp_path, monkeypatch):
    from bufferx_o3d.train import mixture

    calls = []

    def fake_build(presets, seeds, folder, config, **kw):
        calls.append((tuple(presets), tuple(seeds)))
        return []  # as build_sim_cache does for a seed the simulator fails on

    monkeypatch.setattr(mixture, "build_mixture_cache", fake_build)
    inline = InlineCache(["3dmatch-like"], range(1000, 1002), tmp_path, BufferXConfig(), 1, 1, log=calls.append)
    inline.build_until(2)
    inline.build_until(2)
    assert [c for c in calls if isinstance(c, tuple)] == [(("3dmatch-like",), (1000,)), (("3dmatch-like",), (1001,))]
    assert inline.failed == {("3dmatch-like", 1000), ("3dmatch-like", 1001)}
