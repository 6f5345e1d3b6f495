"""Replay buffer of the continual trainer, with the design space of thesis 3.3.3 / 3.4.

A buffer stores (image, label) samples of finished tasks and hands them back for rehearsal while
later tasks are trained. Every choice the thesis studied is a field of `BufferConfig`, with the
thesis's recommended default:

  task_dependent  True: one memory M_t per task (default). False: one memory M for all tasks.
  size            "P-10": 10 % of each task's samples (default; of all samples seen when task
                  independent). "F-50": 50 samples per task (in total when task independent).
                  "F-0" disables replay.
  fill            how a finished task's samples are chosen (at the end of the task, thesis 3.4.7):
                  random (default), highest_loss / lowest_loss (cross-entropy of the network at
                  the task end), highest_uncertainty / lowest_uncertainty (mean softmax entropy),
                  coverage (every n-th frame along the trajectory, n = task length / size),
                  label_stats (rejection sampling that matches the buffer's class histogram to
                  the task's, minimising the MSE).
  sampling        how likely a batch slot is a replayed sample and from which task (thesis 3.4.3):
                  adaptive (default: the current task and every stored task equally likely),
                  fixed_task (each stored task with probability replay_ratio), fixed_total (all
                  stored tasks together with probability replay_ratio, split equally).
  augment         augment replayed samples (colour jitter, crop, rotation, flip; default True).
  label_type      label used when a sample is replayed: stored (default: what it was stored with,
                  ground truth on the supervised track and for the pre-training task, pseudo
                  labels on the self-supervised track), hard_teacher / soft_teacher (the network
                  frozen at the last task switch labels it; soft: MSE on its softmax weighted by
                  teacher_lambda, eq. 3.5).

Storage is compact: images as JPEG, labels in the thesis's top-3 packing (per channel a uint16 of
6 bits class id and 10 bits probability, three channels, written as a 16-bit PNG). A ground-truth
label is class k with probability 1. `memory_bytes` reports what the encoded samples take. `save`
writes the buffer to a folder (one file per sample plus an index written last, atomically) so that
a restarted trainer continues with it.
"""
from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from clseg_core.common.files import atomic_write

FILL_STRATEGIES = ("random", "highest_loss", "lowest_loss", "highest_uncertainty", "lowest_uncertainty",
                   "coverage", "label_stats")
SAMPLING_STRATEGIES = ("adaptive", "fixed_task", "fixed_total")
LABEL_TYPES = ("stored", "hard_teacher", "soft_teacher")
LABEL_SOURCES = ("ground_truth", "pseudo_label")
INDEX_FILE = "index.json"
JPEG_QUALITY = 95
_PROB_BITS = 10
_PROB_MAX = (1 << _PROB_BITS) - 1


class BufferError(ValueError):
    """A buffer setting or a stored buffer is invalid; the message says what to change."""


# --- label packing ---------------------------------------------------------------------------------
def pack_top3(ids: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """k x H x W class ids (< 64) and probabilities in [0, 1] (k <= 3) -> H x W x 3 uint16, each
    channel class << 10 | round(prob * 1023); missing ranks are 0 (unlabeled, probability 0)."""
    ids = np.asarray(ids)
    probs = np.asarray(probs, np.float32)
    if ids.ndim == 2:
        ids, probs = ids[None], probs[None]
    if ids.shape != probs.shape or ids.shape[0] > 3:
        raise ValueError(f"need matching k x H x W ids and probabilities with k <= 3, got {ids.shape} / {probs.shape}")
    if ids.size and int(ids.max()) >= 64:
        raise ValueError("class ids must be below 64 for the 6-bit packing")
    out = np.zeros(ids.shape[1:] + (3,), np.uint16)
    q = np.clip(np.rint(probs * _PROB_MAX), 0, _PROB_MAX).astype(np.uint16)
    for r in range(ids.shape[0]):
        out[..., r] = (ids[r].astype(np.uint16) << _PROB_BITS) | q[r]
    return out


def unpack_top3(packed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of pack_top3: (3 x H x W uint8 ids, 3 x H x W float32 probabilities)."""
    p = np.moveaxis(np.asarray(packed, np.uint16), -1, 0)
    return (p >> _PROB_BITS).astype(np.uint8), (p & _PROB_MAX).astype(np.float32) / _PROB_MAX


def hard_label(packed: np.ndarray, min_confidence: float = 0.0) -> np.ndarray:
    """Top-1 class per pixel (uint8), 0 where its probability is below min_confidence."""
    ids, probs = unpack_top3(packed)
    lab = ids[0]
    if min_confidence > 0:
        lab = np.where(probs[0] >= min_confidence, lab, 0).astype(np.uint8)
    return lab


# --- samples ---------------------------------------------------------------------------------------
@dataclass
class Sample:
    """One stored (image, label) pair. `image` is JPEG bytes, `label` a 16-bit PNG of the top-3
    packing; `label_source` says whether the label is ground truth or a pseudo label."""

    task_id: int
    frame_index: int
    image: bytes
    label: bytes
    label_source: str = "pseudo_label"
    histogram: list[int] | None = None  # labelled pixels per class (label_stats filling)

    @property
    def nbytes(self) -> int:
        return len(self.image) + len(self.label)

    def decode(self, min_confidence: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(H x W x 3 uint8 RGB image, H x W uint8 hard label)."""
        img = cv2.imdecode(np.frombuffer(self.image, np.uint8), cv2.IMREAD_COLOR)
        lab = cv2.imdecode(np.frombuffer(self.label, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None or lab is None or lab.dtype != np.uint16 or lab.ndim != 3:
            raise BufferError(f"sample task {self.task_id} frame {self.frame_index} cannot be decoded "
                              "(corrupt buffer file); delete the buffer folder to start a new buffer")
        return img[..., ::-1].copy(), hard_label(lab[..., ::-1], min_confidence)


@dataclass(frozen=True)
class EncodedImage:
    """An RGB image already encoded as a Sample stores it (JPEG), with its size: a frame can wait
    for its label in this form (about 30 kB instead of 230 kB at 320x240)."""

    jpeg: bytes
    size: tuple[int, int]  # (h, w)

    @classmethod
    def of(cls, image: np.ndarray) -> "EncodedImage":
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"image must be H x W x 3 uint8 RGB, got {image.shape} {image.dtype}")
        ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise BufferError("OpenCV could not encode the image")
        return cls(jpg.tobytes(), (int(image.shape[0]), int(image.shape[1])))


def make_sample(task_id: int, frame_index: int, image: np.ndarray | EncodedImage, label: np.ndarray | None = None,
                top_ids: np.ndarray | None = None, top_probs: np.ndarray | None = None,
                label_source: str = "pseudo_label", num_classes: int = 41) -> Sample:
    """Encode an RGB image (or take an EncodedImage as it is) and either a hard label map (H x W
    class ids, probability 1) or top-k ids and probabilities (k x H x W) into a Sample. Sizes must
    match."""
    if label_source not in LABEL_SOURCES:
        raise ValueError(f"label_source must be one of {LABEL_SOURCES}")
    if not isinstance(image, EncodedImage):
        image = EncodedImage.of(image)
    if label is not None:
        label = np.asarray(label)
        top_ids, top_probs = label[None], (label > 0).astype(np.float32)[None]
    if top_ids is None or top_probs is None:
        raise ValueError("give a label map or top-k ids and probabilities")
    if top_ids.shape[-2:] != image.size:
        raise ValueError(f"label size {top_ids.shape[-2:]} differs from image size {image.size}")
    packed = pack_top3(top_ids, top_probs)
    ok, png = cv2.imencode(".png", np.ascontiguousarray(packed[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise BufferError("OpenCV could not encode the sample")
    top1 = np.asarray(top_ids)[0] if np.asarray(top_ids).ndim == 3 else np.asarray(top_ids)
    hist = np.bincount(top1.ravel().astype(np.int64), minlength=num_classes)[:num_classes]
    hist[0] = 0
    return Sample(int(task_id), int(frame_index), image.jpeg, png.tobytes(), label_source, hist.tolist())


# --- configuration ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class BufferConfig:
    task_dependent: bool = True
    size: str = "P-10"
    fill: str = "random"
    sampling: str = "adaptive"
    replay_ratio: float = 0.2   # fixed_task: per stored task; fixed_total: all stored tasks together
    augment: bool = True
    label_type: str = "stored"
    teacher_lambda: float = 1.0

    def __post_init__(self) -> None:
        parse_size(self.size)
        for name, value, allowed in (("fill", self.fill, FILL_STRATEGIES), ("sampling", self.sampling, SAMPLING_STRATEGIES),
                                     ("label_type", self.label_type, LABEL_TYPES)):
            if value not in allowed:
                raise BufferError(f"buffer {name} '{value}' is not one of {', '.join(allowed)}")
        if not 0.0 <= self.replay_ratio <= 1.0:
            raise BufferError(f"replay_ratio must be in [0, 1], got {self.replay_ratio}")


def parse_size(spec: str) -> tuple[str, float]:
    """'P-10' -> ('P', 10.0) (percent), 'F-50' -> ('F', 50.0) (count)."""
    m = re.fullmatch(r"\s*([PF])-(\d+(?:\.\d+)?)\s*", str(spec).upper())
    if not m:
        raise BufferError(f"buffer size '{spec}' must be 'P-<percent>' (e.g. P-10) or 'F-<count>' (e.g. F-50)")
    kind, value = m.group(1), float(m.group(2))
    if kind == "P" and value > 100:
        raise BufferError(f"buffer size '{spec}': a percentage cannot exceed 100")
    return kind, value


def capacity(spec: str, n_samples: int) -> int:
    """Samples a memory of size `spec` keeps out of n_samples (at least 1 for a non-zero P size)."""
    kind, value = parse_size(spec)
    if kind == "F":
        return min(int(value), n_samples)
    if value == 0 or n_samples == 0:
        return 0
    return min(n_samples, max(1, int(round(n_samples * value / 100.0))))


# --- filling ---------------------------------------------------------------------------------------
def select(strategy: str, k: int, rng: np.random.Generator, frame_indices: Sequence[int],
           scores: dict[str, np.ndarray] | None = None, histograms: np.ndarray | None = None,
           iterations: int | None = None) -> np.ndarray:
    """Indices (into the candidates) of the k candidates a filling strategy keeps.

    scores: per-candidate "loss" and "entropy" arrays for the loss / uncertainty strategies;
    histograms: n x C labelled-pixel counts for label_stats."""
    n = len(frame_indices)
    k = min(k, n)
    if k <= 0:
        return np.zeros(0, np.int64)
    if strategy == "random":
        return np.sort(rng.choice(n, k, replace=False))
    if strategy in ("highest_loss", "lowest_loss", "highest_uncertainty", "lowest_uncertainty"):
        key = "loss" if strategy.endswith("loss") else "entropy"
        if scores is None or key not in scores or len(scores[key]) != n:
            raise BufferError(f"fill '{strategy}' needs a '{key}' score for each of the {n} candidates")
        order = np.argsort(np.asarray(scores[key], np.float64), kind="stable")
        return np.sort(order[-k:] if strategy.startswith("highest") else order[:k])
    if strategy == "coverage":
        by_time = np.argsort(np.asarray(frame_indices), kind="stable")
        step = n / k
        offset = rng.uniform(0, step)
        return np.sort(by_time[np.minimum((offset + step * np.arange(k)).astype(np.int64), n - 1)])
    if strategy == "label_stats":
        if histograms is None or len(histograms) != n:
            raise BufferError("fill 'label_stats' needs a class histogram for each candidate")
        return _match_label_stats(np.asarray(histograms, np.float64), k, rng, iterations)
    raise BufferError(f"unknown fill strategy '{strategy}'")


def _distribution(h: np.ndarray) -> np.ndarray:
    s = h.sum()
    return h / s if s > 0 else h


def label_stats_error(histograms: np.ndarray, chosen: np.ndarray) -> float:
    """MSE between the class distribution of the chosen candidates and of all candidates."""
    target = _distribution(histograms.sum(0))
    return float(((_distribution(histograms[chosen].sum(0)) - target) ** 2).mean())


def _match_label_stats(h: np.ndarray, k: int, rng: np.random.Generator, iterations: int | None) -> np.ndarray:
    """Rejection sampling: start from a random choice, propose swapping one chosen candidate for an
    unchosen one and keep the swap only when the MSE to the task's class distribution drops."""
    n = len(h)
    chosen = rng.choice(n, k, replace=False)
    if k == n:
        return np.sort(chosen)
    mask = np.zeros(n, bool)
    mask[chosen] = True
    target = _distribution(h.sum(0))
    total = h[chosen].sum(0)
    err = float(((_distribution(total) - target) ** 2).mean())
    for _ in range(iterations if iterations is not None else 50 * k):
        i = int(rng.choice(np.flatnonzero(mask)))
        j = int(rng.choice(np.flatnonzero(~mask)))
        cand = total - h[i] + h[j]
        e = float(((_distribution(cand) - target) ** 2).mean())
        if e < err:
            mask[i], mask[j], total, err = False, True, cand, e
    return np.flatnonzero(mask)


# --- the buffer ------------------------------------------------------------------------------------
@dataclass
class _Memory:
    """One memory: the samples of a task (task dependent) or of all tasks (independent)."""

    samples: list[Sample] = field(default_factory=list)
    seen: int = 0  # candidates this memory was filled from (reservoir weights when task independent)


class ReplayBuffer:
    """Memories of finished tasks; see the module documentation for the options."""

    def __init__(self, config: BufferConfig = BufferConfig(), seed: int = 0) -> None:
        self.config = config
        self.rng = np.random.default_rng(seed)
        self.memories: dict[int, _Memory] = {}  # task id (or -1 for the task-independent pool)
        self.tasks: list[int] = []                # tasks added, in order

    # -- contents --
    @property
    def samples(self) -> list[Sample]:
        return [s for m in self.memories.values() for s in m.samples]

    def __len__(self) -> int:
        return sum(len(m.samples) for m in self.memories.values())

    @property
    def memory_bytes(self) -> int:
        return sum(s.nbytes for s in self.samples)

    def task_sizes(self) -> dict[int, int]:
        """Stored samples per task."""
        out: dict[int, int] = {}
        for s in self.samples:
            out[s.task_id] = out.get(s.task_id, 0) + 1
        return dict(sorted(out.items()))

    # -- filling --
    def add_task(self, task_id: int, candidates: Sequence[Sample], scores: dict[str, np.ndarray] | None = None) -> list[Sample]:
        """Fill the memory with a finished task's samples (its training samples); returns the samples
        kept. Task dependent: a new memory of capacity(size, len(candidates)). Task independent:
        the pool keeps capacity(size, all samples seen) samples, old and new ones weighted so that
        every sample ever seen is equally likely to stay (reservoir sampling); metric strategies
        rank within the new task's share."""
        if task_id in self.tasks:
            raise BufferError(f"task {task_id} is in the buffer already")
        c = self.config
        frame_idx = [s.frame_index for s in candidates]
        hist = np.asarray([s.histogram for s in candidates], np.float64) if c.fill == "label_stats" else None
        self.tasks.append(task_id)
        if c.task_dependent:
            k = capacity(c.size, len(candidates))
            keep = select(c.fill, k, self.rng, frame_idx, scores, hist)
            self.memories[task_id] = _Memory([candidates[i] for i in keep], len(candidates))
            return self.memories[task_id].samples
        pool = self.memories.setdefault(-1, _Memory())
        seen = pool.seen + len(candidates)
        k = capacity(c.size, seen)
        # how many of the k slots go to the new task: hypergeometric draw over all samples seen
        n_new = int(self.rng.hypergeometric(len(candidates), pool.seen, k)) if pool.seen else min(k, len(candidates))
        n_old = min(k - n_new, len(pool.samples))
        keep_new = select(c.fill, n_new, self.rng, frame_idx, scores, hist)
        keep_old: np.ndarray | list[int] = np.sort(self.rng.choice(len(pool.samples), n_old, replace=False)) if n_old else []
        pool.samples = [pool.samples[i] for i in keep_old] + [candidates[i] for i in keep_new]
        pool.seen = seen
        return [candidates[i] for i in keep_new]

    # -- sampling --
    def task_probabilities(self, current_task: int) -> dict[int, float]:
        """Probability that one batch slot comes from each source: the current task (key
        current_task) and each stored task (task independent: key -1 for the pool)."""
        c = self.config
        if c.task_dependent:
            stored = [t for t in self.tasks if self.memories.get(t) and self.memories[t].samples]
        else:
            stored = [-1] if self.memories.get(-1) and self.memories[-1].samples else []
        if not stored:
            return {current_task: 1.0}
        m = len(stored)
        if c.sampling == "adaptive":
            if c.task_dependent:
                return {current_task: 1.0 / (m + 1), **{t: 1.0 / (m + 1) for t in stored}}
            n_prev = len([t for t in self.tasks if t != current_task])
            return {current_task: 1.0 / (n_prev + 1), -1: n_prev / (n_prev + 1)}
        if c.sampling == "fixed_task":
            per = c.replay_ratio if c.task_dependent else c.replay_ratio * len(self.tasks)
            per = min(per, 1.0 / m)
            return {current_task: 1.0 - per * m, **{t: per for t in stored}}
        return {current_task: 1.0 - c.replay_ratio, **{t: c.replay_ratio / m for t in stored}}

    def draw_sources(self, current_task: int, batch_size: int) -> list[int]:
        """For each slot of a batch, the source it is drawn from (see task_probabilities)."""
        p = self.task_probabilities(current_task)
        keys = list(p)
        probs = np.asarray([p[k] for k in keys], np.float64)
        return [keys[i] for i in self.rng.choice(len(keys), batch_size, p=probs / probs.sum())]

    def draw(self, source: int) -> Sample:
        """A uniformly random sample of one stored task (or of the pool, source -1)."""
        mem = self.memories[source]
        return mem.samples[int(self.rng.integers(len(mem.samples)))]

    # -- persistence --
    def save(self, folder: Path) -> Path:
        """Write the buffer to `folder`: sample files first, the index last (atomically), files of
        samples no longer kept deleted after. A failure (full disk) raises OSError and leaves the
        previous index, which only names files that exist."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        entries = []
        for key, mem in self.memories.items():
            for s in mem.samples:
                stem = f"t{s.task_id:03d}_f{s.frame_index:07d}"
                for suffix, data in ((".jpg", s.image), (".png", s.label)):
                    p = folder / (stem + suffix)
                    if not p.exists() or p.stat().st_size != len(data):
                        p.write_bytes(data)
                entries.append({"memory": key, "stem": stem, "task_id": s.task_id, "frame_index": s.frame_index,
                                "label_source": s.label_source, "histogram": s.histogram})
        index = {"version": 1, "config": asdict(self.config), "tasks": self.tasks,
                 "seen": {str(k): m.seen for k, m in self.memories.items()}, "samples": entries}
        atomic_write(folder / INDEX_FILE, json.dumps(index))
        keep = {e["stem"] for e in entries}
        for p in folder.glob("t*_f*.*"):
            if p.stem not in keep:
                p.unlink(missing_ok=True)
        return folder

    @classmethod
    def load(cls, folder: Path, config: BufferConfig | None = None, seed: int = 0) -> "ReplayBuffer":
        """Read a buffer written by save. With `config`, its memory layout (task_dependent, size)
        must match the stored one; the other options (sampling, augmentation, labels) may change."""
        folder = Path(folder)
        try:
            index = json.loads((folder / INDEX_FILE).read_text())
        except FileNotFoundError:
            raise BufferError(f"{folder} holds no replay buffer ({INDEX_FILE} missing)") from None
        except json.JSONDecodeError as exc:
            raise BufferError(f"{folder / INDEX_FILE} is corrupt ({exc}); delete {folder} to start a new buffer") from exc
        stored = BufferConfig(**index["config"])
        if config is not None and (config.task_dependent, config.size) != (stored.task_dependent, stored.size):
            raise BufferError(f"the buffer in {folder} is {'task dependent' if stored.task_dependent else 'task independent'} "
                              f"{stored.size}, the trainer is configured for "
                              f"{'task dependent' if config.task_dependent else 'task independent'} {config.size}; "
                              "use the stored settings or another buffer folder")
        buf = cls(config or stored, seed)
        buf.tasks = [int(t) for t in index["tasks"]]
        for key, seen in index["seen"].items():
            buf.memories[int(key)] = _Memory([], int(seen))
        for e in index["samples"]:
            try:
                image = (folder / (e["stem"] + ".jpg")).read_bytes()
                label = (folder / (e["stem"] + ".png")).read_bytes()
            except FileNotFoundError as exc:
                raise BufferError(f"replay buffer {folder} is missing {exc.filename}; delete the folder to start anew") from exc
            buf.memories.setdefault(int(e["memory"]), _Memory()).samples.append(
                Sample(int(e["task_id"]), int(e["frame_index"]), image, label, e["label_source"], e.get("histogram")))
        return buf


def summary(buffer: ReplayBuffer) -> str:
    """One line for logs: samples per task and memory."""
    sizes = ", ".join(f"task {t}: {n}" for t, n in buffer.task_sizes().items()) or "empty"
    return f"{len(buffer)} samples ({sizes}), {buffer.memory_bytes / 1e6:.2f} MB"

