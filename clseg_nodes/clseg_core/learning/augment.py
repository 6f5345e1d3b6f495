"""Training augmentations of the thesis (3.3, "DA-True"): colour jitter, random crop scaled back to
the training size, rotation and horizontal flip, applied jointly to an image and its label map.

Defaults follow the thesis code (JonasFrey96/ASL): jitter brightness/contrast/saturation 0.3,
hue 0.05, rotation uniform in +-10 degrees, flip with p = 0.5; the crop keeps 80-100 % of each
side (the thesis crops a fixed 1/1.2 window of an enlarged image).

Crop, rotation and flip are composed into one affine map and applied with a single
`cv2.warpAffine` per array: bilinear for the image, nearest for the label; pixels that come from
outside the source image are black in the image and 0 (unlabeled = ignored) in the label.
All randomness comes from the numpy Generator handed in, so a seed reproduces a sample exactly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

IGNORE_LABEL = 0


@dataclass(frozen=True)
class AugmentConfig:
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.05  # fraction of the hue circle, as torchvision's ColorJitter
    crop_scale: tuple[float, float] = (0.8, 1.0)  # kept fraction of each side
    max_rotation_deg: float = 10.0
    flip_p: float = 0.5


def color_jitter(image: np.ndarray, rng: np.random.Generator, brightness: float = 0.3, contrast: float = 0.3,
                 saturation: float = 0.3, hue: float = 0.05) -> np.ndarray:
    """torchvision-style ColorJitter on an H x W x 3 uint8 RGB image (fixed order: brightness,
    contrast, saturation, hue; factors uniform in [1 - x, 1 + x], hue shift in [-hue, hue])."""
    x: np.ndarray = image.astype(np.float32) * (1.0 / 255.0)
    gray_w = np.array([0.299, 0.587, 0.114], np.float32)
    if brightness > 0:
        x *= rng.uniform(1 - brightness, 1 + brightness)
        np.clip(x, 0.0, 1.0, out=x)
    if contrast > 0:
        c = rng.uniform(1 - contrast, 1 + contrast)
        mean = float((x @ gray_w).mean())
        x = np.clip((x - mean) * c + mean, 0.0, 1.0)
    if saturation > 0:
        s = rng.uniform(1 - saturation, 1 + saturation)
        gray = (x @ gray_w)[..., None]
        x = np.clip((x - gray) * s + gray, 0.0, 1.0)
    if hue > 0:
        shift = rng.uniform(-hue, hue) * 360.0
        hsv = cv2.cvtColor(x, cv2.COLOR_RGB2HSV)  # float input: H in [0, 360)
        hsv[..., 0] = np.mod(hsv[..., 0] + shift, 360.0)
        x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


def geometric_transform(height: int, width: int, rng: np.random.Generator, crop_scale: tuple[float, float] = (0.8, 1.0),
                        max_rotation_deg: float = 10.0, flip_p: float = 0.5) -> np.ndarray | None:
    """2 x 3 affine map from output to source pixel coordinates for a random crop (scaled back to
    the full size), rotation about the image centre and horizontal flip; None for the identity."""
    s = rng.uniform(*crop_scale) if crop_scale[0] < 1.0 else 1.0
    y0 = rng.uniform(0.0, height * (1 - s))
    x0 = rng.uniform(0.0, width * (1 - s))
    angle = math.radians(rng.uniform(-max_rotation_deg, max_rotation_deg)) if max_rotation_deg > 0 else 0.0
    flip = bool(rng.random() < flip_p)
    if s == 1.0 and angle == 0.0 and not flip:
        return None
    # output pixel -> (undo flip) -> crop window of the source (pixel centres) -> rotation about centre
    F = np.array([[-1.0, 0, width - 1], [0, 1, 0], [0, 0, 1]]) if flip else np.eye(3)
    C = np.array([[s, 0, x0 + 0.5 * s - 0.5], [0, s, y0 + 0.5 * s - 0.5], [0, 0, 1]])
    cx, cy = (width - 1) / 2, (height - 1) / 2
    ca, sa = math.cos(angle), math.sin(angle)
    R = np.array([[ca, -sa, cx - ca * cx + sa * cy], [sa, ca, cy - sa * cx - ca * cy], [0, 0, 1]])
    return (R @ C @ F)[:2]


def warp_pair(image: np.ndarray, label: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Apply an output->source affine map to an image (bilinear, black outside) and its label
    (nearest, IGNORE_LABEL outside)."""
    h, w = label.shape[:2]
    img = cv2.warpAffine(image, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    lab = cv2.warpAffine(label, M, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=IGNORE_LABEL)
    return img, lab


class Augmenter:
    """Random joint augmentation of (image H x W x 3 uint8 RGB, label H x W uint8); the output
    has the input's size. `reseed` restarts the random stream (e.g. per epoch, for resumable runs)."""

    def __init__(self, config: AugmentConfig = AugmentConfig(), seed: int | np.random.SeedSequence | None = 0) -> None:
        self.config = config
        self.rng = np.random.default_rng(seed)

    def reseed(self, seed: int | np.random.SeedSequence | list[int]) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, image: np.ndarray, label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if image.shape[:2] != label.shape[:2]:
            raise ValueError(f"image {image.shape[:2]} and label {label.shape[:2]} sizes differ")
        c = self.config
        image = color_jitter(image, self.rng, c.brightness, c.contrast, c.saturation, c.hue)
        M = geometric_transform(label.shape[0], label.shape[1], self.rng, c.crop_scale, c.max_rotation_deg, c.flip_p)
        if M is None:
            return image, label
        return warp_pair(image, label, M)
