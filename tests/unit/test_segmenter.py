"""Segmenter: torch and onnxruntime agree, top-k is well formed, sizes, hot swaps."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from clseg_core.learning.fast_scnn import build_model
from clseg_core.learning.segmenter import OnnxSegmenter, Segmenter, export_onnx


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _model(seed: int):
    torch.manual_seed(seed)
    model = build_model(41).eval()
    with torch.no_grad():  # spread the logits so that the test is not about near-ties of random weights
        head = model.classifier[-1]
        assert isinstance(head, torch.nn.Conv2d)
        head.weight.mul_(20.0)
    return model


@pytest.fixture(scope="module")
def image():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    img[:48] //= 3  # some structure: a dark top half
    return img


def _check_topk(labels, ids, probs, size, k=3):
    assert labels.shape == size and labels.dtype == np.uint8
    assert ids.shape == (k, *size) and ids.dtype == np.uint8
    assert probs.shape == (k, *size) and probs.dtype == np.float32
    np.testing.assert_array_equal(labels, ids[0])
    assert ids.min() >= 1 and ids.max() <= 40
    assert (np.diff(probs, axis=0) <= 0).all()  # sorted, most likely first
    assert (probs >= 0).all() and (probs.sum(axis=0) <= 1.0 + 1e-6).all()
    assert (ids[0] != ids[1]).all() and (ids[1] != ids[2]).all()


@pytest.mark.parametrize("size", [(96, 128), (57, 83)])  # the odd size exercises the internal padding
def test_torch_and_onnxruntime_agree(tmp_path, image, size):
    image = np.ascontiguousarray(image[: size[0], : size[1]])
    model = _model(0)
    torch_out = Segmenter(model, input_size=None).predict(image)
    onnx_out = OnnxSegmenter(export_onnx(model, tmp_path / "seg.onnx", image.shape[:2])).predict(image)
    for out in (torch_out, onnx_out):
        _check_topk(*out, size=image.shape[:2])
    agree = (torch_out[0] == onnx_out[0]).mean()
    assert agree > 0.999, agree
    same = torch_out[1] == onnx_out[1]
    np.testing.assert_allclose(torch_out[2][same], onnx_out[2][same], atol=1e-4)


def test_network_size_differs_from_image_size(image):
    model = _model(1)
    labels, ids, probs = Segmenter(model, input_size=(48, 64)).predict(image)
    _check_topk(labels, ids, probs, size=image.shape[:2])
    onnx_labels = OnnxSegmenter.from_model(model, (48, 64)).predict(image)[0]
    assert (labels == onnx_labels).mean() > 0.999
    # nearest upsampling by 2: every 2x2 block carries one network pixel
    assert (labels[::2, ::2] == labels[1::2, 1::2]).all()


def test_compact_top_k_is_predict_before_the_resize(image):
    """predict_compact keeps the top-k at output_scale x the network input; resized nearest it is
    exactly predict's, and its labels are predict's labels."""
    from clseg_core.learning.segmenter import resize_topk
    seg = Segmenter(_model(2), input_size=(48, 64), output_scale=0.25)
    labels, ids, probs = seg.predict(image)
    c_labels, c_ids, c_probs = seg.predict_compact(image)
    assert c_ids.shape == c_probs.shape == (3, 12, 16)
    np.testing.assert_array_equal(c_labels, labels)
    np.testing.assert_array_equal(resize_topk(c_ids, image.shape[:2]), ids)
    np.testing.assert_array_equal(resize_topk(c_probs, image.shape[:2]), probs)


def test_k_parameter_and_bad_input(image):
    seg = Segmenter(_model(0), k=5)
    labels, ids, probs = seg.predict(image)
    _check_topk(labels, ids, probs, size=image.shape[:2], k=5)
    with pytest.raises(ValueError):
        seg.predict(image.astype(np.float32))
    with pytest.raises(ValueError):
        seg.predict(image[..., 0])


def test_hot_swap(image):
    a, b = _model(0), _model(1)
    seg = Segmenter(a)
    before = seg.predict(image)[0]
    expected = Segmenter(b).predict(image)[0]
    seg.load_state_dict(b.state_dict())
    np.testing.assert_array_equal(seg.predict(image)[0], expected)
    bad = dict(build_model(20).state_dict())
    with pytest.raises(RuntimeError):
        seg.load_state_dict(bad)
    np.testing.assert_array_equal(seg.predict(image)[0], expected)  # old weights kept
    assert not np.array_equal(before, expected)
    onnx_seg = OnnxSegmenter.from_model(a, image.shape[:2])
    onnx_seg.load_state_dict(b.state_dict())
    assert (onnx_seg.predict(image)[0] == expected).mean() > 0.999
