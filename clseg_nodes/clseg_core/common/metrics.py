"""Segmentation metrics over a whole test set and the continual-learning metrics of the thesis.

Segmentation (thesis 2.1.5 / BRIEF 3): a confusion matrix is accumulated over all images first
(rows = ground truth, columns = prediction; pixels whose ground truth is 0 "unlabeled" are
ignored), then
- pixel accuracy = correctly classified pixels / labelled pixels;
- per-class IoU = TP / (TP + FP + FN), NaN for a class that is neither in the ground truth nor
  predicted anywhere (its IoU is undefined) and always NaN for the ignored class 0;
- mean IoU = mean over the classes present in the ground truth OR the predictions (the non-NaN
  entries): a class that is predicted but absent from the ground truth counts with IoU 0.

Continual learning (thesis eqs. 2.1-2.3 and 3.1), accuracy matrix R (N x N): R[i, j] is the
accuracy on the test set of task j after training on task i (0-based here):
- ACC  = mean of the lower triangle including the diagonal (i >= j);
- FWT  = mean of the strict upper triangle (i < j): accuracy on tasks not trained yet (the thesis'
         definition, without subtracting a random-initialisation baseline);
- BWT  = mean over i > j of R[i, j] - R[j, j];
- Omega_F = mean over j of R[N-1, j] / R_joint[j], R_joint[j] the accuracy on task j of a
  network trained on all tasks' data at once.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

IGNORE_INDEX = 0


def _as_numpy(a) -> np.ndarray:
    if hasattr(a, "detach"):  # torch tensors, without importing torch here
        a = a.detach().cpu().numpy()
    return np.asarray(a)


class ConfusionMatrix:
    """Accumulates a num_classes x num_classes confusion matrix (int64) over many images."""

    def __init__(self, num_classes: int = 41, ignore_index: int | None = IGNORE_INDEX) -> None:
        self.num_classes = num_classes
        self.ignore_index = ignore_index
        self.matrix = np.zeros((num_classes, num_classes), np.int64)

    def update(self, prediction, target) -> None:
        """Add one image or a batch: integer arrays (numpy or torch) of equal shape."""
        pred = _as_numpy(prediction).astype(np.int64, copy=False).ravel()
        gt = _as_numpy(target).astype(np.int64, copy=False).ravel()
        if pred.shape != gt.shape:
            raise ValueError(f"prediction has {pred.size} pixels, target {gt.size}")
        if self.ignore_index is not None:
            keep = gt != self.ignore_index
            pred, gt = pred[keep], gt[keep]
        c = self.num_classes
        if pred.size and (pred.min() < 0 or pred.max() >= c or gt.min() < 0 or gt.max() >= c):
            raise ValueError(f"class ids must be in 0..{c - 1}")
        self.matrix += np.bincount(gt * c + pred, minlength=c * c).reshape(c, c)

    def pixel_accuracy(self) -> float:
        total = self.matrix.sum()
        return float(np.trace(self.matrix) / total) if total else float("nan")

    def iou_per_class(self) -> np.ndarray:
        """IoU per class (float64, length num_classes); NaN where undefined (see module doc)."""
        tp = np.diag(self.matrix).astype(np.float64)
        union = self.matrix.sum(0) + self.matrix.sum(1) - tp
        with np.errstate(invalid="ignore", divide="ignore"):
            iou = np.where(union > 0, tp / np.maximum(union, 1), np.nan)
        if self.ignore_index is not None:
            iou[self.ignore_index] = np.nan
        return iou

    def mean_iou(self) -> float:
        iou = self.iou_per_class()
        return float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")

    def summary(self) -> dict:
        """{"acc", "miou", "iou" (list, None where undefined), "pixels"}."""
        iou = self.iou_per_class()
        return {"acc": self.pixel_accuracy(), "miou": self.mean_iou(),
                "iou": [None if np.isnan(v) else float(v) for v in iou], "pixels": int(self.matrix.sum())}


def _square(R) -> np.ndarray:
    R = np.asarray(R, np.float64)
    if R.ndim != 2 or R.shape[0] != R.shape[1] or R.shape[0] == 0:
        raise ValueError(f"the accuracy matrix must be square N x N, got shape {R.shape}")
    return R


def average_accuracy(R) -> float:
    """ACC: mean of R[i, j] for j <= i."""
    R = _square(R)
    return float(R[np.tril_indices(len(R))].mean())


def forward_transfer(R) -> float:
    """FWT: mean of R[i, j] for j > i (NaN for a single task)."""
    R = _square(R)
    upper = R[np.triu_indices(len(R), 1)]
    return float(upper.mean()) if upper.size else float("nan")


def backward_transfer(R) -> float:
    """BWT: mean of R[i, j] - R[j, j] for j < i (NaN for a single task)."""
    R = _square(R)
    i, j = np.tril_indices(len(R), -1)
    return float((R[i, j] - R[j, j]).mean()) if i.size else float("nan")


def final_performance(R, joint: Sequence[float]) -> float:
    """Omega_F: mean over tasks j of R[N-1, j] / joint[j] (joint: a network trained on all data)."""
    R = _square(R)
    ref = np.asarray(joint, np.float64)
    if ref.shape != (len(R),):
        raise ValueError(f"the joint-training reference needs {len(R)} entries, got {ref.shape}")
    return float((R[-1] / ref).mean())


def continual_metrics(R, joint: Sequence[float] | None = None) -> dict[str, float]:
    """{"ACC", "BWT", "FWT"} and, when a joint-training reference row is given, "Omega_F"."""
    out = {"ACC": average_accuracy(R), "BWT": backward_transfer(R), "FWT": forward_transfer(R)}
    if joint is not None:
        out["Omega_F"] = final_performance(R, joint)
    return out
