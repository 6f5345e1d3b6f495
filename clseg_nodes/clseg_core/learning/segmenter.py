"""Segmentation inference without ROS: pre-processing, the network, top-k class probabilities.

Pipeline of `predict(color)` (both backends run the same graph, `SegmentationGraph`):

1. resize the RGB image to the network input size with OpenCV (area filter when shrinking,
   bilinear when enlarging; the same `resize_image` prepares training images);
2. in the graph: uint8 NHWC -> float NCHW with ImageNet mean/std, Fast-SCNN logits at the network
   input size, the "unlabeled" logit (class 0) dropped so that class 0 is never predicted, top-k
   logits, and their probabilities exp(v_j - v_1) / sum_c exp(l_c - v_1) (a softmax over the 40
   labelled classes, computed only for the k winners);
3. when the image size differs from the network input size, the k id maps and probability maps are
   resized back with nearest neighbour, so that each pixel keeps a consistent (id, probability)
   list from one network pixel.

Why top-k at the network resolution and nearest resizing instead of resizing the 41-channel logits
to the image size first: on one CPU thread the per-pixel top-k over 40 classes costs more than the
network itself (torch.topk about 30 ms at 240x320), and it grows with the pixel count; resizing k
maps afterwards costs about 1 ms. With `input_size=None` the network runs at the image size and
nothing is resized.
"""
from __future__ import annotations

import copy
import io
import os
import threading
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEFAULT_K = 3


def normalize(images: torch.Tensor) -> torch.Tensor:
    """uint8 N x H x W x 3 RGB -> float32 N x 3 x H x W, (x / 255 - mean) / std."""
    x = images.permute(0, 3, 1, 2).to(torch.float32)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)
    return x * (1.0 / (255.0 * std)) - mean / std


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an H x W x 3 uint8 image to size (h, w): area filter when shrinking, else bilinear."""
    h, w = size
    if image.shape[:2] == (h, w):
        return image
    shrink = h <= image.shape[0] and w <= image.shape[1]
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def resize_labels(labels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of an H x W (or H x W x k) label/id map to size (h, w)."""
    h, w = size
    if labels.shape[:2] == (h, w):
        return labels
    return cv2.resize(labels, (w, h), interpolation=cv2.INTER_NEAREST)


def resize_topk(maps: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of k x H x W top-k maps (ids or probabilities) to k x h x w; one
    cv2 call for all k maps (as H x W x k)."""
    if maps.shape[1:] == tuple(size):
        return maps
    return np.ascontiguousarray(resize_labels(maps.transpose(1, 2, 0), size).reshape(*size, -1).transpose(2, 0, 1))


def topk_classes(logits: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Top-k class ids (int64, 1..C-1) and softmax probabilities over classes 1..C-1 of N x C x H x W
    logits; class 0 (unlabeled) is excluded, so it is never predicted. Probabilities are sorted
    descending and their sum is <= 1."""
    labelled = logits[:, 1:]
    top, idx = torch.topk(labelled, k, dim=1)
    best = top[:, :1]
    # Normalising by the top-1 logit keeps exp() from overflowing and the k shares <= 1.
    denom = torch.exp(labelled - best).sum(dim=1, keepdim=True)
    probs = torch.exp(top - best) / denom
    probs = probs / probs.sum(dim=1, keepdim=True).clamp(min=1.0)  # float rounding
    return idx + 1, probs


class SegmentationGraph(nn.Module):
    """The inference graph both backends run: uint8 1 x h x w x 3 RGB -> (k x h x w uint8 class ids,
    k x h x w float32 probabilities)."""

    def __init__(self, model: nn.Module, k: int = DEFAULT_K, output_scale: float = 1.0) -> None:
        super().__init__()
        if not 0.0 < output_scale <= 1.0:
            raise ValueError(f"output_scale must be in (0, 1], not {output_scale}")
        self.output_scale = output_scale
        num_classes = int(getattr(model, "num_classes", 0))
        if num_classes and not 1 <= k < num_classes:
            raise ValueError(f"k must be between 1 and {num_classes - 1}, not {k}")
        if num_classes > 256:
            raise ValueError("class ids are returned as uint8; at most 256 classes are supported")
        self.model = model
        self.k = k
        self.eval()  # inference only (an exporter restores this mode afterwards, not train mode)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # output_scale < 1: the logits are upsampled from the network's 1/8 resolution only to this
        # fraction of the input, where the per-pixel top-k (the costliest step on a CPU) is cheaper.
        out = None
        if self.output_scale < 1.0:
            h, w = int(image.shape[1]), int(image.shape[2])  # constants in a traced (fixed-size) export
            out = (max(1, int(h * self.output_scale + 0.5)), max(1, int(w * self.output_scale + 0.5)))
        ids, probs = topk_classes(self.model(normalize(image), output_size=out), self.k)
        return ids[0].to(torch.uint8), probs[0]


def _check_image(color: np.ndarray) -> None:
    if not isinstance(color, np.ndarray) or color.dtype != np.uint8 or color.ndim != 3 or color.shape[2] != 3:
        shape = getattr(color, "shape", None)
        dtype = getattr(color, "dtype", type(color).__name__)
        raise ValueError(f"predict expects an H x W x 3 uint8 RGB image, got shape {shape} dtype {dtype}")


class _Backend:
    """Shared pre/post-processing; subclasses run the graph on a network-size uint8 image."""

    input_size: tuple[int, int] | None
    k: int

    def _run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def predict(self, color: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Segment one H x W x 3 uint8 RGB image.

        Returns (labels H x W uint8, top-k ids k x H x W uint8, top-k probabilities k x H x W
        float32), at the image's own size; labels == ids[0]; ids are in 1..40 (never 0).
        """
        labels, ids, probs = self.predict_compact(color)
        size = labels.shape
        return labels, resize_topk(ids, size), resize_topk(probs, size)

    def predict_compact(self, color: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Like `predict`, but the top-k ids and probabilities stay at the resolution they were
        computed at (output_scale x the network input, e.g. 80 x 60); only the labels are resized
        to the image. Resizing the k maps nearest to H x W (`resize_topk`) gives `predict`'s."""
        _check_image(color)
        size = color.shape[:2]
        net_size = self.input_size or size
        ids, probs = self._run(np.ascontiguousarray(resize_image(color, net_size)))
        return np.array(resize_labels(ids[0], size)), ids, probs


class Segmenter(_Backend):
    """Torch backend. `input_size` (h, w) is the network input; None runs at each image's size.

    The Segmenter works on its own copy of `model` (in eval mode), so a trainer can keep
    training the original. `threads` sets torch's intra-op thread count for the whole process
    (torch has one pool). `load_state_dict` swaps weights between two predictions: the new weights
    are loaded into a copy of the network, which replaces the old one only when loading succeeded,
    so a refused or partial state dict never leaves a half-updated network.
    """

    def __init__(self, model: nn.Module, input_size: tuple[int, int] | None = None, device: str = "cpu",
                 threads: int | None = 1, k: int = DEFAULT_K, output_scale: float = 1.0) -> None:
        if threads is not None:
            torch.set_num_threads(threads)
        self.device = torch.device(device)
        self.input_size = (input_size[0], input_size[1]) if input_size is not None else None
        self.k = k
        self._lock = threading.Lock()
        self.output_scale = output_scale
        self._graph = SegmentationGraph(copy.deepcopy(model).to(self.device).eval(), k, output_scale)

    @property
    def model(self) -> nn.Module:
        return self._graph.model

    def _run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            graph = self._graph
        with torch.inference_mode():
            ids, probs = graph(torch.from_numpy(image)[None].to(self.device))
        return ids.cpu().numpy(), probs.cpu().numpy()

    def load_state_dict(self, state_dict: Mapping[str, torch.Tensor]) -> None:
        """Replace the weights (strict: same keys and shapes); raises and keeps the old weights
        when the state dict does not fit. Tensors of another float dtype (fp16) are cast."""
        new_model = copy.deepcopy(self._graph.model)
        new_model.load_state_dict(state_dict, strict=True)
        new_model.eval()
        graph = SegmentationGraph(new_model, self.k, self.output_scale)
        with self._lock:
            self._graph = graph


def _export(model: nn.Module, f, input_size: Sequence[int], k: int, opset: int, output_scale: float = 1.0) -> None:
    graph = SegmentationGraph(copy.deepcopy(model).cpu().eval(), k, output_scale)
    dummy = torch.zeros(1, input_size[0], input_size[1], 3, dtype=torch.uint8)
    with warnings.catch_warnings():
        # The TorchScript exporter warns about shape-dependent Python values (traced as constants,
        # which is what a fixed-size export wants) and about its own deprecation.
        warnings.simplefilter("ignore")
        # dynamo=False: the default torch.export-based exporter needs onnxscript, not installed.
        torch.onnx.export(graph, (dummy,), f, dynamo=False, opset_version=opset, input_names=["image"],
                          output_names=["class_ids", "probabilities"], do_constant_folding=True)


def export_onnx(model: nn.Module, path: Path, input_size: tuple[int, int], k: int = DEFAULT_K,
                opset: int = 17) -> Path:
    """Export the inference graph (normalisation, network, top-k) for a fixed input size (h, w):
    input "image" uint8 1 x h x w x 3 RGB; outputs "class_ids" uint8 k x h x w and
    "probabilities" float32 k x h x w. Written atomically."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    _export(model, str(tmp), tuple(input_size), k, opset)
    os.replace(tmp, path)
    return path


class OnnxSegmenter(_Backend):
    """onnxruntime backend with the same `predict` as `Segmenter`.

    `model` is an .onnx file written by `export_onnx` or its bytes; the network input size is the
    graph's. `from_model` exports a torch model in memory and keeps it, so that `load_state_dict`
    can hot-swap weights (by re-exporting, about a second).
    """

    input_size: tuple[int, int]     # the graph's, always known

    def __init__(self, model: Path | str | bytes, threads: int = 1) -> None:
        import onnxruntime as ort  # only this backend needs it

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self._threads = threads
        source = model if isinstance(model, bytes) else str(model)
        self._session = ort.InferenceSession(source, opts, providers=["CPUExecutionProvider"])
        inp = self._session.get_inputs()[0]
        shape = inp.shape
        if len(shape) != 4 or not all(isinstance(s, int) for s in shape[1:3]) or shape[3] != 3:
            raise ValueError(f"{model if not isinstance(model, bytes) else 'ONNX model'}: input '{inp.name}' "
                             f"has shape {shape}; expected 1 x h x w x 3 uint8 (written by export_onnx)")
        self._input_name = inp.name
        self.input_size = (int(shape[1]), int(shape[2]))
        self.k = int(self._session.get_outputs()[0].shape[0])
        self._torch_model: nn.Module | None = None
        self._opset = 17
        self._output_scale = 1.0

    @classmethod
    def from_model(cls, model: nn.Module, input_size: tuple[int, int], k: int = DEFAULT_K, threads: int = 1,
                   opset: int = 17, output_scale: float = 1.0) -> "OnnxSegmenter":
        """Export `model` in memory for `input_size` (h, w) and open it; keeps the model for hot swaps."""
        buf = io.BytesIO()
        _export(model, buf, tuple(input_size), k, opset, output_scale)
        seg = cls(buf.getvalue(), threads)
        seg._torch_model = copy.deepcopy(model).cpu().eval()
        seg._opset = opset
        seg._output_scale = output_scale
        return seg

    def _run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ids, probs = self._session.run(None, {self._input_name: image[None]})
        return ids, probs

    def load_state_dict(self, state_dict: Mapping[str, torch.Tensor]) -> None:
        """Re-export with new weights and swap the session (only for `from_model` instances)."""
        if self._torch_model is None:
            raise RuntimeError("this OnnxSegmenter was opened from an .onnx file; hot swaps need the torch "
                               "model: create it with OnnxSegmenter.from_model(model, input_size)")
        new_model = copy.deepcopy(self._torch_model)
        new_model.load_state_dict(state_dict, strict=True)
        fresh = OnnxSegmenter.from_model(new_model, self.input_size, self.k, self._threads, self._opset,
                                         self._output_scale)
        self._session, self._torch_model = fresh._session, fresh._torch_model
