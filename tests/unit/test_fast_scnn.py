"""Fast-SCNN: size, shapes for any input size, pyramid pooling, class 0 never predicted."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from clseg_core.learning.fast_scnn import ARCHITECTURE, adaptive_avg_pool, build_model, parameter_count
from clseg_core.learning.segmenter import Segmenter


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(41).eval()


def test_parameter_count(model):
    n = parameter_count(model)
    assert ARCHITECTURE == "fast_scnn"
    assert 1_000_000 <= n <= 1_300_000, n


@pytest.mark.parametrize("size", [(240, 320), (480, 640), (97, 131), (8, 8), (1, 1)])
def test_output_matches_input_size(model, size):
    with torch.inference_mode():
        y = model(torch.randn(1, 3, *size))
    assert y.shape == (1, 41, *size)
    assert torch.isfinite(y).all()


def test_output_size_argument_and_features(model):
    with torch.inference_mode():
        x = torch.randn(2, 3, 120, 160)
        assert model(x, output_size=(240, 320)).shape == (2, 41, 240, 320)
        assert model.features(x).shape == (2, 128, 15, 20)
        higher, lower = model.encode(x)
        assert higher.shape == (2, 64, 15, 20) and lower.shape == (2, 128, 4, 5)


def test_training_mode_small_batch():
    model = build_model(41).train()
    y = model(torch.randn(2, 3, 33, 47))
    y.mean().backward()
    assert y.shape == (2, 41, 33, 47)


@pytest.mark.parametrize("hw", [(8, 10), (4, 5), (2, 3), (1, 1), (13, 17)])
def test_pyramid_pooling_is_adaptive_avg_pool(hw):
    x = torch.randn(2, 4, *hw)
    for bins in (1, 2, 3, 6):
        assert torch.allclose(adaptive_avg_pool(x, bins), F.adaptive_avg_pool2d(x, bins), atol=1e-6)


def test_unlabeled_never_predicted():
    model = build_model(41).eval()
    with torch.no_grad():  # make class 0 by far the strongest logit everywhere
        model.classifier[-1].bias[0] = 1e4
    image = np.random.default_rng(0).integers(0, 256, (60, 80, 3), dtype=np.uint8)
    labels, ids, probs = Segmenter(model).predict(image)
    assert labels.min() >= 1 and ids.min() >= 1
    assert np.isfinite(probs).all()
