"""The thesis' 2D refinements of a label image (chapter 4.2-4.3), applied to the map's ray-cast
pseudo labels: SLIC superpixel voting, dense CRF, two-view optical-flow fusion.

Every function takes the colour image (H x W x 3 uint8 RGB) and top-k label evidence (k x H x W
class ids and probabilities; probability 0 = no evidence, e.g. a ray that hit nothing) and returns
the refined top-k in the same form (rank 0 = the label, its probability = the confidence), 0 / 0.0
where there was no evidence. They are
options of the pseudo-label node (`refine_2d`); `./clseg bench pseudo_labels --refine-2d ...`
measures each against the plain ray cast.

Libraries: scikit-image's SLIC, OpenCV's DIS optical flow, pydensecrf2 (Krähenbühl & Koltun's
dense CRF) when it is installed.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

METHODS = ("slic", "flow", "crf")
CHOICES = METHODS + ("slic+crf",)   # what the pseudo-label node offers: one method, or SLIC, then the CRF


@dataclass(frozen=True)
class Refine2dConfig:
    slic_segments: int = 200      # the thesis: 100-200 superpixels suffice
    slic_compactness: float = 10.0
    slic_sigma: float = 1.0       # Gaussian pre-smoothing (px). Without it sensor noise on a dark image
                                  # breaks SLIC's clusters into specks that its connectivity step merges
                                  # into one superpixel (a 'tune_night' room: 6 superpixels, 58.9 % instead
                                  # of 80.7 %); chosen on bags/report/tune + tune_night
    crf_iterations: int = 5
    crf_gauss_sxy: float = 1.0    # thesis 4.2 (after DeepLab): smoothness kernel of 1 px
    crf_bilateral_sxy: float = 67.0  # and a bilateral kernel of 67 px, 3 colour levels
    crf_bilateral_srgb: float = 3.0
    crf_compat: float = 12.0      # weight of both kernels. The thesis' 3 is 0.2 below on the tune rooms
                                  # (tune + tune_night, every room up by 0.1-0.5: compat 2 / 3 / 5 / 8 / 12
                                  # 83.06 / 83.17 / 83.27 / 83.34 / 83.39); see docs/pseudo_labels.md
    crf_evidence_confidence: bool = True  # report the input's probability of the CRF's classes, not the CRF's
                                          # marginals (see dense_crf)
    flow_weight: float = 1.0      # weight of the previous frame's warped evidence
    flow_consistency_px: float = 1.0  # forward-backward check: a warp is used only where the flow
                                      # back from the previous frame returns within this many pixels


def _scores(ids: np.ndarray, probs: np.ndarray, num_classes: int) -> np.ndarray:
    """k x H x W top-k -> H x W x C evidence (sum of the probabilities per class)."""
    k, h, w = ids.shape
    out = np.zeros((h * w, num_classes), np.float32)
    flat = np.arange(h * w)
    for r in range(k):
        np.add.at(out, (flat, ids[r].reshape(-1).astype(np.int64)), probs[r].reshape(-1))
    out[:, 0] = 0.0  # class 0 = unlabeled is never a label
    return out.reshape(h, w, num_classes)


def _topk(scores: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """... x C evidence -> (k x ... ids, k x ... probabilities), normalised over the classes; 0 / 0.0
    where there is none."""
    total = scores.sum(axis=-1, keepdims=True)
    p = np.where(total > 0, scores / np.maximum(total, 1e-12), 0.0)
    order = np.argsort(-p, axis=-1, kind="stable")[..., :k]
    probs = np.take_along_axis(p, order, axis=-1)
    ids = np.where(probs > 0, order, 0)
    return np.moveaxis(ids, -1, 0).astype(np.uint8), np.moveaxis(probs, -1, 0).astype(np.float32)


def slic_vote(color: np.ndarray, ids: np.ndarray, probs: np.ndarray, num_classes: int,
              cfg: Refine2dConfig = Refine2dConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Soft vote per SLIC superpixel (thesis 'SLIC-S'): every pixel of a superpixel gets the
    superpixel's pooled distribution (its label: the class with the most probability mass in it)."""
    from skimage.segmentation import slic
    seg = slic(color, n_segments=cfg.slic_segments, compactness=cfg.slic_compactness, sigma=cfg.slic_sigma,
               start_label=0, channel_axis=-1)
    scores = _scores(ids, probs, num_classes).reshape(-1, num_classes)
    n = int(seg.max()) + 1
    per_segment = np.zeros((n, num_classes), np.float32)
    np.add.at(per_segment, seg.reshape(-1), scores)
    seg_ids, seg_probs = _topk(per_segment, len(ids))
    hit = scores.sum(axis=1).reshape(seg.shape) > 0  # no evidence stays unlabeled (sky, holes)
    return (np.where(hit[None], seg_ids[:, seg], 0).astype(np.uint8),
            np.where(hit[None], seg_probs[:, seg], 0.0).astype(np.float32))


def flow_fuse(prev_color: np.ndarray, prev_ids: np.ndarray, prev_probs: np.ndarray, color: np.ndarray,
              ids: np.ndarray, probs: np.ndarray, num_classes: int,
              cfg: Refine2dConfig = Refine2dConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Two-view fusion (thesis 4.3, horizon 2): the previous frame's evidence is warped into this
    frame with DIS optical flow (this frame -> previous, so every pixel looks up where it came
    from) and added to this frame's, where the flow is consistent both ways (forward-backward
    check: occlusions and wrong matches fail it)."""
    g0 = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    g1 = cv2.cvtColor(prev_color, cv2.COLOR_RGB2GRAY)
    dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    flow = dis.calc(g0, g1, None)  # type: ignore[call-overload]  # cv2 stub: flow=None (allocated) is accepted
    back = dis.calc(g1, g0, None)  # type: ignore[call-overload]  # cv2 stub: flow=None (allocated) is accepted
    h, w = g0.shape
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    mx, my = xs + flow[..., 0], ys + flow[..., 1]
    returned = cv2.remap(back, mx, my, cv2.INTER_LINEAR)
    error = np.hypot(flow[..., 0] + returned[..., 0], flow[..., 1] + returned[..., 1])
    inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1) & (error <= cfg.flow_consistency_px)
    warped_ids = np.stack([cv2.remap(prev_ids[r], mx, my, cv2.INTER_NEAREST) for r in range(len(prev_ids))])
    warped_probs = np.stack([cv2.remap(prev_probs[r], mx, my, cv2.INTER_NEAREST) for r in range(len(prev_probs))])
    warped_probs = np.where(inside[None], warped_probs, 0.0) * cfg.flow_weight
    own = _scores(ids, probs, num_classes)
    scores = own + _scores(warped_ids, warped_probs.astype(np.float32), num_classes)
    out_ids, out_probs = _topk(scores, len(ids))
    hit = own.sum(axis=-1) > 0  # only where this frame has evidence: the map's coverage, not the flow's
    return np.where(hit[None], out_ids, 0).astype(np.uint8), np.where(hit[None], out_probs, 0.0).astype(np.float32)


def refine(method: str, color: np.ndarray, ids: np.ndarray, probs: np.ndarray, num_classes: int,
           previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
           cfg: Refine2dConfig = Refine2dConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Apply one method; `previous` = (colour, ids, probs) of the frame before, for 'flow' (without
    one the evidence is returned as it is)."""
    if method == "slic":
        return slic_vote(color, ids, probs, num_classes, cfg)
    if method == "crf":
        return dense_crf(color, ids, probs, num_classes, cfg)
    if method == "flow":
        if previous is None or previous[0].shape != color.shape:
            return ids, probs
        return flow_fuse(*previous, color, ids, probs, num_classes, cfg)
    raise ValueError(f"unknown 2D refinement '{method}'; known: {', '.join(METHODS)}")


def apply(spec: str, color: np.ndarray, ids: np.ndarray, probs: np.ndarray, num_classes: int,
          previous: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
          cfg: Refine2dConfig = Refine2dConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Apply `spec`, one method or several joined by '+' (each to the result of the one before), to one
    frame of a sequence. `previous` holds, per method, what it was given for the frame before (flow's
    partner); it is updated in place, so pass the same dict for consecutive frames."""
    for method in spec.split("+"):
        before = previous.get(method)
        previous[method] = (color, ids, probs)
        ids, probs = refine(method, color, ids, probs, num_classes, previous=before, cfg=cfg)
    return ids, probs


def crf_available() -> bool:
    try:
        import pydensecrf.densecrf  # noqa: F401
    except ImportError:
        return False
    return True


def dense_crf(color: np.ndarray, ids: np.ndarray, probs: np.ndarray, num_classes: int,
              cfg: Refine2dConfig = Refine2dConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Dense CRF (Krähenbühl & Koltun 2011) with the top-k as unary term, mean-field inference: the
    classes ranked by the CRF's marginals; their probabilities are the input evidence's for those
    classes (``crf_evidence_confidence``, the default; 0 for a class the pixel had no evidence for),
    so not necessarily descending, or the marginals themselves."""
    if not crf_available():
        raise RuntimeError("dense CRF needs pydensecrf2 (`pip install pydensecrf2`: it builds from source and "
                           "needs a C++ compiler); refine_2d 'slic' and 'flow' need nothing more")
    import pydensecrf.densecrf as dcrf
    h, w = color.shape[:2]
    scores = _scores(ids, probs, num_classes)
    hit = scores.sum(axis=-1) > 0
    # The CRF runs over the classes with evidence somewhere in the image only (typically 5-15 of 40):
    # mean-field's cost grows with the label count, and a class with no evidence anywhere has the same
    # low unary at every pixel and no neighbour to pull it up, so leaving it out changes no label.
    active = np.flatnonzero(scores.reshape(-1, num_classes).max(axis=0) > 0)
    out = np.zeros((h, w, num_classes), np.float32)
    if len(active) == 0:
        return np.zeros_like(ids), np.zeros_like(probs)
    if len(active) > 1:
        # unary: -log of the evidence, smoothed so that classes outside a pixel's top-k are possible but
        # unlikely (normalised over all C - 1 classes, as if the absent ones were there)
        p = scores[..., active] + 1e-3
        p /= scores[..., 1:].sum(axis=-1, keepdims=True) + 1e-3 * (num_classes - 1)
        crf = dcrf.DenseCRF2D(w, h, len(active))
        crf.setUnaryEnergy(np.ascontiguousarray(-np.log(p).reshape(-1, len(active)).T, np.float32))
        crf.addPairwiseGaussian(sxy=cfg.crf_gauss_sxy, compat=cfg.crf_compat)
        crf.addPairwiseBilateral(sxy=cfg.crf_bilateral_sxy, srgb=cfg.crf_bilateral_srgb,
                                 rgbim=np.ascontiguousarray(color), compat=cfg.crf_compat)
        q = np.asarray(crf.inference(cfg.crf_iterations), np.float32).reshape(len(active), h, w)
        out[..., active] = q.transpose(1, 2, 0)
    else:
        out[..., active] = 1.0
    out_ids, out_probs = _topk(out, len(ids))
    if cfg.crf_evidence_confidence:
        # The CRF decides the classes, the map's evidence their confidence. Mean-field marginals are
        # near 1 almost everywhere (tune rooms: 98 % of the pixels >= 0.7, 85 % of them right, against
        # 77 % / 91 % for the map's own probabilities), so a confidence threshold downstream (the
        # trainer's min_confidence) would stop filtering. With the evidence it keeps its meaning: a
        # pixel the CRF moved to a class the map gave little support has low confidence.
        # (as given, not renormalised over the top-k: a top-3 that holds 0.9 of the mass keeps 0.6 at 0.6)
        ranked = np.moveaxis(out_ids, 0, -1).astype(np.int64)
        evidence = np.take_along_axis(scores, ranked, axis=-1)
        out_probs = np.where(np.moveaxis(out_ids, 0, -1) > 0, evidence, 0.0)
        out_probs = np.moveaxis(out_probs, -1, 0).astype(np.float32)
        out_ids[1:] = np.where(out_probs[1:] > 0, out_ids[1:], 0)   # runners-up without evidence: none
    return np.where(hit[None], out_ids, 0).astype(np.uint8), np.where(hit[None], out_probs, 0.0).astype(np.float32)
