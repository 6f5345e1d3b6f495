"""Continual training with replay (thesis chapter 3, used on pseudo labels in chapter 5), without ROS.

`ContinualTrainer` trains one Fast-SCNN task after task:

  begin_task(t)      new task; with a teacher label type, the network is frozen as the teacher
  add(sample)        a training sample of the current task (replay_buffer.Sample)
  train(budget)      SGD on batches that mix current-task samples with replayed ones (the buffer's
                     sampling strategy decides per batch slot), one OneCycle learning-rate cycle
                     per task (1e-5 -> lr_max -> back, linear), the optimizer state (momentum)
                     kept across tasks (thesis 3.4 "Training Procedure")
  end_task()         fills the buffer with the task's samples (its filling strategy)

Budgets (one per task): epochs (passes over the current task's samples, the thesis's fixed 25),
optimizer steps, or wall-clock seconds. With seconds the learning-rate cycle follows elapsed time.
Pixels labelled 0 (unlabeled, or a pseudo label below min_confidence) are ignored. Replayed
samples with label_type soft_teacher contribute lambda * MSE(softmax(student), softmax(teacher)),
the others cross-entropy, normalised over all contributing pixels (eq. 3.5).
"""
from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from clseg_core.learning.augment import AugmentConfig, Augmenter
from clseg_core.learning.checkpoint import (CheckpointMeta, load_checkpoint, load_optimizer_state, model_shapes,
                                   optimizer_state_path, save_checkpoint, save_optimizer_state)
from clseg_core.learning.fast_scnn import ARCHITECTURE
from clseg_core.io.bag_io import SPLIT_TRAIN, read_frames
from clseg_core.learning.replay_buffer import ReplayBuffer, Sample, make_sample
from clseg_core.learning.segmenter import normalize, resize_image, resize_labels

log = logging.getLogger(__name__)
IGNORE_INDEX = 0
#: What distillation (the teacher) and merge pull a task's training towards: the weights the task began with
#: (``task_start``: each room's change is bounded, the changes add up over rooms), or the trainer's initial
#: weights (``initial``: the pre-trained network; the distance from it stays bounded however many rooms come).
ANCHORS = ("task_start", "initial")
#: Where distillation applies on the current task's images: every pixel (``all``), or only the pixels its
#: (pseudo) labels leave out (``unlabelled``: where a label is, the label alone says what the network learns).
#: Replayed images are distilled on every pixel either way.
DISTILL_PIXELS = ("all", "unlabelled")


def ground_truth_samples(bag: Path, input_size: tuple[int, int], task_id: int | None = None,
                         limit: int | None = None) -> list[Sample]:
    """The labelled training frames (split 0) of a bag as replay samples at input_size (h, w), with
    their ground truth; task_id overrides the frames' own task; at most `limit` samples."""
    out: list[Sample] = []
    for bf in read_frames(Path(bag)):
        if limit is not None and len(out) >= limit:
            break
        if bf.split == SPLIT_TRAIN and bf.frame.labels is not None:
            out.append(make_sample(bf.task_id if task_id is None else task_id, bf.frame_index,
                                   resize_image(bf.frame.color, input_size),
                                   label=resize_labels(bf.frame.labels, input_size), label_source="ground_truth"))
    return out


@dataclass(frozen=True)
class TrainerConfig:
    batch_size: int = 8
    lr_max: float = 0.05
    lr_start: float = 1e-5
    pct_start: float = 0.3
    momentum: float = 0.9
    weight_decay: float = 4e-5
    input_size: tuple[int, int] = (240, 320)          # samples are resized to this (h, w)
    crop_size: tuple[int, int] | None = None          # random crop of this (h, w) after augmentation
    min_confidence: float = 0.0                       # pseudo-label pixels below are ignored
    jitter: tuple[float, float, float, float] = (0.3, 0.3, 0.3, 0.05)
    augment_current: bool = True
    freeze_bn: bool = False                           # keep BatchNorm running statistics (eval mode) while training
    distill_lambda: float = 0.0                       # weight of KL(previous network || network) on all pixels
    merge: float = 1.0                                # share of a train() call's weight change that is kept
    anchor: str = "task_start"                        # what distillation and merge pull towards, see ANCHORS
    distill_pixels: str = "all"                       # where distillation applies, see DISTILL_PIXELS
    seed: int = 0

    def __post_init__(self) -> None:
        if self.batch_size < 2:
            raise ValueError("batch_size must be at least 2 (BatchNorm of the 1x1 pyramid-pooling bin)")
        if self.crop_size is not None and (self.crop_size[0] > self.input_size[0] or self.crop_size[1] > self.input_size[1]):
            raise ValueError(f"crop_size {self.crop_size} is larger than input_size {self.input_size}")
        if not 0.0 <= self.merge <= 1.0:
            raise ValueError(f"merge must be within [0, 1], got {self.merge}")
        if self.anchor not in ANCHORS:
            raise ValueError(f"unknown anchor '{self.anchor}'; known: {', '.join(ANCHORS)}")
        if self.distill_pixels not in DISTILL_PIXELS:
            raise ValueError(f"unknown distill_pixels '{self.distill_pixels}'; known: {', '.join(DISTILL_PIXELS)}")


@dataclass(frozen=True)
class Budget:
    """Training budget of one task: exactly one of epochs, steps, seconds is positive."""

    epochs: float = 0.0
    steps: int = 0
    seconds: float = 0.0

    def __post_init__(self) -> None:
        if sum(v > 0 for v in (self.epochs, self.steps, self.seconds)) != 1:
            raise ValueError(f"a budget needs exactly one of epochs, steps, seconds > 0, got {self}")

    def __str__(self) -> str:
        if self.epochs > 0:
            return f"{self.epochs:g} epochs"
        return f"{self.steps} steps" if self.steps > 0 else f"{self.seconds:g} s"


def one_cycle_lr(progress: float, lr_start: float, lr_max: float, pct_start: float) -> float:
    """OneCycle with linear ramps: lr_start -> lr_max over pct_start of the cycle, then down to
    lr_start / 1e4 (torch's OneCycleLR with anneal_strategy='linear')."""
    p = min(max(progress, 0.0), 1.0)
    if p < pct_start:
        return lr_start + (lr_max - lr_start) * p / pct_start
    lr_end = lr_start / 1e4
    return lr_max + (lr_end - lr_max) * (p - pct_start) / max(1.0 - pct_start, 1e-9)


@dataclass
class TaskResult:
    task_id: int
    steps: int
    images: int
    replayed: int
    seconds: float
    loss: float
    stopped: bool = False

    @property
    def images_per_s(self) -> float:
        return self.images / self.seconds if self.seconds > 0 else math.nan


class ContinualTrainer:
    """See the module documentation. `model` is trained in place."""

    def __init__(self, model: nn.Module, buffer: ReplayBuffer, config: TrainerConfig = TrainerConfig(),
                 device: str = "cpu") -> None:
        self.model = model.to(device)
        self.buffer = buffer
        self.config = config
        self.device = device
        self.optimizer = torch.optim.SGD(model.parameters(), lr=config.lr_start, momentum=config.momentum,
                                         weight_decay=config.weight_decay)
        b, c, s, h = config.jitter
        self.augmenter = Augmenter(AugmentConfig(brightness=b, contrast=c, saturation=s, hue=h), seed=config.seed)
        self.rng = np.random.default_rng(config.seed)
        torch.manual_seed(config.seed)
        self.teacher: nn.Module | None = None
        self.task_id: int | None = None
        self.current: list[Sample] = []
        self.step = 0
        self.version = 0
        self.tasks_done: list[int] = []
        self._order: list[int] = []
        # anchor 'initial': the weights distillation and merge pull towards (set_initial after a resume)
        self.initial: dict[str, torch.Tensor] | None = None
        if config.anchor == "initial":
            self.set_initial(self.model.state_dict())

    def set_initial(self, state: dict[str, torch.Tensor]) -> None:
        """The weights anchor 'initial' pulls towards (a state_dict of this model); by default the
        model's own at construction. A trainer resumed from its own checkpoint sets its first weights here."""
        self.initial = {k: v.detach().clone().to(self.device) for k, v in state.items()}

    def _anchor_state(self) -> dict[str, torch.Tensor]:
        """The weights a task pulls towards: the initial ones or, by default, the model's now (the task's start)."""
        if self.initial is not None:
            return self.initial
        return copy.deepcopy(self.model.state_dict())

    # --- tasks ---------------------------------------------------------------------------------
    def begin_task(self, task_id: int) -> None:
        if self.task_id is not None and self.current:
            raise RuntimeError(f"task {self.task_id} has {len(self.current)} samples; end it before task {task_id}")
        self.task_id = int(task_id)
        self.current = []
        self._order = []
        self.teacher = None
        if (self.buffer.config.label_type != "stored" and len(self.buffer)) or self.config.distill_lambda > 0:
            self.teacher = copy.deepcopy(self.model).eval()
            if self.initial is not None:
                self.teacher.load_state_dict(self.initial)
            for p in self.teacher.parameters():
                p.requires_grad_(False)

    def add(self, sample: Sample) -> None:
        if self.task_id is None:
            raise RuntimeError("begin_task before adding samples")
        self.current.append(sample)

    def end_task(self) -> list[Sample]:
        """Fill the buffer with the current task's samples; returns those kept."""
        if self.task_id is None:
            raise RuntimeError("no task to end")
        kept: list[Sample] = []
        if self.current:
            scores = self.score(self.current) if self.buffer.config.fill.endswith(("loss", "uncertainty")) else None
            kept = self.buffer.add_task(self.task_id, self.current, scores)
        self.tasks_done.append(self.task_id)
        self.current, self.task_id = [], None
        return kept

    # --- data ----------------------------------------------------------------------------------
    def _decode(self, sample: Sample, augment: bool) -> tuple[np.ndarray, np.ndarray]:
        img, lab = sample.decode(self.config.min_confidence if sample.label_source == "pseudo_label" else 0.0)
        size = self.config.input_size
        img, lab = resize_image(img, size), resize_labels(lab, size)
        if augment:
            img, lab = self.augmenter(img, lab)
        crop = self.config.crop_size
        if crop is not None and crop != tuple(size):
            y = int(self.rng.integers(0, size[0] - crop[0] + 1))
            x = int(self.rng.integers(0, size[1] - crop[1] + 1))
            img, lab = img[y:y + crop[0], x:x + crop[1]], lab[y:y + crop[0], x:x + crop[1]]
        return np.ascontiguousarray(img), np.ascontiguousarray(lab)

    def _next_current(self) -> Sample:
        if not self._order:
            self._order = list(self.rng.permutation(len(self.current)))
        return self.current[self._order.pop()]

    def _batch(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
        """Images, labels, per-slot 'replayed' flags and the number of replayed slots."""
        assert self.task_id is not None                 # train() checks for a current task
        sources = self.buffer.draw_sources(self.task_id, self.config.batch_size)
        images, labels, replayed = [], [], []
        for src in sources:
            if src == self.task_id:
                img, lab = self._decode(self._next_current(), self.config.augment_current)
                replayed.append(False)
            else:
                img, lab = self._decode(self.buffer.draw(src), self.buffer.config.augment)
                replayed.append(True)
            images.append(img)
            labels.append(lab)
        x = torch.from_numpy(np.stack(images)).to(self.device)
        y = torch.from_numpy(np.stack(labels)).to(self.device)
        flags = torch.tensor(replayed, device=self.device)
        return x, y, flags, int(flags.sum())

    def _loss(self, logits: torch.Tensor, x: torch.Tensor, y: torch.Tensor, replayed: torch.Tensor) -> torch.Tensor:
        label_type = self.buffer.config.label_type
        y = y.long()
        soft = torch.zeros_like(replayed)
        distill = self.config.distill_lambda
        t_all = None
        if self.teacher is not None and (distill > 0 or (label_type != "stored" and replayed.any())):
            with torch.no_grad():   # the current samples need the teacher only for distillation
                t_all = self.teacher(x) if distill > 0 else None
                t_logits = t_all[replayed] if t_all is not None else self.teacher(x[replayed])
            if label_type == "hard_teacher" and replayed.any():
                y = y.clone()
                y[replayed] = t_logits[:, 1:].argmax(1) + 1
            elif label_type == "soft_teacher":
                soft = replayed
        hard = ~soft
        terms: list[torch.Tensor] = []
        pixels = 0
        if hard.any():
            yh = y[hard]
            terms.append(F.cross_entropy(logits[hard], yh, ignore_index=IGNORE_INDEX, reduction="sum"))
            pixels += int((yh != IGNORE_INDEX).sum())
        if soft.any():
            target = torch.softmax(t_logits, 1)
            mse = ((torch.softmax(logits[soft], 1) - target) ** 2).sum(1)
            terms.append(self.buffer.config.teacher_lambda * mse.sum())
            pixels += mse.numel()
        # hard | soft covers every slot of the batch: terms is never empty, so its sum is a tensor
        loss = cast(torch.Tensor, sum(terms)) / max(pixels, 1)
        if distill > 0 and t_all is not None:
            # Knowledge distillation from the network as it was when the task began, on every pixel of
            # every image (current and replayed): it holds the function where the pseudo labels say
            # nothing or are the network's own errors (Li & Hoiem's LwF, thesis eq. 3.5's teacher term).
            kl = F.kl_div(F.log_softmax(logits, 1), F.log_softmax(t_all, 1), log_target=True, reduction="none").sum(1)
            if self.config.distill_pixels == "unlabelled":
                # per pixel as with "all" (divided by every pixel), so distill_lambda means the same per pixel
                keep = replayed[:, None, None] | (y == IGNORE_INDEX)
                loss = loss + distill * (kl * keep).sum() / kl.numel()
            else:
                loss = loss + distill * kl.mean()
        return loss

    # --- training ------------------------------------------------------------------------------
    def planned_steps(self, budget: Budget) -> int | None:
        """Steps the budget allows (None for a wall-time budget)."""
        if budget.steps > 0:
            return budget.steps
        if budget.epochs > 0:
            assert self.task_id is not None, "an epoch budget needs a current task (begin_task)"
            p_current = self.buffer.task_probabilities(self.task_id)[self.task_id]
            per_batch = max(self.config.batch_size * p_current, 1e-6)
            return max(1, math.ceil(budget.epochs * len(self.current) / per_batch))
        return None

    def train(self, budget: Budget, should_stop: Callable[[], bool] = lambda: False,
              on_step: Callable[[dict], None] | None = None,
              lock: AbstractContextManager | None = None) -> TaskResult:
        """Train the current task for `budget`. `on_step(record)` is called after every step with
        {"task", "step", "task_step", "loss", "lr", "replayed", "images_per_s"}; `should_stop()`
        ends training early (the schedule is cut, the weights stay usable). `lock` is held during
        each weight update, so that another thread can save consistent weights in between."""
        if self.task_id is None or not self.current:
            raise RuntimeError("the current task has no samples to train on")
        c = self.config
        total = self.planned_steps(budget)
        start = self._anchor_state() if c.merge < 1.0 else None
        self.model.train()
        if c.freeze_bn:   # one room's statistics would replace those of the whole pre-training set
            for m in self.model.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()
        t0 = time.perf_counter()
        task_step, images, replayed_total, loss_sum, stopped, outside = 0, 0, 0, 0.0, False, 0.0
        while True:
            elapsed = time.perf_counter() - t0 - outside
            progress = task_step / total if total else elapsed / budget.seconds
            if progress >= 1.0:
                break
            if should_stop():
                stopped = True
                break
            lr = one_cycle_lr(progress, c.lr_start, c.lr_max, c.pct_start)
            for g in self.optimizer.param_groups:
                g["lr"] = lr
            x, y, flags, n_rep = self._batch()
            with lock if lock is not None else nullcontext():
                xn = normalize(x)
                logits = self.model(xn)
                loss = self._loss(logits, xn, y, flags)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                self.step += 1
            task_step += 1
            images += len(x)
            replayed_total += n_rep
            value = float(loss.item())
            loss_sum += value
            record = {"task": self.task_id, "step": self.step, "task_step": task_step, "loss": value, "lr": lr,
                      "replayed": n_rep, "images_per_s": images / max(time.perf_counter() - t0 - outside, 1e-9)}
            if on_step is not None:
                t_cb = time.perf_counter()
                on_step(record)
                outside += time.perf_counter() - t_cb  # evaluation / checkpointing is not training time
        seconds = time.perf_counter() - t0 - outside
        if start is not None:
            with lock if lock is not None else nullcontext():
                merge_weights(self.model, start, c.merge)
        result = TaskResult(self.task_id, task_step, images, replayed_total, seconds,
                            loss_sum / task_step if task_step else math.nan, stopped)
        log.info("task %d: %d steps (%s), %d images (%d replayed), loss %.4f, %.2f images/s", self.task_id, task_step,
                 budget, images, replayed_total, result.loss, result.images_per_s)
        return result

    @torch.inference_mode()
    def score(self, samples: Sequence[Sample], batch_size: int = 8) -> dict[str, np.ndarray]:
        """Per sample: mean cross-entropy over its labelled pixels ("loss"), mean softmax entropy
        ("entropy"), and correctly predicted / labelled pixels ("correct", "pixels"; argmax over
        classes 1..) of the current network, without augmentation."""
        was = self.model.training
        self.model.eval()
        losses, entropies, correct, pixels = [], [], [], []
        for start in range(0, len(samples), batch_size):
            pairs = [s.decode(self.config.min_confidence if s.label_source == "pseudo_label" else 0.0)
                     for s in samples[start:start + batch_size]]
            size = self.config.input_size
            x = torch.from_numpy(np.stack([resize_image(i, size) for i, _ in pairs])).to(self.device)
            y = torch.from_numpy(np.stack([resize_labels(lab, size) for _, lab in pairs])).to(self.device).long()
            logits = self.model(normalize(x))
            ce = F.cross_entropy(logits, y, ignore_index=IGNORE_INDEX, reduction="none")
            valid = (y != IGNORE_INDEX).float()
            losses += ((ce * valid).sum((1, 2)) / valid.sum((1, 2)).clamp(min=1)).tolist()
            p = torch.softmax(logits, 1)
            entropies += (-(p * torch.log(p.clamp(min=1e-12))).sum(1).mean((1, 2))).tolist()
            pred = logits[:, 1:].argmax(1) + 1
            correct += ((pred == y) & (y != IGNORE_INDEX)).sum((1, 2)).tolist()
            pixels += valid.sum((1, 2)).tolist()
        self.model.train(was)
        return {"loss": np.asarray(losses), "entropy": np.asarray(entropies), "correct": np.asarray(correct, np.float64),
                "pixels": np.asarray(pixels, np.float64)}

    def accuracy(self, samples: Sequence[Sample]) -> float:
        """Pixel accuracy of the current network on the samples' stored labels (NaN without any)."""
        if not samples:
            return math.nan
        sc = self.score(samples)
        return float(sc["correct"].sum() / max(sc["pixels"].sum(), 1.0))

    # --- checkpoints ---------------------------------------------------------------------------
    def meta(self, metrics: dict[str, Any] | None = None) -> CheckpointMeta:
        num_classes = int(getattr(self.model, "num_classes", 41))
        task = self.task_id if self.task_id is not None else (self.tasks_done[-1] if self.tasks_done else 0)
        return CheckpointMeta(ARCHITECTURE, num_classes, version=self.version, task_id=task,
                              training_step=self.step, metrics=metrics or {})

    def save(self, path: Path, metrics: dict[str, Any] | None = None, new_version: bool = True,
             with_optimizer: bool = True) -> Path:
        """Weights (safetensors) + optimizer state next to it (with_optimizer); new_version bumps the
        version (False: the same weights again under another name)."""
        if new_version:
            self.version += 1
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if with_optimizer:
            save_optimizer_state(optimizer_state_path(path), self.optimizer.state_dict(),
                                 {"training_step": self.step, "version": self.version, "tasks_done": self.tasks_done})
        return save_checkpoint(path, self.model.state_dict(), self.meta(metrics))

    def load(self, path: Path, with_optimizer: bool = True) -> None:
        """Continue from a checkpoint written by save (weights, optimizer, step, version)."""
        num_classes = int(getattr(self.model, "num_classes", 41))
        state, meta = load_checkpoint(Path(path), ARCHITECTURE, num_classes, expected_shapes=model_shapes(self.model))
        self.model.load_state_dict(state)
        self.step, self.version = meta.training_step, meta.version
        opt_path = optimizer_state_path(Path(path))
        if with_optimizer and opt_path.exists():
            opt_state, extra = load_optimizer_state(opt_path)
            self.optimizer.load_state_dict(opt_state)
            self.tasks_done = [int(t) for t in extra.get("tasks_done", [])]


def merge_weights(model: nn.Module, start: dict[str, torch.Tensor], keep: float) -> None:
    """Move `model` back towards the weights `start` (a state_dict of the same model, on its device): each floating-point
    tensor becomes start + keep * (trained - start), integer ones (BatchNorm's batch counters) stay.
    Weight-space ensembling of the fine-tuned and the initial network (WiSE-FT, Wortsman et al., CVPR 2022):
    with both in one basin (a fine-tuning step from the same start), the interpolation keeps much of the
    gain where fine-tuning helped and gives back much of the loss where it hurt."""
    with torch.no_grad():
        for name, value in model.state_dict().items():
            if value.is_floating_point():
                value.copy_(start[name] + keep * (value - start[name]))


@dataclass
class Verdict:
    """Outcome of an acceptance check: accuracy on the earlier tasks' guard samples, and agreement
    with the current task's own set-aside pseudo labels, before and after training (NaN: not checked)."""

    accepted: bool
    before: float
    after: float
    samples: int
    current_before: float = math.nan
    current_after: float = math.nan
    current_samples: int = 0
    reason: str = ""
    current_labels: str = "pseudo labels"   # what the set-aside frames' labels are: "pseudo labels" or "ground truth"

    def __str__(self) -> str:
        return f"{'accepted' if self.accepted else f'REFUSED: {self.reason}'} ({self.figures()})"

    def figures(self) -> str:
        parts = []
        if self.samples:
            parts.append(f"earlier tasks {100 * self.before:.1f} -> {100 * self.after:.1f} % on {self.samples} guard samples")
        if self.current_samples:
            parts.append(f"own set-aside {self.current_labels} {100 * self.current_before:.1f} -> {100 * self.current_after:.1f} % "
                         f"on {self.current_samples}")
        return "; ".join(parts)


GUARD_SPLITS = ("spread", "tail", "head")


def split_guard(samples: Sequence[Sample], n: int, how: str = "spread") -> tuple[list[Sample], list[Sample]]:
    """(to train on, to guard with), the samples in trajectory order; ``n`` of them are set aside, never
    trained on; n <= 0 sets none aside. ``how``: ``spread`` every k-th sample, so that the guard covers
    the whole trajectory (but each guard frame has a near twin a frame away in training); ``tail`` /
    ``head`` the last / first n: views the training has no twin of, as the views a robot meets later."""
    if how not in GUARD_SPLITS:
        raise ValueError(f"unknown guard split '{how}'; known: {', '.join(GUARD_SPLITS)}")
    samples = list(samples)
    n = min(max(int(n), 0), len(samples) // 2)
    if n == 0:
        return samples, []
    if how == "tail":
        return samples[:-n], samples[-n:]
    if how == "head":
        return samples[n:], samples[:n]
    picked = set(np.linspace(0, len(samples) - 1, n + 2)[1:-1].round().astype(int).tolist())
    return ([s for i, s in enumerate(samples) if i not in picked], [s for i, s in enumerate(samples) if i in picked])


class AcceptanceCheck:
    """Judge a task's new weights against the weights the task began with; ``rollback`` restores
    those (optimizer included). Refused when

    - they lose more than ``max_drop`` pixel accuracy on labelled samples of earlier tasks: ``guard``
      (best: samples never trained on, see split_guard; replayed ones are learnt by heart and hide
      forgetting), by default the replay buffer's stored samples of earlier tasks;
    - or, with ``current`` samples of this task set aside from its training and ``min_gain`` not
      None, their agreement with those (pseudo) labels rises by less than ``min_gain``: training
      did not even generalise to the task's own other views, so it cannot have helped.

        check = AcceptanceCheck(trainer, 0.02)   # after begin_task/add, before train
        trainer.train(budget)
        verdict = check.judge()
        if verdict is not None and not verdict.accepted:
            check.rollback()                     # after keeping the refused weights, if wanted
    """

    def __init__(self, trainer: ContinualTrainer, max_drop: float, lock: AbstractContextManager | None = None,
                 guard: Sequence[Sample] | None = None, current: Sequence[Sample] = (),
                 min_gain: float | None = None) -> None:
        self.trainer = trainer
        self.max_drop = float(max_drop)
        self.min_gain = min_gain
        self.lock = lock if lock is not None else nullcontext()
        pool = trainer.buffer.samples if guard is None else guard
        self.guard = [s for s in pool if s.task_id != trainer.task_id] if self.max_drop < 1.0 else []
        self.current = list(current) if min_gain is not None else []
        self.active = bool(self.guard) or bool(self.current)
        self.before = self.current_before = math.nan
        self._snapshot: tuple[dict, dict] | None = None
        if self.active:
            with self.lock:
                self.before = trainer.accuracy(self.guard)
                self.current_before = trainer.accuracy(self.current)
                self._snapshot = (copy.deepcopy(trainer.model.state_dict()), copy.deepcopy(trainer.optimizer.state_dict()))

    def judge(self) -> Verdict | None:
        """The verdict on the weights trained since construction (None when there was nothing to check)."""
        if not self.active or self._snapshot is None:
            return None
        with self.lock:
            after = self.trainer.accuracy(self.guard)
            current_after = self.trainer.accuracy(self.current)
        reasons = []
        if self.guard and after < self.before - self.max_drop:
            reasons.append(f"earlier tasks lost more than {100 * self.max_drop:.1f} points")
        if self.current and self.min_gain is not None and current_after < self.current_before + self.min_gain:
            reasons.append(f"agreement with the task's own set-aside labels rose by less than {100 * self.min_gain:.1f} "
                           "points")
        kinds = {s.label_source for s in self.current}
        return Verdict(not reasons, self.before, after, len(self.guard), self.current_before, current_after,
                       len(self.current), "; ".join(reasons),
                       "ground truth" if kinds == {"ground_truth"} else "pseudo labels")

    def rollback(self) -> None:
        if self._snapshot is not None:
            with self.lock:
                self.trainer.model.load_state_dict(self._snapshot[0])
                self.trainer.optimizer.load_state_dict(self._snapshot[1])
