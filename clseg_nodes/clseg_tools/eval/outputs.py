"""What an evaluation run recorded (OUT/outputs), read back as typed messages; the label-free report
for recordings without ground truth; and the example picture.

Label-free figures (a user's own robot recording has no ground truth): pseudo-label coverage,
agreement of the network with the pseudo labels, the map's ray-cast depth against the frame's
measured depth (online labels), ray-cast time, and the map's size, memory and integration time from
the mapper's /diagnostics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from clseg_core.io.bag_io import image_array, open_reader, read_frames, stamp_of, typestore
from clseg_core.mapping.label_quality import DEPTH_INLIER_M, agreement
from clseg_core.common.nyu40 import CLASS_NAMES, PALETTE, colorize
from clseg_core.common.paths import revision_label

LABELS = "/segmentation/labels"
PSEUDO = "/pseudo_labels"
DIAGNOSTICS = "/diagnostics"
MODES = {0: "online", 1: "hindsight"}


@dataclass
class Recorded:
    net: dict[int, np.ndarray] = field(default_factory=dict)  # stamp -> network labels
    pseudo: dict[int, dict[int, tuple[np.ndarray, np.ndarray]]] = field(default_factory=lambda: {0: {}, 1: {}})
    pseudo_meta: dict[int, dict[int, dict]] = field(default_factory=lambda: {0: {}, 1: {}})
    diagnostics: dict[str, dict[str, str]] = field(default_factory=dict)  # node -> last key/values


def read_outputs(bag: Path) -> Recorded:
    ts = typestore()
    rec = Recorded()
    with open_reader(bag) as reader:
        for c, _t, raw in reader.messages([LABELS, PSEUDO, DIAGNOSTICS]):
            msg: Any = ts.deserialize_cdr(raw, c.msgtype)     # a generated message class
            if c.topic == LABELS:
                rec.net[stamp_of(msg.header)] = image_array(msg)
            elif c.topic == PSEUDO:
                s, mode = stamp_of(msg.header), int(msg.mode)
                rec.pseudo[mode][s] = (image_array(msg.label), image_array(msg.confidence))
                rec.pseudo_meta[mode][s] = {k: float(getattr(msg, k, math.nan)) for k in
                                            ("labelled_ratio", "depth_error_median", "depth_inlier_ratio", "raycast_ms")}
            else:
                for st in msg.status:
                    rec.diagnostics[st.name] = {kv.key: kv.value for kv in st.values}
    return rec


def _nanmedian(values: list[float]) -> float:
    v = [x for x in values if not math.isnan(x)]
    return float(np.median(v)) if v else math.nan


def label_free(bag: Path, rec: Recorded) -> tuple[dict, list]:
    """Per task and over all frames: what can be measured without ground truth; and examples."""
    groups: dict[str, dict] = {}
    examples: list[tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray | None]] = []  # color, truth, net, pseudo

    def group(name: str) -> dict:
        return groups.setdefault(name, {"frames": 0, "predicted": 0, "agree": {0: [0, 0], 1: [0, 0]},
                                        "coverage": {0: [], 1: []}, "depth_err": [], "depth_in": [], "cast_ms": []})

    for bf in read_frames(bag):
        s = bf.frame.stamp_ns
        net = rec.net.get(s)
        for g in (group(str(bf.task_id)), group("all")):
            g["frames"] += 1
            g["predicted"] += net is not None
            for mode in (0, 1):
                if s not in rec.pseudo[mode]:
                    continue
                lab = rec.pseudo[mode][s][0]
                meta = rec.pseudo_meta[mode][s]
                g["coverage"][mode].append(float((lab > 0).mean()))
                if net is not None and net.shape == lab.shape:
                    a, n = agreement(net, lab)
                    g["agree"][mode][0] += a
                    g["agree"][mode][1] += n
                if mode == 0:
                    g["depth_err"].append(meta["depth_error_median"])
                    g["depth_in"].append(meta["depth_inlier_ratio"])
                g["cast_ms"].append(meta["raycast_ms"])
        if bf.frame_index % 40 == 0 and len(examples) < 8 and net is not None:
            ps = rec.pseudo[1].get(s, rec.pseudo[0].get(s))
            examples.append((bf.frame.color, None, net, None if ps is None else ps[0]))
    out = {}
    for name, g in groups.items():
        r = {"frames": g["frames"], "frames_predicted": g["predicted"],
             "depth_error_median_m": _nanmedian(g["depth_err"]), "depth_inlier_ratio": _nanmedian(g["depth_in"]),
             "raycast_ms_median": _nanmedian(g["cast_ms"])}
        for mode, m in MODES.items():
            if g["coverage"][mode]:
                a, n = g["agree"][mode]
                r[f"pseudo_{m}"] = {"labels": len(g["coverage"][mode]), "coverage": float(np.mean(g["coverage"][mode])),
                                    "network_agreement": a / n if n else math.nan}
        out[name] = r
    return {"label_free": True, "tasks": {k: v for k, v in sorted(out.items()) if k != "all"},
            "all": out.get("all", {}), "map": rec.diagnostics}, examples


def _pct(v: float) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v * 100:.1f}"


def label_free_md(result: dict, bag: Path) -> str:
    lines = [f"# clseg evaluation of {bag.name} (no ground truth: label-free figures)", "",
             f"weights: {result['checkpoint']}; {result['frames_predicted']} frames in {result['wall_s']:.0f} s; "
             f"{revision_label(result.get('source'))}", "",
             "coverage = share of pixels with a pseudo label; agreement = share of labelled pixels where the network "
             "says the same (high agreement + high coverage: the map adds little; low agreement: the map disagrees "
             "with the network, for better or worse); depth = the map's ray-cast depth against the frame's measured "
             f"depth (online labels; inliers within {DEPTH_INLIER_M * 100:.0f} cm: low values mean pose drift or a "
             "map that does not fit the frame).", "",
             "| task | frames | predicted | online coverage | online agreement | hindsight coverage | "
             "hindsight agreement | depth error median [cm] | depth inliers | ray cast [ms] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in list(result["tasks"].items()) + [("all", result["all"])]:
        row = [name, str(r.get("frames", 0)), str(r.get("frames_predicted", 0))]
        for m in MODES.values():
            p = r.get(f"pseudo_{m}")
            row += [_pct(p["coverage"]), _pct(p["network_agreement"])] if p else ["-", "-"]
        err = r.get("depth_error_median_m", math.nan)
        row += ["-" if math.isnan(err) else f"{err * 100:.1f}", _pct(r.get("depth_inlier_ratio", math.nan)),
                "-" if math.isnan(r.get("raycast_ms_median", math.nan)) else f"{r['raycast_ms_median']:.1f}"]
        lines.append("| " + " | ".join(row) + " |")
    if result.get("map"):
        lines += ["", "The nodes at the end of the run (their last /diagnostics: per-stage timing, map size and memory):", ""]
        for node, values in sorted(result["map"].items()):
            lines.append(f"- {node}: " + ", ".join(f"{k} {v}" for k, v in values.items()))
    lines += ["", "examples.png: image | network | pseudo label (hindsight), with a legend of the classes shown"]
    return "\n".join(lines) + "\n"


CELL = (320, 240)
TITLE_H = 22


def _title(text: str, width: int) -> np.ndarray:
    bar = np.full((TITLE_H, width, 3), 255, np.uint8)
    cv2.putText(bar, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return bar


def _legend(classes: list[int], width: int) -> np.ndarray:
    per_row = max(1, width // 150)
    rows = max(1, math.ceil(len(classes) / per_row))
    img = np.full((rows * 20 + 6, width, 3), 255, np.uint8)
    for i, c in enumerate(classes):
        x, y = 6 + (i % per_row) * 150, 4 + (i // per_row) * 20
        cv2.rectangle(img, (x, y), (x + 14, y + 14), tuple(int(v) for v in PALETTE[c]), -1)
        cv2.putText(img, CLASS_NAMES[c][:18], (x + 20, y + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return img


def examples_png(examples: list, path: Path) -> None:
    """One row per example: image | ground truth (when there is one) | network | pseudo label; a
    title over each column and a legend of every class shown."""
    if not examples:
        return
    with_gt = any(gt is not None for _c, gt, _p, _s in examples)
    with_ps = any(ps is not None for _c, _g, _p, ps in examples)
    titles = ["image"] + (["ground truth"] if with_gt else []) + ["network"] + (["pseudo label (hindsight)"] if with_ps else [])
    rows, shown = [], set()
    blank = np.zeros((CELL[1], CELL[0], 3), np.uint8)
    for color, gt, pred, ps in examples:
        cells = [cv2.resize(color, CELL)]
        for lab, wanted in ((gt, with_gt), (pred, True), (ps, with_ps)):
            if not wanted:
                continue
            if lab is None:
                cells.append(blank)
                continue
            shown.update(np.unique(lab).tolist())
            cells.append(cv2.resize(colorize(lab), CELL, interpolation=cv2.INTER_NEAREST))
        rows.append(np.hstack(cells))
    width = rows[0].shape[1]
    header = np.hstack([_title(t, CELL[0]) for t in titles])
    legend = _legend(sorted(c for c in shown if c > 0), width)
    cv2.imwrite(str(path), np.vstack([header, *rows, legend])[..., ::-1])
