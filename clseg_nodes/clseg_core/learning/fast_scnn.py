"""Fast-SCNN (Poudel et al. 2019, arXiv:1902.04502), the segmentation network of the thesis (2.2.2).

Layout (channels, stride w.r.t. the input):

    learning to downsample   conv3x3/2 (32) -> DSConv/2 (48) -> DSConv/2 (64)          1/8   "higher-res"
    global feature extractor bottlenecks 64 (x3, /2), 96 (x3, /2), 128 (x3, /1), PPM   1/32  "lower-res"
    feature fusion           upsample lower-res, depthwise conv + 1x1, add 1x1(higher) 1/8   "fused", 128 ch
    classifier               2 DSConv + 1x1 conv -> num_classes                        1/8
    bilinear upsampling to the requested output size

Any input size works: the input is zero-padded (in normalised space, i.e. with the ImageNet mean
colour) at the bottom/right to a multiple of 8, so that the 1/8 feature grid maps onto the input
with an exact factor 8; the padding is cropped from the output again. The deeper 1/16 and 1/32
maps use ceil sizes and are resized to the 1/8 grid by size. Pyramid pooling is exact adaptive
average pooling written as two small matrix products, which works for maps smaller than the
6x6 bins and exports to ONNX (the TorchScript exporter refuses adaptive pooling with
non-divisible sizes).

For latent replay (thesis 3.4.6): `encode` returns the pre-fusion maps, `fuse` the fused
features, `features` both steps at once, and `head` the 1/8 logits of fused features.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from clseg_core.common.nyu40 import NUM_CLASSES

ARCHITECTURE = "fast_scnn"
STRIDE = 8  # the classifier works on the 1/8 grid
PPM_BINS = (1, 2, 3, 6)


def _conv_bn_relu(cin: int, cout: int, kernel: int = 1, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, kernel, stride, kernel // 2, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _ds_conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    """Depthwise-separable conv: depthwise 3x3 (+BN, ReLU), then pointwise 1x1 (+BN, ReLU)."""
    return nn.Sequential(nn.Conv2d(cin, cin, 3, stride, 1, groups=cin, bias=False), nn.BatchNorm2d(cin),
                         nn.ReLU(inplace=True), _conv_bn_relu(cin, cout, 1))


class Bottleneck(nn.Module):
    """MobileNetV2 inverted residual: 1x1 expand (t), depthwise 3x3, linear 1x1 projection."""

    def __init__(self, cin: int, cout: int, stride: int, t: int = 6) -> None:
        super().__init__()
        hidden = cin * t
        self.residual = stride == 1 and cin == cout
        self.block = nn.Sequential(
            _conv_bn_relu(cin, hidden, 1),
            nn.Conv2d(hidden, hidden, 3, stride, 1, groups=hidden, bias=False), nn.BatchNorm2d(hidden),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, cout, 1, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.block(x)
        return x + y if self.residual else y


def _pool_matrix(n: int, bins: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """bins x n matrix whose rows average the cells of torch's adaptive average pooling
    (bin i covers [floor(i n / bins), ceil((i + 1) n / bins)))."""
    m = torch.zeros(bins, n, dtype=dtype, device=device)
    for i in range(bins):
        start, end = (i * n) // bins, math.ceil((i + 1) * n / bins)
        m[i, start:end] = 1.0 / (end - start)
    return m


def adaptive_avg_pool(x: torch.Tensor, bins: int) -> torch.Tensor:
    """Exactly F.adaptive_avg_pool2d(x, bins), as P_h @ x @ P_w^T (ONNX-exportable for any size)."""
    h, w = x.shape[-2:]
    ph = _pool_matrix(int(h), bins, x.dtype, x.device)
    pw = _pool_matrix(int(w), bins, x.dtype, x.device)
    return torch.matmul(torch.matmul(ph, x), pw.t())


class PyramidPooling(nn.Module):
    """PSPNet pyramid pooling: pool to 1, 2, 3, 6 bins, 1x1 conv to C/4 each, upsample, concat, 1x1."""

    def __init__(self, channels: int, cout: int) -> None:
        super().__init__()
        self.stages = nn.ModuleList(_conv_bn_relu(channels, channels // 4, 1) for _ in PPM_BINS)
        self.out = _conv_bn_relu(channels * 2, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        feats = [x]
        for bins, stage in zip(PPM_BINS, self.stages):
            feats.append(F.interpolate(stage(adaptive_avg_pool(x, bins)), size=size, mode="bilinear",
                                       align_corners=False))
        return self.out(torch.cat(feats, dim=1))


class FeatureFusion(nn.Module):
    """Adds the upsampled low-resolution branch (depthwise conv + 1x1) to the 1x1-projected 1/8 branch."""

    def __init__(self, higher: int = 64, lower: int = 128, cout: int = 128) -> None:
        super().__init__()
        self.dwconv = nn.Sequential(nn.Conv2d(lower, cout, 3, 1, 1, groups=lower, bias=False),
                                    nn.BatchNorm2d(cout), nn.ReLU(inplace=True))
        self.lower_proj = nn.Sequential(nn.Conv2d(cout, cout, 1), nn.BatchNorm2d(cout))
        self.higher_proj = nn.Sequential(nn.Conv2d(higher, cout, 1), nn.BatchNorm2d(cout))

    def forward(self, higher: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:
        lower = F.interpolate(lower, size=higher.shape[-2:], mode="bilinear", align_corners=False)
        return F.relu(self.higher_proj(higher) + self.lower_proj(self.dwconv(lower)))


def upsample_logits(logits8: torch.Tensor, input_size: tuple[int, int],
                    output_size: tuple[int, int] | None = None) -> torch.Tensor:
    """Bilinear upsampling of 1/8-grid logits of an (unpadded) input of `input_size` to `output_size`.

    A single interpolation whose scale is exactly 8 * output / input maps every output pixel
    centre onto the input position it covers; rows/columns that belong to the padding are cropped
    afterwards. So an output size other than the input size (e.g. the camera size while the network
    runs smaller) costs no second resize.
    """
    h, w = input_size
    oh, ow = output_size if output_size is not None else input_size
    ph, pw = int(logits8.shape[-2]) * STRIDE, int(logits8.shape[-1]) * STRIDE
    if (ph, pw) == (h, w):
        # no padding: resizing by size uses the same scale (in / out) and needs no crop
        return F.interpolate(logits8, size=(oh, ow), mode="bilinear", align_corners=False)
    if (oh, ow) == (h, w):
        # padded input, output at the input size: exact factor 8 to the padded size, then crop
        return F.interpolate(logits8, size=(ph, pw), mode="bilinear", align_corners=False)[..., :oh, :ow]
    # The 1e-6 margin keeps floor(in * scale) >= the wanted size despite rounding; it moves
    # sample positions by less than 1e-3 pixel.
    scale = (STRIDE * oh / h * (1 + 1e-6), STRIDE * ow / w * (1 + 1e-6))
    up = F.interpolate(logits8, scale_factor=scale, mode="bilinear", align_corners=False,
                       recompute_scale_factor=False)
    return up[..., :oh, :ow]


class FastSCNN(nn.Module):
    """Fast-SCNN; `forward(x)` returns logits (N x num_classes x H x W) for a normalised input x."""

    def __init__(self, num_classes: int = NUM_CLASSES) -> None:
        super().__init__()
        self.num_classes = num_classes
        # learning to downsample (1/8)
        self.downsample = nn.Sequential(_conv_bn_relu(3, 32, 3, 2), _ds_conv(32, 48, 2), _ds_conv(48, 64, 2))
        # global feature extractor (1/32)
        blocks: list[nn.Module] = []
        for cin, cout, stride in ((64, 64, 2), (64, 96, 2), (96, 128, 1)):
            blocks += [Bottleneck(cin, cout, stride), Bottleneck(cout, cout, 1), Bottleneck(cout, cout, 1)]
        self.global_features = nn.Sequential(*blocks, PyramidPooling(128, 128))
        self.fusion = FeatureFusion(64, 128, 128)
        self.classifier = nn.Sequential(_ds_conv(128, 128), _ds_conv(128, 128), nn.Dropout(0.1),
                                        nn.Conv2d(128, num_classes, 1))

    @staticmethod
    def _pad(x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        ph, pw = (-int(h)) % STRIDE, (-int(w)) % STRIDE
        return F.pad(x, (0, pw, 0, ph)) if ph or pw else x

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-fusion features of a normalised input: (64-ch 1/8 map, 128-ch 1/32 map)."""
        higher = self.downsample(self._pad(x))
        return higher, self.global_features(higher)

    def fuse(self, higher: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:
        """Fused 128-channel 1/8 features from the pre-fusion maps."""
        return self.fusion(higher, lower)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Fused features (N x 128 x ceil(H/8) x ceil(W/8)), the latent-replay 'Fusion' level."""
        return self.fuse(*self.encode(x))

    def head(self, fused: torch.Tensor) -> torch.Tensor:
        """Logits on the 1/8 grid."""
        return self.classifier(fused)

    def forward(self, x: torch.Tensor, output_size: tuple[int, int] | None = None) -> torch.Tensor:
        """Logits at `output_size` (default: the input size)."""
        size = (int(x.shape[-2]), int(x.shape[-1]))
        return upsample_logits(self.head(self.features(x)), size, output_size)


def build_model(num_classes: int = NUM_CLASSES) -> FastSCNN:
    """A freshly initialised Fast-SCNN (Kaiming-normal convs, BN weight 1 / bias 0)."""
    model = FastSCNN(num_classes)
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
    return model


def parameter_count(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
