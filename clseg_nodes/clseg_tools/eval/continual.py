"""The continual-learning half of `./clseg eval`: accuracy matrices, the supervised track, the joint
reference, plots. ROS-free; the self-supervised track runs the node graph (evaluate.py) and hands
its checkpoints to `matrix_from_checkpoints`.

Accuracy matrix R (thesis 2.1.4, 3.2.3): row i = the network after training task i (row 0: the
pre-trained network, i.e. after the pre-training task 0), column j = pixel accuracy on task j's test
frames (the last 20 % of each task). ACC / BWT / FWT / Omega_F are computed over the whole matrix,
task 0 included (metrics.continual_metrics).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np
from numpy.typing import ArrayLike
import torch
import yaml

from clseg_core.io.bag_io import SPLIT_TEST, SPLIT_TRAIN
from clseg_core.learning.checkpoint import load_weights
from clseg_core.learning.continual import Budget, ContinualTrainer, TrainerConfig
from clseg_core.learning.fast_scnn import ARCHITECTURE, build_model
from clseg_core.common.metrics import continual_metrics
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.replay_buffer import BufferConfig, ReplayBuffer, Sample, make_sample
from clseg_core.learning.training import FrameSet, evaluate_frames, load_splits


@dataclass
class TaskData:
    """Ground-truth training samples (encoded as the trainer stores them) and decoded test frames."""

    task_id: int
    train: list[Sample]
    test: FrameSet
    trajectory: FrameSet | None = None  # every labelled frame of the task (train + test), decoded


def _concat(a: FrameSet, b: FrameSet) -> FrameSet:
    return FrameSet(np.concatenate([a.images, b.images]), np.concatenate([a.labels, b.labels]),
                    np.concatenate([a.task_ids, b.task_ids]))


def load_tasks(bags: list[Path], input_size: tuple[int, int], keep_trajectory: bool = False) -> dict[int, TaskData]:
    """Every task of the bags (a task id seen in two bags is merged); keep_trajectory also keeps
    all decoded frames of each task (the frames pseudo labels are made for)."""
    tasks: dict[int, TaskData] = {}
    for bag in bags:
        splits = load_splits([bag], input_size, (SPLIT_TRAIN, SPLIT_TEST))
        for t in sorted(set(splits[SPLIT_TRAIN].task_ids.tolist()) | set(splits[SPLIT_TEST].task_ids.tolist())):
            tr, te = splits[SPLIT_TRAIN], splits[SPLIT_TEST]
            sel = np.flatnonzero(tr.task_ids == t)
            train = [make_sample(t, int(i), tr.images[i], label=tr.labels[i], label_source="ground_truth") for i in sel]
            m = te.task_ids == t
            test = FrameSet(te.images[m], te.labels[m], te.task_ids[m])
            trajectory = _concat(FrameSet(tr.images[sel], tr.labels[sel], tr.task_ids[sel]), test) if keep_trajectory else None
            if t in tasks:
                old = tasks[t]
                test = _concat(old.test, test)
                # both kept exactly when keep_trajectory
                trajectory = (_concat(old.trajectory, trajectory)
                              if old.trajectory is not None and trajectory is not None else None)
                train = old.train + train
            tasks[t] = TaskData(t, train, test, trajectory)
    return dict(sorted(tasks.items()))


def node_settings(path: Path, node: str) -> dict[str, Any]:
    """The ros__parameters of a node's parameter file (params/<node>.yaml: under '/**', `node` or '/node')."""
    data = yaml.safe_load(Path(path).read_text()) or {}
    for key in ("/**", node, f"/{node}"):
        if key in data:
            return dict(data[key].get("ros__parameters", {}))
    raise ValueError(f"{path} has no '/**: ros__parameters:' section")


def configs_from_settings(p: dict[str, Any], no_replay: bool = False) -> tuple[TrainerConfig, BufferConfig, Budget]:
    """TrainerConfig, BufferConfig and Budget from trainer node parameters (the node's defaults where absent:
    its parameter table, `clseg_nodes.params.trainer`, which the node itself uses)."""
    from clseg_nodes.params.trainer import PARAMS, core_configs
    return core_configs(PARAMS.resolve(p), no_replay)


def load_model(checkpoint: Path) -> torch.nn.Module:
    model = build_model(NUM_CLASSES)
    load_weights(model, Path(checkpoint), ARCHITECTURE, NUM_CLASSES)
    return model


def trajectory_accuracy(checkpoint: Path, task: TaskData) -> dict[str, float]:
    """{"acc", "miou"} of a checkpoint on every labelled frame of a task (thesis table 5.3's setting)."""
    assert task.trajectory is not None, "load the tasks with keep_trajectory=True"
    r = evaluate_frames(load_model(checkpoint), task.trajectory)
    return {"acc": r["acc"], "miou": r["miou"]}


def accuracy_row(model: torch.nn.Module, tasks: dict[int, TaskData]) -> list[dict[str, float]]:
    """{"acc", "miou"} of the model on each task's test frames (task order)."""
    out = []
    for t in tasks.values():
        r = evaluate_frames(model, t.test) if len(t.test) else {"acc": math.nan, "miou": math.nan}
        out.append({"acc": r["acc"], "miou": r["miou"]})
    return out


def matrix_result(rows: list[list[dict]], task_ids: list[int], joint: list[dict] | None = None, **extra: Any) -> dict:
    """R (accuracy) and mIoU matrices, the CL metrics (in %) and whatever else the run reports."""
    R = np.asarray([[c["acc"] for c in row] for row in rows]) * 100
    M = np.asarray([[c["miou"] for c in row] for row in rows]) * 100
    out: dict[str, Any] = {"tasks": task_ids, "R": R.tolist(), "R_miou": M.tolist()}
    if len(R) == len(task_ids):
        out["metrics"] = continual_metrics(R, [c["acc"] * 100 for c in joint] if joint else None)
        out["metrics"]["Omega_F"] = out["metrics"].get("Omega_F", math.nan)
        if joint:
            out["joint"] = [c["acc"] * 100 for c in joint]
    out.update(extra)
    return out


def run_supervised(checkpoint: Path, tasks: dict[int, TaskData], trainer_config: TrainerConfig,
                   buffer_config: BufferConfig, budget: Budget, curve_every: int = 0,
                   log: Callable[[str], None] = print) -> dict:
    """The supervised track: from the pre-trained weights, train each task after task 0 on its
    ground truth (task 0's training frames only fill the buffer), evaluating every task after each."""
    model = load_model(checkpoint)
    trainer = ContinualTrainer(model, ReplayBuffer(buffer_config, trainer_config.seed), trainer_config)
    ids = list(tasks)
    rows = [accuracy_row(model, tasks)]
    curves: list[dict] = [{"step": 0, "task": ids[0], "acc": [c["acc"] * 100 for c in rows[0]]}]
    images, seconds = 0, 0.0
    trainer.begin_task(ids[0])
    for s in tasks[ids[0]].train:
        trainer.add(s)
    trainer.end_task()
    for t in ids[1:]:
        trainer.begin_task(t)
        for s in tasks[t].train:
            trainer.add(s)

        def on_step(rec: dict) -> None:
            if curve_every and rec["task_step"] % curve_every == 0:
                curves.append({"step": rec["step"], "task": t, "acc": [c["acc"] * 100 for c in accuracy_row(model, tasks)]})

        r = trainer.train(budget, on_step=on_step)
        images += r.images
        seconds += r.seconds
        rows.append(accuracy_row(model, tasks))
        log(f"  task {t}: {r.steps} steps, {r.images} images ({r.replayed} replayed), {r.images_per_s:.1f} images/s; "
            f"accuracy now {', '.join(f'{c['acc'] * 100:.1f}' for c in rows[-1])}")
        trainer.end_task()
    return {"rows": rows, "curves": curves, "steps": trainer.step, "images_per_s": images / seconds if seconds else math.nan,
            "buffer": trainer.buffer.task_sizes(), "buffer_bytes": trainer.buffer.memory_bytes}


def run_joint(checkpoint: Path, tasks: dict[int, TaskData], trainer_config: TrainerConfig, steps: int,
              log: Callable[[str], None] = print) -> list[dict]:
    """The Omega_F reference: from the pre-trained weights, train on every task's ground truth at
    once, for as many steps as the continual run took; returns its accuracy row."""
    model = load_model(checkpoint)
    trainer = ContinualTrainer(model, ReplayBuffer(BufferConfig(size="F-0")), trainer_config)
    trainer.begin_task(max(tasks) + 1)
    for t in tasks.values():
        for s in t.train:
            trainer.add(s)
    r = trainer.train(Budget(steps=max(1, steps)))
    row = accuracy_row(model, tasks)
    log(f"  joint: {r.steps} steps on {len(trainer.current)} samples; accuracy {', '.join(f'{c['acc'] * 100:.1f}' for c in row)}")
    return row


def matrix_from_checkpoints(initial: Path, per_task: dict[int, Path], tasks: dict[int, TaskData]) -> list[list[dict]]:
    """Rows of R from the pre-trained weights and the checkpoints written after each task."""
    rows = [accuracy_row(load_model(initial), tasks)]
    for t in list(tasks)[1:]:
        if t in per_task and per_task[t].exists():
            rows.append(accuracy_row(load_model(per_task[t]), tasks))
    return rows


def curve_from_checkpoints(paths: list[Path], tasks: dict[int, TaskData], initial: Path | None = None) -> list[dict]:
    """Learning-curve points (test accuracy of every task) from checkpoints, ordered by their
    training_step (the initial weights count as step 0)."""
    points = []
    for p in ([initial] if initial else []) + list(paths):
        model = build_model(NUM_CLASSES)
        meta = load_weights(model, Path(p), ARCHITECTURE, NUM_CLASSES)
        step = 0 if p == initial else meta.training_step
        points.append({"step": step, "acc": [c["acc"] * 100 for c in accuracy_row(model, tasks)]})
    return sorted(points, key=lambda c: c["step"])


# --- plots (OpenCV: already a dependency, and enough for a heatmap and a few lines) -------------------
def heatmap_png(R: ArrayLike, task_ids: list[int], title: str, path: Path) -> None:
    """Accuracy matrix as a heatmap with the values written in, rows 'after task i', columns 'task j'."""
    R = np.asarray(R, np.float64)
    cell, left, top = 80, 110, 60
    n_rows, n_cols = R.shape
    img = np.full((top + cell * n_rows + 20, left + cell * n_cols + 20, 3), 255, np.uint8)
    colors = cv2.applyColorMap(np.clip(R * 2.55, 0, 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    for i in range(n_rows):
        for j in range(n_cols):
            y, x = top + i * cell, left + j * cell
            img[y:y + cell - 2, x:x + cell - 2] = colors[i, j]
            text_color = (0, 0, 0) if R[i, j] > 60 else (255, 255, 255)
            cv2.putText(img, f"{R[i, j]:.1f}", (x + 12, y + cell // 2 + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.6, text_color, 1,
                        cv2.LINE_AA)
        cv2.putText(img, f"after {task_ids[i]}", (8, top + i * cell + cell // 2 + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (0, 0, 0), 1, cv2.LINE_AA)
    for j in range(n_cols):
        cv2.putText(img, f"task {task_ids[j]}", (left + j * cell + 10, top - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def curves_png(curves: list[dict], task_ids: list[int], title: str, path: Path) -> None:
    """Test accuracy of every task over the optimizer steps (one line per task)."""
    if not curves:
        return
    w, h, m = 720, 380, 50
    img = np.full((h, w, 3), 255, np.uint8)
    steps = [c["step"] for c in curves]
    s0, s1 = min(steps + [0]), max(steps)
    def xy(step: float, acc: float) -> tuple[int, int]:
        return (int(m + (step - s0) / max(s1 - s0, 1) * (w - 2 * m)), int(h - m - acc / 100 * (h - 2 * m)))
    cv2.rectangle(img, (m, m), (w - m, h - m), (0, 0, 0), 1)
    for v in (0, 25, 50, 75, 100):
        cv2.putText(img, str(v), (8, xy(s0, v)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    palette = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]
    for j, t in enumerate(task_ids):
        color = palette[j % len(palette)][::-1]
        pts = np.array([xy(c["step"], c["acc"][j]) for c in curves], np.int32)
        cv2.polylines(img, [pts], False, color, 2, cv2.LINE_AA)
        cv2.putText(img, f"test {t}", (m + 80 * j, h - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)
    cv2.putText(img, f"{title} (x: optimizer step {s0}..{s1}, y: test accuracy %)", (m, 30),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)
