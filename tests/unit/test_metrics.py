"""Segmentation and continual-learning metrics against hand-computed values."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from clseg_core.common.metrics import (ConfusionMatrix, average_accuracy, backward_transfer, continual_metrics,
                                final_performance, forward_transfer)


def test_confusion_accuracy_and_iou():
    cm = ConfusionMatrix(num_classes=5)
    gt = np.array([[1, 1, 2], [2, 0, 3]])
    pred = np.array([[1, 2, 2], [2, 1, 1]])  # the pixel with gt 0 is ignored
    cm.update(pred, gt)
    expected = np.zeros((5, 5), np.int64)
    expected[1, 1], expected[1, 2], expected[2, 2], expected[3, 1] = 1, 1, 2, 1
    np.testing.assert_array_equal(cm.matrix, expected)
    assert cm.pixel_accuracy() == pytest.approx(3 / 5)
    iou = cm.iou_per_class()
    assert iou[1] == pytest.approx(1 / 3)  # TP 1, FP 1 (gt 3), FN 1 (pred 2)
    assert iou[2] == pytest.approx(2 / 3)  # TP 2, FP 1, FN 0
    assert iou[3] == 0.0
    assert math.isnan(iou[0]) and math.isnan(iou[4])  # ignored / absent everywhere
    assert cm.mean_iou() == pytest.approx((1 / 3 + 2 / 3 + 0) / 3)


def test_accumulates_over_the_whole_set_and_counts_false_positive_classes():
    cm = ConfusionMatrix(num_classes=5)
    cm.update(torch.tensor([1, 1, 1, 1]), torch.tensor([1, 1, 1, 1]))  # torch input works too
    cm.update(np.array([4, 2]), np.array([2, 2]))  # class 4 only predicted: IoU 0, counted
    assert cm.pixel_accuracy() == pytest.approx(5 / 6)
    iou = cm.iou_per_class()
    assert iou[1] == 1.0 and iou[2] == pytest.approx(0.5) and iou[4] == 0.0
    assert cm.mean_iou() == pytest.approx((1.0 + 0.5 + 0.0) / 3)  # not the mean of per-image mIoUs
    s = cm.summary()
    assert s["pixels"] == 6 and s["iou"][0] is None and s["iou"][3] is None


def test_rejects_bad_input():
    cm = ConfusionMatrix(num_classes=3)
    with pytest.raises(ValueError):
        cm.update(np.array([3]), np.array([1]))
    with pytest.raises(ValueError):
        cm.update(np.array([1, 1]), np.array([1]))
    assert math.isnan(ConfusionMatrix(3).pixel_accuracy())


def test_continual_learning_metrics():
    R = [[0.80, 0.10, 0.20],
         [0.60, 0.90, 0.30],
         [0.50, 0.70, 0.95]]
    assert average_accuracy(R) == pytest.approx((0.8 + 0.6 + 0.9 + 0.5 + 0.7 + 0.95) / 6)
    assert forward_transfer(R) == pytest.approx((0.1 + 0.2 + 0.3) / 3)
    assert backward_transfer(R) == pytest.approx(((0.6 - 0.8) + (0.5 - 0.8) + (0.7 - 0.9)) / 3)
    joint = [1.0, 0.875, 0.95]
    assert final_performance(R, joint) == pytest.approx((0.5 + 0.8 + 1.0) / 3)
    m = continual_metrics(R, joint)
    assert set(m) == {"ACC", "BWT", "FWT", "Omega_F"}
    assert m["BWT"] == pytest.approx(-0.7 / 3)


def test_single_task_and_shape_errors():
    m = continual_metrics([[0.7]])
    assert m["ACC"] == pytest.approx(0.7) and math.isnan(m["BWT"]) and math.isnan(m["FWT"])
    with pytest.raises(ValueError):
        average_accuracy([[1, 2, 3]])
    with pytest.raises(ValueError):
        final_performance([[1, 0], [0, 1]], [1.0])
