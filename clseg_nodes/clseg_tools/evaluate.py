"""`./clseg eval --bag IN --out OUT`: bag-in / bag-out evaluation through the real node graph.

The player replays IN in lockstep (nothing is dropped however slow the machine), the nodes run as
separate processes over DDS, and the recorder writes every output topic to OUT/outputs. The report
(OUT/report.md, OUT/report.json, OUT/examples.png) compares the outputs with the ground truth of IN,
per task and over all frames.

Stages in this version: segmentation (network predictions). The semantic mapper and the ray-cast
pseudo labels join the same graph when they exist.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from clseg_core.bag_io import BagError, image_array, open_reader, read_frames, stamp_of, typestore
from clseg_core.metrics import ConfusionMatrix
from clseg_core.nyu40 import NUM_CLASSES, colorize
from clseg_tools.launcher import GraphRunner, load_graph

ROOT = Path(os.environ.get("CLSEG_ROOT", Path(__file__).resolve().parents[2]))
PARAMS = ROOT / "params"
COLOR = "/camera/color/image_raw"
LABELS = "/segmentation/labels"


def eval_graph(bag: Path, outputs: Path, checkpoint: Path | None, seg_params: Path) -> dict:
    """The graph of an evaluation run, as a graph file would write it."""
    seg_overrides = {"checkpoint": str(checkpoint)} if checkpoint else {}
    return {"graph": {"name": "eval", "use_sim_time": True, "nodes": [
        {"name": "recorder", "executable": "recorder", "required": False, "params": [str(PARAMS / "recorder.yaml")],
         "parameters": {"output": str(outputs), "topics": [LABELS, "/segmentation/probabilities"],
                        "ack_topic": LABELS, "discovery_period": 0.2}},
        {"name": "segmentation", "executable": "segmentation", "params": [str(seg_params)],
         "parameters": seg_overrides, "remappings": {"color/image_raw": COLOR}},
        {"name": "player", "executable": "player", "params": [str(PARAMS / "player.yaml")],
         "parameters": {"bag": str(bag), "rate": 0.0, "lockstep": True, "lockstep_nodes": ["recorder"],
                        "wait_for_topics": [COLOR], "start_delay": 2.0,
                        "topics": [COLOR, "/camera/depth/image_raw", "/camera/color/camera_info", "/tf",
                                   "/camera/pose", "/task_events"]}},
    ]}}


def run_graph(graph: dict, out: Path) -> None:
    path = out / "eval_graph.yaml"
    path.write_text(yaml.safe_dump(graph, sort_keys=False))
    with open(out / "graph.log", "w") as log:
        code = GraphRunner(load_graph(path), out=log).run()
    if code != 0:
        tail = "\n".join((out / "graph.log").read_text().splitlines()[-15:])
        raise RuntimeError(f"the evaluation graph failed (exit {code}); last lines of {out / 'graph.log'}:\n{tail}")


def recorded_images(bag: Path, topic: str) -> dict[int, np.ndarray]:
    ts = typestore()
    reader = open_reader(bag)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        out = {}
        for c, _t, raw in reader.messages(connections=conns):
            msg = ts.deserialize_cdr(raw, c.msgtype)
            out[stamp_of(msg.header)] = image_array(msg)
        return out
    finally:
        reader.close()


def score(bag: Path, predictions: dict[int, np.ndarray]) -> tuple[dict, list]:
    """Acc / mIoU per task and over all frames with ground truth; frames without a prediction count
    as missing (and are reported)."""
    per_task: dict[int, ConfusionMatrix] = {}
    total = ConfusionMatrix(NUM_CLASSES)
    missing, examples = 0, []
    for bf in read_frames(bag):
        gt = bf.frame.labels
        if gt is None:
            continue
        pred = predictions.get(bf.frame.stamp_ns)
        if pred is None:
            missing += 1
            continue
        per_task.setdefault(bf.task_id, ConfusionMatrix(NUM_CLASSES)).update(pred, gt)
        total.update(pred, gt)
        if bf.frame_index % 40 == 0 and len(examples) < 6:
            examples.append((bf.task_id, bf.frame.color, gt, pred))
    result = {"tasks": {str(t): {"acc": cm.pixel_accuracy(), "miou": cm.mean_iou()} for t, cm in sorted(per_task.items())},
              "all": {"acc": total.pixel_accuracy(), "miou": total.mean_iou()}, "frames_without_prediction": missing}
    return result, examples


def examples_png(examples: list, path: Path) -> None:
    rows = []
    for task, color, gt, pred in examples:
        cells = [color, colorize(gt), colorize(pred)]
        rows.append(np.hstack([cv2.resize(c, (320, 240), interpolation=cv2.INTER_NEAREST) for c in cells]))
    if rows:
        cv2.imwrite(str(path), np.vstack(rows)[..., ::-1])


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="clseg eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, required=True, help="input bag (standard layout, with ground truth)")
    ap.add_argument("--out", type=Path, required=True, help="output folder (must not exist)")
    ap.add_argument("--checkpoint", type=Path, default=None, help="network weights (default: the shipped checkpoint)")
    ap.add_argument("--params", type=Path, default=PARAMS / "segmentation.yaml", help="segmentation parameter file")
    args = ap.parse_args(argv)
    if args.out.exists():
        print(f"[eval] error: {args.out} exists already; choose a new output folder", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True)
    t0 = time.monotonic()
    try:
        print(f"[eval] running the graph on {args.bag} (lockstep; log in {args.out / 'graph.log'})")
        run_graph(eval_graph(args.bag.resolve(), args.out / "outputs", args.checkpoint, args.params), args.out)
        preds = recorded_images(args.out / "outputs", LABELS)
        result, examples = score(args.bag, preds)
    except (BagError, RuntimeError) as exc:
        print(f"[eval] error: {exc}", file=sys.stderr)
        return 1
    result.update(bag=str(args.bag), checkpoint=str(args.checkpoint or "shipped"), wall_s=time.monotonic() - t0,
                  frames_predicted=len(preds))
    (args.out / "report.json").write_text(json.dumps(result, indent=2))
    examples_png(examples, args.out / "examples.png")
    lines = [f"# clseg evaluation of {args.bag.name}", "", f"weights: {result['checkpoint']}; "
             f"{len(preds)} frames predicted in {result['wall_s']:.0f} s", "",
             "| task | network Acc | network mIoU |", "|---|---|---|"]
    lines += [f"| {t} | {v['acc'] * 100:.1f} | {v['miou'] * 100:.1f} |" for t, v in result["tasks"].items()]
    lines += [f"| all | {result['all']['acc'] * 100:.1f} | {result['all']['miou'] * 100:.1f} |", "",
              "examples.png: image | ground truth | network prediction"]
    (args.out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0
