"""Step-budgeted, resumable two-stage training loop (stage "Desc", then stage "Pose").

The budget is a number of optimizer steps per stage, and the learning rate halves at fixed fractions of each
stage's steps, so the training a command gives does not depend on the machine's speed or load, nor on where a
run was interrupted. With a shard source (the inline cache of ``bufferx train``) the patch pairs a step samples
from are a function of the step too: every ``shard_poll_steps`` steps the pool takes the shards the source owes
at that step, in the source's order. Every few minutes the full state (networks, optimizer, random generators,
steps and wall time per stage) goes to ``out/last.pt``; a restarted run picks up from there.
Losses and accuracies go to ``out/log.jsonl``; the finished networks to ``out/bufferx.pt``
(written with :func:`bufferx_o3d.weights.save_checkpoint`).

Stage Pose adds a cross-entropy on the 3DCCN scores (weight ``pose_ce_weight``) to the paper's
Huber loss: the windowed soft-argmax passes gradient only to the shifts next to its argmax, so a
prediction far from d* gets no signal from the Huber term alone.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable, Optional, Union

import numpy as np
import torch
import torch.nn.functional as F

from ..config import BufferXConfig
from ..hardware import choose_precision, cpu_capability
from ..networks import BufferXNet, soft_argmax_offset
from ..progress import progress_bar
from ..weights import save_checkpoint, untrained_network
from .data import PatchPairs, load_shards, read_shard, sample_batch, shard_meta
from .losses import contrastive_loss, equivariance_loss, offset_loss, yaw_accuracy

STAGES = ("desc", "pose")

ShardSource = Callable[[int, int], list[Path]]
"""``(step, stage) -> shard files`` the pool should hold from that step on, in pool order (built on demand)"""


@dataclass
class TrainSettings:
    """Everything the loop needs besides the network config and the data folders."""

    desc_steps: int = 1000
    pose_steps: int = 250
    shard_poll_steps: int = 50
    """the data pool takes the shards owed at every step that is a multiple of this"""
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-6
    lr_halvings: tuple[float, ...] = (0.5, 0.8)
    temperature: float = 0.1
    pos_margin: float = 0.1
    neg_margin: float = 1.4
    huber_delta: float = 1.0
    pose_ce_weight: float = 1.0
    axis_agreement: float = 0.95
    precision: str = "auto"
    """'auto' (bf16 autocast only where the hardware runs it natively: bufferx_o3d.hardware.choose_precision),
    'bf16' or 'fp32'; the trainer stores the resolved one, so checkpoints and model cards say what ran"""
    threads: int = 1
    checkpoint_minutes: float = 3.0
    validate_minutes: float = 5.0
    validation_pairs: int = 512
    balance_presets: bool = True
    seed: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        for name in ("desc_steps", "pose_steps", "shard_poll_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.batch_size < 2:
            raise ValueError(f"batch_size must be at least 2, got {self.batch_size}")
        self.lr_halvings = tuple(self.lr_halvings)


def hardware_description(device: str) -> str:
    """CPU model, capability and core count (and the GPU when training on CUDA), for the model card."""
    text = f"{cpu_capability().describe()}, {os.cpu_count()} cores"
    if device.startswith("cuda") and torch.cuda.is_available():
        text += f", {torch.cuda.get_device_name(0)}"
    return text


def preset_groups(pair_id: np.ndarray) -> np.ndarray:
    """The preset code of each patch pair (pair ids of mixture shards carry it; older shards give 0)."""
    return np.asarray(pair_id, dtype=np.int64) // 100_000_000


def balanced_indices(pair_id: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """``size`` distinct patch-pair indices with every preset equally likely, however many pairs it has.

    Outdoor LiDAR shards hold far fewer matched patch pairs than indoor RGB-D shards (sparse scans leave
    fewer keypoints with a partner within 1.5 voxels), so uniform sampling would train mostly indoors.
    Each draw picks a preset uniformly, then pairs without replacement within it (a preset with fewer
    pairs than its share gives all of them and the rest is spread over the others).
    """
    groups = preset_groups(pair_id)
    codes, inverse = np.unique(groups, return_inverse=True)
    members = [np.flatnonzero(inverse == g) for g in range(len(codes))]
    size = min(size, len(pair_id))
    take = np.zeros(len(codes), dtype=np.int64)
    left = size
    open_ = [g for g in range(len(codes))]
    while left > 0 and open_:
        share = rng.multinomial(left, np.full(len(open_), 1.0 / len(open_)))
        for g, k in zip(list(open_), share):
            extra = min(k, len(members[g]) - take[g])
            take[g] += extra
            left -= extra
        open_ = [g for g in open_ if take[g] < len(members[g])]
    picked = [rng.choice(members[g], size=take[g], replace=False) for g in range(len(codes)) if take[g]]
    return np.sort(np.concatenate(picked))


class Trainer:
    """Two-stage BUFFER-X training on cached patch pairs (see :mod:`bufferx_o3d.train.data`)."""

    def __init__(
        self,
        config: BufferXConfig,
        settings: TrainSettings,
        train_dir: Union[str, os.PathLike],
        out_dir: Union[str, os.PathLike],
        val_dir: Union[str, os.PathLike, None] = None,
        resume: bool = True,
        meta: Optional[dict[str, Any]] = None,
        shard_source: Optional[ShardSource] = None,
    ) -> None:
        settings = replace(settings, precision=choose_precision(settings.precision, torch.device(settings.device)))
        self.config, self.settings = config, settings
        self.train_dir, self.out_dir = Path(train_dir), Path(out_dir)
        self.val_dir = Path(val_dir) if val_dir is not None else None
        self.meta = dict(meta or {})
        self.device = torch.device(settings.device)
        self.sectors = config.patch.sectors
        self.net: BufferXNet = untrained_network(config, self.device, seed=settings.seed).train()
        self.rng = np.random.default_rng(settings.seed)
        self.stage, self.step, self.elapsed = 0, 0, [0.0, 0.0]
        self.stage_steps = [0, 0]
        self.shard_source = shard_source
        self.last_validation: dict[str, float] = {}
        self.optimizer = self._make_optimizer()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.state_path = self.out_dir / "last.pt"
        self.log_path = self.out_dir / "log.jsonl"
        if resume and self.state_path.exists():
            self._load_state()
        self._shards: list[Path] = []
        # The pool as an uninterrupted run had it at this step: the shards of its last poll.
        self.data = self._load_new_shards(None, self.step - self.step % settings.shard_poll_steps)
        self.val = self._validation_set()

    # ----------------------------------------------------------------- state
    def _make_optimizer(self) -> torch.optim.Optimizer:
        if self.stage == 0:
            params = self.net.descriptor.parameters()
        else:
            self.net.descriptor.requires_grad_(False)
            params = self.net.pose.parameters()
        return torch.optim.Adam(params, lr=self.settings.lr, weight_decay=self.settings.weight_decay)

    def _budget(self, stage: int) -> int:
        """Optimizer steps of stage ``stage``."""
        return int(self.settings.desc_steps if stage == 0 else self.settings.pose_steps)

    def _lr(self) -> float:
        frac = self.stage_steps[self.stage] / self._budget(self.stage)
        return self.settings.lr * 0.5 ** sum(frac >= h for h in self.settings.lr_halvings)

    def save_state(self) -> Path:
        blob = {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "stage": self.stage,
            "step": self.step,
            "elapsed": list(self.elapsed),
            "stage_steps": list(self.stage_steps),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.random.get_rng_state(),
            "settings": asdict(self.settings),
            "last_validation": self.last_validation,
        }
        tmp = self.state_path.with_suffix(".pt.tmp")
        torch.save(blob, tmp)
        os.replace(tmp, self.state_path)
        return self.state_path

    def _load_state(self) -> None:
        # Read on the CPU: torch.random.set_rng_state takes a CPU ByteTensor, and load_state_dict moves the
        # network's and the optimizer's tensors to the parameters' device (CUDA runs resume like CPU runs).
        blob = torch.load(self.state_path, map_location="cpu", weights_only=False)
        self.net.load_state_dict(blob["net"])
        self.stage, self.step, self.elapsed = blob["stage"], blob["step"], list(blob["elapsed"])
        # States saved before step budgets hold no per-stage steps; stage Desc ran from step 0.
        default = [self.step, 0] if self.stage == 0 else [self._budget(0), max(self.step - self._budget(0), 0)]
        self.stage_steps = [int(n) for n in blob.get("stage_steps", default)]
        self.optimizer = self._make_optimizer()
        self.optimizer.load_state_dict(blob["optimizer"])
        self.rng.bit_generator.state = blob["rng"]
        torch.random.set_rng_state(blob["torch_rng"].cpu())
        self.last_validation = dict(blob.get("last_validation", {}))
        self._truncate_log()

    def _truncate_log(self) -> None:
        """Drop the log records written after the resume state was saved: the steps from there are run again,
        and the log should hold each step once."""
        if not self.log_path.exists():
            return
        keep = []
        for line in self.log_path.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:  # a line torn by a hard stop
                continue
            if record.get("step", 0) <= self.step:
                keep.append(line)
        tmp = self.log_path.with_suffix(".jsonl.tmp")
        tmp.write_text("".join(line + "\n" for line in keep))
        os.replace(tmp, self.log_path)

    def _load_new_shards(self, current: Optional[PatchPairs], step: int) -> PatchPairs:
        """``current`` plus the shards the shard source owes at ``step`` (without one: the shards written to the
        training folder since the last look, in name order) that the pool does not hold yet."""
        if self.shard_source is not None:
            files = list(self.shard_source(step, self.stage))
        else:
            if not self.train_dir.is_dir():
                raise FileNotFoundError(f"training cache folder not found: {self.train_dir}")
            files = sorted(p for p in self.train_dir.glob("*.npz") if not p.name.endswith(".tmp.npz"))
        known = set(self._shards)
        new = [p for p in files if p not in known]
        if not new:
            if current is None:
                raise FileNotFoundError(f"no patch-pair shards in {self.train_dir}")
            return current
        self._shards += new
        parts = [read_shard(p) for p in new]
        return PatchPairs.concatenate(([current] if current is not None else []) + parts)

    def _validation_set(self) -> Optional[dict[str, torch.Tensor]]:
        if self.val_dir is None:
            return None
        val = load_shards(self.val_dir)
        rng = np.random.default_rng(12345)
        if self.settings.balance_presets:
            val = val.subset(balanced_indices(val.pair_id, self.settings.validation_pairs, rng))
        return sample_batch(val, self.settings.validation_pairs, self.sectors, rng)

    def _log(self, record: dict[str, Any]) -> None:
        with open(self.log_path, "a") as f:
            f.write(json.dumps(record) + "\n")

    # ------------------------------------------------------------------ steps
    def _autocast(self):
        if self.settings.precision != "bf16":
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)

    def _maps(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        both = torch.cat([batch["source"], batch["target"]]).to(self.device)
        with self._autocast():
            desc, cmap = self.net.descriptor(both)
        B = batch["source"].shape[0]
        return desc[:B], desc[B:], cmap[:B], cmap[B:]

    def _weight(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return (batch["axis_agreement"] > self.settings.axis_agreement).float().to(self.device)

    def _desc_losses(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        s = self.settings
        dp, dq, mp, mq = self._maps(batch)
        dev = self.device
        l_desc, acc = contrastive_loss(
            dp,
            dq,
            batch["keypoints"].to(dev),
            batch["pair_id"].to(dev),
            batch["radius"].to(dev),
            s.pos_margin,
            s.neg_margin,
        )
        weight = self._weight(batch)
        l_eq, shift = equivariance_loss(mp, mq, batch["yaw"].to(dev), weight, s.temperature)
        yaw_acc = yaw_accuracy(shift, batch["yaw"].to(dev), weight, self.sectors)
        return l_desc + l_eq, {
            "loss_desc": l_desc.item(),
            "loss_eq": l_eq.item(),
            "match_acc": acc.item(),
            "corr_yaw_acc": yaw_acc.item(),
        }

    def _pose_losses(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        s = self.settings
        with torch.no_grad():
            _, _, mp, mq = self._maps(batch)
        with self._autocast():
            scores = self.net.pose(mp, mq).float()
        yaw, weight = batch["yaw"].to(self.device), self._weight(batch)
        offset = soft_argmax_offset(scores)
        l_huber = offset_loss(offset, yaw, weight, self.sectors, s.huber_delta)
        target = torch.remainder(torch.round(yaw), self.sectors).long()
        l_ce = (F.cross_entropy(scores, target, reduction="none") * weight).sum() / weight.sum().clamp_min(1.0)
        acc = yaw_accuracy(offset, yaw, weight, self.sectors)
        return l_huber + s.pose_ce_weight * l_ce, {
            "loss_huber": l_huber.item(),
            "loss_ce": l_ce.item(),
            "pose_yaw_acc": acc.item(),
        }

    def _set_modes(self) -> None:
        self.net.train()
        if self.stage == 1:
            self.net.descriptor.eval()

    def train_step(self) -> dict[str, float]:
        """One optimizer step of the current stage; returns its losses and accuracies."""
        self._set_modes()
        for group in self.optimizer.param_groups:
            group["lr"] = self._lr()
        data = self.data
        if self.settings.balance_presets:
            data = data.subset(balanced_indices(data.pair_id, self.settings.batch_size, self.rng))
        batch = sample_batch(data, self.settings.batch_size, self.sectors, self.rng)
        loss, stats = (self._desc_losses if self.stage == 0 else self._pose_losses)(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.step += 1
        self.stage_steps[self.stage] += 1
        return {"loss": loss.item(), **stats}

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Descriptor top-1 accuracy and yaw accuracies on the fixed validation patch pairs."""
        if self.val is None:
            return {}
        self.net.eval()
        out: dict[str, float] = {}
        _, stats = self._desc_losses(self.val)
        out.update({f"val_{k}": v for k, v in stats.items()})
        out.update(self._family_accuracy(self.val))
        if self.stage >= 1:
            _, stats = self._pose_losses(self.val)
            out.update({f"val_{k}": v for k, v in stats.items()})
        self.last_validation = out
        return out

    def _family_accuracy(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """Top-1 descriptor match accuracy among the validation pairs of each preset (``val_match_acc/<preset>``),
        so a mixture's curve shows every sensor family; empty when the pairs carry no preset codes."""
        from ..sim.presets import list_presets

        codes = preset_groups(batch["pair_id"].numpy())
        names = list_presets()
        if not ((codes >= 1) & (codes <= len(names))).all() or len(np.unique(codes)) < 2:
            return {}
        dp, dq, _, _ = self._maps(batch)
        dist = torch.cdist(dp.float(), dq.float())
        kp, pid, rad = (
            batch["keypoints"].to(self.device),
            batch["pair_id"].to(self.device),
            batch["radius"].to(self.device),
        )
        near = (pid[:, None] == pid[None, :]) & (torch.cdist(kp, kp) < rad[:, None])
        near.fill_diagonal_(False)
        dist = dist.masked_fill(near, float("inf"))  # the same surface is no wrong answer
        out = {}
        for code in np.unique(codes):
            rows = torch.from_numpy(np.flatnonzero(codes == code)).to(self.device)
            if len(rows) < 2:
                continue
            sub = dist.index_select(0, rows).index_select(1, rows)
            hit = sub.argmin(dim=1) == torch.arange(len(rows), device=self.device)
            out[f"val_match_acc/{names[code - 1]}"] = float(hit.float().mean())
        return out

    # ------------------------------------------------------------------- loop
    def run(
        self,
        show_progress: bool = True,
        on_stage_done: Optional[Callable[[str], None]] = None,
        between_steps: Optional[Callable[["Trainer"], None]] = None,
    ) -> Path:
        """Train until both stages have used their budget; return the final checkpoint's path.

        ``on_stage_done`` is called with the stage's name when a stage has used its budget;
        ``between_steps`` after every step.
        """
        s = self.settings
        torch.set_num_threads(s.threads)
        total = self._budget(0) + self._budget(1)  # progress in steps
        last_ckpt = last_val = time.monotonic()
        progress = progress_bar(show_progress, counts=False)
        with progress:
            task = progress.add_task(STAGES[self.stage], total=total, completed=sum(self.stage_steps))
            while self.stage < 2:
                if self.stage_steps[self.stage] >= self._budget(self.stage):
                    self._log(
                        {
                            "event": "stage_done",
                            "stage": STAGES[self.stage],
                            "step": self.step,
                            "elapsed_s": round(sum(self.elapsed), 2),
                            **self.validate(),
                        }
                    )
                    if on_stage_done is not None:
                        on_stage_done(STAGES[self.stage])
                    self.stage += 1
                    if self.stage < 2:
                        self.optimizer = self._make_optimizer()
                    self.save_state()
                    continue
                t0 = time.monotonic()
                stats = self.train_step()
                if self.step % s.shard_poll_steps == 0:
                    self.data = self._load_new_shards(self.data, self.step)
                now = time.monotonic()
                if now - last_val >= 60 * s.validate_minutes:
                    stats.update(self.validate())
                    last_val = time.monotonic()
                self.elapsed[self.stage] += time.monotonic() - t0
                self._log(
                    {
                        "stage": STAGES[self.stage],
                        "step": self.step,
                        "elapsed_s": round(sum(self.elapsed), 2),
                        "lr": self._lr(),
                        "step_s": round(now - t0, 3),
                        "num_pairs": len(self.data),
                        **stats,
                    }
                )
                info = " ".join(f"{k}={v:.3f}" for k, v in stats.items() if not k.startswith("val_"))
                progress.update(
                    task,
                    completed=min(sum(self.stage_steps), total),
                    description=f"{STAGES[self.stage]}[/bold] step {self.step} {info}",
                )
                if time.monotonic() - last_ckpt >= 60 * s.checkpoint_minutes:
                    self.save_state()
                    last_ckpt = time.monotonic()
                if between_steps is not None:
                    between_steps(self)
        return self.finish()

    def finish(self) -> Path:
        """Write the trained networks with their training metadata to ``out/bufferx.pt``."""
        meta = {
            **self.meta,
            "steps": self.step,
            "stage_steps": list(self.stage_steps),
            "minutes": round(sum(self.elapsed) / 60.0, 2),
            "settings": asdict(self.settings),
            "hardware": hardware_description(self.settings.device),
            "torch": str(torch.__version__),
            "train_patch_pairs": len(self.data),
            "train_shards": [p.name for p in self._shards],
            "data_versions": sorted({shard_meta(p).get("data_version", "unrecorded") for p in self._shards}),
            "validation": self.last_validation or self.validate(),
        }
        self.net.eval()
        return save_checkpoint(self.net, self.config, self.out_dir / "bufferx.pt", meta)
