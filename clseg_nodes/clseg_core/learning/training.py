"""Supervised Fast-SCNN training from standard clseg bags (thesis 3.4 "Training Procedure").

SGD (momentum 0.9, weight decay 4e-5 as in the Fast-SCNN paper; the thesis does not give one),
OneCycle learning rate ramping linearly from 1e-5 to lr_max (0.05) and annealing linearly back,
momentum held fixed (not cycled), cross-entropy with ignore_index 0, the thesis augmentations on
training samples, validation accuracy / mIoU on the test split after every epoch, and a checkpoint
(weights + optimizer state, see checkpoint.py) after every epoch.

Determinism: with the same seed, bags and thread count a run is repeatable, and resuming from an
epoch checkpoint gives the same weights as the uninterrupted run, because every epoch reseeds its
randomness (shuffling, augmentation, dropout) from (seed, epoch) instead of carrying RNG state.
Data loading runs in the main process (num_workers 0).
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from clseg_core.learning.augment import AugmentConfig, Augmenter
from clseg_core.io.bag_io import SPLIT_TEST, SPLIT_TRAIN, read_frames
from clseg_core.learning.checkpoint import (CheckpointError, CheckpointMeta, load_checkpoint, load_optimizer_state,
                                   model_shapes, optimizer_state_path, save_checkpoint, save_optimizer_state)
from clseg_core.learning.fast_scnn import ARCHITECTURE, build_model
from clseg_core.common.metrics import ConfusionMatrix
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.segmenter import normalize, resize_image, resize_labels

log = logging.getLogger(__name__)

DEFAULT_NUM_CLASSES = NUM_CLASSES  # NYU40 + unlabeled
IGNORE_INDEX = 0


@dataclass
class FrameSet:
    """Decoded frames of one split, resized to the training size: images N x h x w x 3 uint8 RGB,
    labels N x h x w uint8 (0 = ignore), task ids N."""

    images: np.ndarray
    labels: np.ndarray
    task_ids: np.ndarray

    def __len__(self) -> int:
        return len(self.images)


def load_splits(bags: Sequence[Path], input_size: Sequence[int], splits: Sequence[int] = (SPLIT_TRAIN, SPLIT_TEST),
                num_classes: int = DEFAULT_NUM_CLASSES) -> dict[int, FrameSet]:
    """Read the frames of `splits` from the bags into memory in one pass, resized to input_size
    (h, w): images with the inference resize (area/bilinear), labels nearest. Frames without
    labels are skipped; label ids >= num_classes become 0 (ignored)."""
    input_size = (int(input_size[0]), int(input_size[1]))
    images: dict[int, list] = {s: [] for s in splits}
    labels: dict[int, list] = {s: [] for s in splits}
    tasks: dict[int, list] = {s: [] for s in splits}
    unlabeled = out_of_range = 0
    for bag in bags:
        for bf in read_frames(Path(bag)):
            if bf.split not in images:
                continue
            if bf.frame.labels is None:
                unlabeled += 1
                continue
            lab = resize_labels(bf.frame.labels.astype(np.uint8, copy=False), input_size)
            bad = lab >= num_classes
            if bad.any():
                out_of_range += int(bad.sum())
                lab = np.where(bad, IGNORE_INDEX, lab).astype(np.uint8)
            images[bf.split].append(resize_image(bf.frame.color, input_size))
            labels[bf.split].append(lab)
            tasks[bf.split].append(bf.task_id)
    if unlabeled:
        log.warning("%d frames have no labels and are not used", unlabeled)
    if out_of_range:
        log.warning("%d label pixels had ids >= %d and are ignored", out_of_range, num_classes)
    h, w = input_size
    return {s: FrameSet(np.stack(images[s]) if images[s] else np.zeros((0, h, w, 3), np.uint8),
                        np.stack(labels[s]) if labels[s] else np.zeros((0, h, w), np.uint8),
                        np.asarray(tasks[s], np.int64)) for s in splits}


def load_frames(bags: Sequence[Path], input_size: Sequence[int], split: int,
                num_classes: int = DEFAULT_NUM_CLASSES) -> FrameSet:
    """The labelled frames of one split (see `load_splits`)."""
    return load_splits(bags, input_size, (split,), num_classes)[split]


class SegmentationDataset(Dataset):
    """(image uint8 h x w x 3, label uint8 h x w) tensors of a FrameSet, augmented when an
    Augmenter is given (normalisation happens batch-wise in the training loop)."""

    def __init__(self, frames: FrameSet, augmenter: Augmenter | None = None) -> None:
        self.frames = frames
        self.augmenter = augmenter

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        img, lab = self.frames.images[i], self.frames.labels[i]
        if self.augmenter is not None:
            img, lab = self.augmenter(img, lab)
        return torch.from_numpy(np.ascontiguousarray(img)), torch.from_numpy(np.ascontiguousarray(lab))


def segmentation_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy over labelled pixels (0 = ignored); 0, not NaN, for a batch without any."""
    valid = (labels != IGNORE_INDEX).sum().clamp(min=1)
    return F.cross_entropy(logits, labels.long(), ignore_index=IGNORE_INDEX, reduction="sum") / valid


@torch.inference_mode()
def evaluate_frames(model: nn.Module, frames: FrameSet, batch_size: int = 8) -> dict[str, Any]:
    """Accuracy / mIoU / per-class IoU of `model` on decoded frames, at their (training) size;
    predictions are the argmax over classes 1.. (class 0 is never predicted)."""
    was_training = model.training
    model.eval()
    num_classes = int(getattr(model, "num_classes", DEFAULT_NUM_CLASSES))
    cm = ConfusionMatrix(num_classes, IGNORE_INDEX)
    device = next(model.parameters()).device
    for start in range(0, len(frames), batch_size):
        x = normalize(torch.from_numpy(frames.images[start:start + batch_size]).to(device))
        pred = model(x)[:, 1:].argmax(dim=1) + 1
        cm.update(pred, frames.labels[start:start + batch_size])
    model.train(was_training)
    out = cm.summary()
    out["frames"] = len(frames)
    return out


def evaluate(model: nn.Module, bags: Sequence[Path], input_size: tuple[int, int] = (240, 320),
             split: int = SPLIT_TEST, batch_size: int = 8) -> dict[str, Any]:
    """Accuracy / mIoU of `model` on one split of the bags (labels resized nearest to input_size)."""
    num_classes = int(getattr(model, "num_classes", DEFAULT_NUM_CLASSES))
    return evaluate_frames(model, load_frames(bags, tuple(input_size), split, num_classes), batch_size)


def _epoch_seeds(seed: int, epoch: int) -> tuple[int, int, np.random.SeedSequence]:
    """Independent seeds for dropout (torch global RNG), shuffling and augmentation of one epoch."""
    ss = np.random.SeedSequence([seed, epoch])
    torch_seed, shuffle_seed = (int(v) for v in ss.generate_state(2))
    return torch_seed, shuffle_seed, ss.spawn(1)[0]


def _checkpoint_name(epoch: int) -> str:
    return f"epoch_{epoch:03d}.safetensors"


# Settings that must not change when resuming (they shape the schedule or the random streams).
_RESUME_KEYS = ("epochs", "batch_size", "lr_max", "lr_start", "pct_start", "momentum", "weight_decay",
                "input_size", "seed", "augment", "jitter", "train_frames", "steps_per_epoch", "num_classes")


def train(bags: Sequence[Path], out_dir: Path, epochs: int = 25, batch_size: int = 16, lr_max: float = 0.05,
          input_size: tuple[int, int] = (240, 320), seed: int = 0, resume: Path | None = None, threads: int = 2,
          *, lr_start: float = 1e-5, momentum: float = 0.9, weight_decay: float = 4e-5, pct_start: float = 0.3,
          augment: bool = True, progress: bool = True, keep_checkpoints: int | None = 3,
          init_checkpoint: Path | None = None, num_classes: int = DEFAULT_NUM_CLASSES,
          jitter: tuple[float, float, float, float] = (0.3, 0.3, 0.3, 0.05), device: str = "cpu") -> dict[str, Any]:
    """Train Fast-SCNN on the training frames (split 0) of `bags`, validating on their test frames.

    Writes `out_dir/epoch_NNN.safetensors` (+ `.optim.safetensors`) after every epoch, keeping the
    newest `keep_checkpoints` (None: all). `resume`: such a weights checkpoint; training continues
    after its epoch with the same settings (checked). `init_checkpoint`: start from these weights
    (fine-tuning) with a fresh optimizer. `threads`: torch intra-op threads (process-wide).
    `device`: "cpu" (the reproducible recipe) or e.g. "cuda" to go further where a GPU is at hand
    (the same code path; results differ from the CPU's in the last bits).

    Returns the final metrics: epoch, training_step, loss (mean of the last epoch), val_acc,
    val_miou (NaN without test frames), train_images_per_s, checkpoint (path) and history (one
    dict per epoch). The previous torch thread count is restored on return.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    input_size = (int(input_size[0]), int(input_size[1]))
    if epochs < 1:
        raise ValueError("epochs must be at least 1")
    if batch_size < 2:
        raise ValueError("batch_size must be at least 2: BatchNorm of the 1x1 pyramid-pooling bin needs two "
                         "samples per batch in training")
    if keep_checkpoints is not None and keep_checkpoints < 1:
        raise ValueError("keep_checkpoints must be at least 1 (or None to keep all)")
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _train(bags, out_dir, epochs, batch_size, lr_max, input_size, seed, resume, lr_start, momentum,
                      weight_decay, pct_start, augment, progress, keep_checkpoints, init_checkpoint, num_classes,
                      tuple(jitter), torch.device(device))
    finally:
        torch.set_num_threads(previous_threads)


def _train(bags, out_dir: Path, epochs, batch_size, lr_max, input_size, seed, resume, lr_start, momentum, weight_decay,
           pct_start, augment, progress, keep_checkpoints, init_checkpoint, num_classes, jitter,
           device) -> dict[str, Any]:
    frames = load_splits(bags, input_size, (SPLIT_TRAIN, SPLIT_TEST), num_classes)
    train_frames, test_frames = frames[SPLIT_TRAIN], frames[SPLIT_TEST]
    if len(train_frames) < 2:
        raise ValueError(f"the bags {[str(b) for b in bags]} hold {len(train_frames)} labelled training frames "
                         "(split 0); training needs at least 2")
    b, c, sat, hue = jitter
    augmenter = Augmenter(AugmentConfig(brightness=b, contrast=c, saturation=sat, hue=hue), seed=seed) if augment else None
    dataset = SegmentationDataset(train_frames, augmenter)
    shuffle_gen = torch.Generator()
    # A trailing batch of one sample would break BatchNorm on the 1x1 pyramid-pooling bin.
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=True, generator=shuffle_gen, num_workers=0,
                        drop_last=len(dataset) % batch_size == 1)
    steps_per_epoch = len(loader)
    config = {"epochs": epochs, "batch_size": batch_size, "lr_max": lr_max, "lr_start": lr_start,
              "pct_start": pct_start, "momentum": momentum, "weight_decay": weight_decay,
              "input_size": list(input_size), "seed": seed, "augment": augment, "jitter": list(jitter),
              "train_frames": len(train_frames), "steps_per_epoch": steps_per_epoch, "num_classes": num_classes,
              "bags": [str(b) for b in bags]}

    torch.manual_seed(seed)
    model = build_model(num_classes)
    shapes = model_shapes(model)
    if init_checkpoint is not None and resume is None:
        state, _ = load_checkpoint(init_checkpoint, ARCHITECTURE, num_classes, expected_shapes=shapes)
        model.load_state_dict(state)
    model.to(device)
    optimizer = torch.optim.SGD(model.parameters(), lr=lr_start, momentum=momentum, weight_decay=weight_decay)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=lr_max, total_steps=epochs * steps_per_epoch, pct_start=pct_start,
        anneal_strategy="linear", cycle_momentum=False, div_factor=lr_max / lr_start)

    start_epoch, step, history = 0, 0, []
    task_id = int(train_frames.task_ids.max())
    if resume is not None:
        state, meta = load_checkpoint(resume, ARCHITECTURE, num_classes, expected_shapes=shapes)
        opt_state, extra = load_optimizer_state(optimizer_state_path(resume))
        saved = extra.get("config", {})
        changed = [f"{k}: {saved.get(k)!r} -> {config[k]!r}" for k in _RESUME_KEYS if saved.get(k) != config[k]]
        if changed:
            raise CheckpointError(f"cannot resume from {resume}: the run settings differ ({'; '.join(changed)}); "
                                  "resume with the original settings or start a new run")
        if extra.get("training_step") != meta.training_step:
            raise CheckpointError(f"{resume} and its optimizer state are from different steps "
                                  f"({meta.training_step} vs {extra.get('training_step')}); use a matching pair")
        model.load_state_dict(state)
        model.to(device)
        optimizer.load_state_dict(opt_state)
        scheduler.load_state_dict(extra["scheduler"])
        start_epoch, step, history = int(extra["epoch"]), int(extra["training_step"]), list(extra["history"])
        log.info("resuming after epoch %d (step %d) from %s", start_epoch, step, resume)

    checkpoint = Path(resume) if resume is not None else None
    train_time, train_images = 0.0, 0
    for epoch in range(start_epoch, epochs):
        torch_seed, shuffle_seed, aug_seed = _epoch_seeds(seed, epoch)
        torch.manual_seed(torch_seed)
        shuffle_gen.manual_seed(shuffle_seed)
        if augmenter is not None:
            augmenter.reseed(aug_seed)
        model.train()
        loss_sum, n_images, t0 = 0.0, 0, time.perf_counter()
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{epochs}", disable=not progress, leave=False, unit="batch")
        for images, labels in bar:
            images, labels = images.to(device, non_blocking=True), labels.to(device, non_blocking=True)
            logits = model(normalize(images))
            loss = segmentation_loss(logits, labels)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            lr = optimizer.param_groups[0]["lr"]  # the rate this step used
            scheduler.step()
            step += 1
            loss_value = loss.item()
            loss_sum += loss_value * len(images)
            n_images += len(images)
            bar.set_postfix(loss=f"{loss_value:.3f}", lr=f"{lr:.2e}")
        epoch_time = time.perf_counter() - t0
        train_time += epoch_time
        train_images += n_images
        val = evaluate_frames(model, test_frames) if len(test_frames) else {"acc": math.nan, "miou": math.nan}
        record = {"epoch": epoch + 1, "step": step, "loss": loss_sum / max(n_images, 1), "val_acc": val["acc"],
                  "val_miou": val["miou"], "lr": lr,
                  "images_per_s": n_images / epoch_time if epoch_time > 0 else math.nan}
        history.append(record)
        remaining = (epochs - epoch - 1) * (time.perf_counter() - t0)   # this epoch with its validation
        log.info("epoch %d/%d: loss %.4f, val acc %.4f, val mIoU %.4f, %.2f images/s, ETA %s", epoch + 1, epochs,
                 record["loss"], record["val_acc"], record["val_miou"], record["images_per_s"],
                 time.strftime("%H:%M:%S", time.localtime(time.time() + remaining)) if remaining else "done")

        checkpoint = out_dir / _checkpoint_name(epoch + 1)
        # NaN (no test frames) as null: the header metrics are JSON for any reader
        metrics = {k: None if math.isnan(record[k]) else record[k] for k in ("loss", "val_acc", "val_miou")}
        meta = CheckpointMeta(ARCHITECTURE, num_classes, version=epoch + 1, task_id=task_id, training_step=step,
                              metrics=metrics)
        # optimizer state first: a weights file is only ever next to its matching optimizer state
        save_optimizer_state(optimizer_state_path(checkpoint), optimizer.state_dict(),
                             {"epoch": epoch + 1, "training_step": step, "scheduler": scheduler.state_dict(),
                              "config": config, "history": history})
        save_checkpoint(checkpoint, model.state_dict(), meta)
        if keep_checkpoints is not None:
            _prune(out_dir, epoch + 1 - keep_checkpoints)

    last = history[-1] if history else {}
    return {"epoch": last.get("epoch", start_epoch), "training_step": step, "loss": last.get("loss", math.nan),
            "val_acc": last.get("val_acc", math.nan), "val_miou": last.get("val_miou", math.nan),
            "train_images_per_s": train_images / train_time if train_time > 0 else math.nan,
            "checkpoint": str(checkpoint) if checkpoint is not None else None, "history": history}


def _prune(out_dir: Path, up_to_epoch: int) -> None:
    """Delete epoch checkpoints (and their optimizer state) of epochs <= up_to_epoch."""
    for epoch in range(1, up_to_epoch + 1):
        weights = out_dir / _checkpoint_name(epoch)
        for p in (weights, optimizer_state_path(weights)):
            p.unlink(missing_ok=True)
