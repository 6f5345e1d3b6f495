"""`./clseg eval --bag IN --out OUT`: bag-in / bag-out evaluation through the real node graph.

The player replays IN in lockstep (nothing is dropped however slow the machine), the nodes run as
separate processes over DDS, and the recorder writes every output topic to OUT/outputs. The report
(OUT/report.md, OUT/report.json, OUT/examples.png) compares the outputs with the ground truth of IN,
per task and over all frames; on a recording without ground truth it gives the label-free figures
(clseg_tools/eval/outputs.py: pseudo-label coverage, network agreement, ray-cast vs measured depth,
map size and timing). OUT/outputs is MCAP with zstd chunks; the network's probabilities are left
out unless --record-probabilities.

Graph: player (lockstep) -> segmentation -> pose_intake -> mapper -> pseudo_labels (online and
hindsight) -> recorder; with --no-map only player -> segmentation -> recorder.
"""
from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from clseg_core.io.bag_io import open_reader, read_frames
from clseg_core.common.metrics import ConfusionMatrix
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.common.run_events import ENV as EVENTS_ENV
from clseg_core.common.run_events import read_events
from clseg_tools.eval.outputs import DIAGNOSTICS, LABELS, PSEUDO, examples_png, label_free, label_free_md, read_outputs
from clseg_tools.launcher import GraphRunner, load_graph, sigterm_as_interrupt
from clseg_tools.eval.two_hosts import TwoHosts
from clseg_core.common.paths import ROOT, revision_label, run_revision, source_revision
from clseg_core.common.progress import Progress

PARAMS = ROOT / "params"
COLOR = "/camera/color/image_raw"
THRESHOLDS = (0.0, 0.3, 0.5, 0.7, 0.9)
# Seconds the player waits once every node is up: a node is "up" for the player when the player's graph
# shows some of its topics, not when DDS has matched all of its subscriptions; a first frame whose /tf
# reached pose intake before its subscription was matched left pose intake waiting for that pose until
# the lockstep timeout (seen in 1 of ~5 runs with 2 s on 2 loaded cores).
START_DELAY = 5.0
CAMERA = {"color/image_raw": COLOR, "depth/image_raw": "/camera/depth/image_raw",
          "color/camera_info": "/camera/color/camera_info", "frame_meta": "/frame_meta",
          "ground_truth/labels": "/ground_truth/labels"}


# What crosses the link when the trainer runs on a second host, counted on the publisher's side (no extra
# copy over the link).
ROBOT_TO_TRAINER = ["/frames/colour", "/frame_meta", "/pseudo_labels/hindsight", "/task_events"]
TRAINER_TO_ROBOT = ["/checkpoints", "/trainer/status"]


def eval_graph(bag: Path, outputs: Path, checkpoint: Path | None, seg_params: Path, map_params: Path,
               with_map: bool, trainer: dict | None = None, record_probabilities: bool = False,
               hosts: TwoHosts | None = None) -> dict:
    """The graph of an evaluation run, as a graph file would write it. `trainer`: parameters of a
    replay trainer node that closes the loop (the player then waits for it after every task).
    `hosts`: run the trainer on hosts.trainer and the rest on hosts.robot, with a bandwidth node on
    each side whose counts land beside `outputs` (link_robot.json, link_trainer.json)."""
    seg = {"checkpoint": str(checkpoint)} if checkpoint else {}
    if trainer is not None:   # only a task's final weights: no training-thread timing reaches the scores
        seg["swap_policy"] = "task_end"
    # The report reads labels, pseudo labels and diagnostics; the network's top-k probabilities are
    # most of the bytes (9 MB a 640x480 frame) and are recorded only when asked for.
    topics = ([LABELS] + (["/segmentation/probabilities"] if record_probabilities else [])
              + ([PSEUDO, DIAGNOSTICS] if with_map else []))
    acker = "pseudo_labels" if with_map else "recorder"
    nodes: list[dict[str, Any]] = [
        {"name": "recorder", "executable": "recorder", "required": False, "params": [str(PARAMS / "recorder.yaml")],
         "parameters": {"output": str(outputs), "topics": topics, "discovery_period": 0.2, "compression": "zstd",
                        **({} if with_map else {"ack_topic": LABELS})}},
        {"name": "segmentation", "executable": "segmentation", "params": [str(seg_params)], "parameters": seg,
         "remappings": {"color/image_raw": COLOR}}]
    if with_map:
        nodes += [
            {"name": "pose_intake", "executable": "pose_intake", "params": [str(PARAMS / "pose_intake.yaml")],
             "parameters": {"with_prediction": True, "with_frame_meta": True}, "remappings": CAMERA},
            {"name": "mapper", "executable": "mapper", "params": [str(map_params)]},
            {"name": "pseudo_labels", "executable": "pseudo_labels", "params": [str(map_params)],
             "parameters": {"mode": "both"}}]
        if trainer is not None:
            nodes.append({"name": "trainer", "executable": "trainer", "params": [str(trainer.pop("params_file"))],
                          "parameters": trainer})
    nodes.append({"name": "player", "executable": "player", "required": False, "params": [str(PARAMS / "player.yaml")],
                  "parameters": {"bag": str(bag), "rate": 0.0, "lockstep": True, "lockstep_nodes": [acker],
                                 "wait_for_nodes": [n["name"] for n in nodes], "start_delay": START_DELAY,
                                 **({"task_gate_topic": "/trainer/status",
                                     "weights_gate_topic": "/segmentation/weights_version"}
                                    if with_map and trainer is not None else {}),
                                 "topics": played_topics(bag)}})
    if hosts is not None:
        if trainer is None:
            raise ValueError("a second host is for the trainer: it needs the self_supervised track")
        nodes += [{"name": f"bandwidth_{side}", "executable": "bandwidth", "required": False,
                   "parameters": {"topics": topics, "output": str(outputs.parent / f"link_{side}.json"), "report_period": 0.0}}
                  for side, topics in (("robot", ROBOT_TO_TRAINER), ("trainer", TRAINER_TO_ROBOT))]
        for n in nodes:
            host = hosts.trainer if n["name"] in ("trainer", "bandwidth_trainer") else hosts.robot
            n.update(netns=host.netns, env=host.env)
    return {"graph": {"name": "eval", "use_sim_time": True, "nodes": nodes}}


def played_topics(bag: Path) -> list[str]:
    """The inputs of the graph that the bag has: the camera topics are required (the player names the
    missing ones); tf, pose, task events and frame meta are used when present (without task events
    the player announces one task for the whole bag)."""
    required = [COLOR, "/camera/depth/image_raw", "/camera/color/camera_info"]
    optional = ["/tf", "/camera/pose", "/task_events", "/frame_meta"]
    with open_reader(bag) as reader:
        return required + [t for t in optional if t in reader.topics]


class LineLog:
    """The launcher's output: written to a file and kept, so that the run can be watched."""

    def __init__(self, path: Path) -> None:
        self.file = open(path, "w")
        self.lines: list[str] = []

    def write(self, text: str) -> None:
        self.file.write(text)
        self.lines.extend(line for line in text.splitlines() if line)

    def flush(self) -> None:
        self.file.flush()


EVENTS_FILE = "events.jsonl"   # in each run's output folder


def run_graph(graph: dict, out: Path, tasks: list[int], with_map: bool, idle_timeout: float = 120.0) -> None:
    """Run the graph until the player is done and, with the map, every task's hindsight labels are
    out (or nothing happened for idle_timeout seconds). What the nodes did comes from their run
    events (``out/events.jsonl``, :mod:`clseg_core.common.run_events`), never from their log wording."""
    events = out / EVENTS_FILE
    events.unlink(missing_ok=True)
    for node in graph["graph"]["nodes"]:
        node["env"] = {**node.get("env", {}), EVENTS_ENV: str(events.resolve())}
    path = out / "eval_graph.yaml"
    path.write_text(yaml.safe_dump(graph, sort_keys=False))
    log = LineLog(out / "graph.log")
    runner = GraphRunner(load_graph(path), out=log)
    result: dict = {}
    thread = threading.Thread(target=lambda: result.setdefault("code", runner.run()), daemon=True)
    thread.start()

    def finished(seen: list[dict] | None = None) -> bool:
        seen = read_events(events) if seen is None else seen
        if not any(e["event"] == "done" and e["node"] == "player" for e in seen):
            return False
        done = {int(e["task"]) for e in seen if e["event"] == "hindsight_done"}
        return not with_map or set(tasks) <= done

    def player_failed() -> bool:  # the player is optional (its end must not stop the graph) but its failure ends the run
        proc = runner.procs.get("player")
        return proc is not None and proc.poll() not in (None, 0)

    last_len, last_change = 0, time.monotonic()
    played = Progress(100, f"[eval] {out.name}: bag played", unit="%")
    hindsight: dict[int, Progress] = {}   # per task: its hindsight labels published
    try:
        with sigterm_as_interrupt():
            while thread.is_alive() and not player_failed():
                time.sleep(0.5)
                seen = read_events(events)
                if finished(seen):
                    break
                for e in seen:
                    if e["event"] == "progress":
                        played.update(int(e["percent"]))
                    elif e["event"] == "hindsight_progress":
                        task = int(e["task"])
                        if task not in hindsight:
                            hindsight[task] = Progress(int(e["of"]), f"[eval] {out.name}: task {task} hindsight labels",
                                                       unit="labels")
                        hindsight[task].update(int(e["labels"]))
                if len(log.lines) != last_len:
                    last_len, last_change = len(log.lines), time.monotonic()
                elif time.monotonic() - last_change > idle_timeout:
                    break
    finally:  # also on Ctrl-C, SIGTERM or a caller's timeout: never leave the nodes running
        for bar in [played, *hindsight.values()]:
            bar.close()
        runner.request_stop()
        thread.join(timeout=120)
        log.file.close()
    if result.get("code", 1) != 0 or not finished():
        tail = "\n".join(log.lines[-15:])
        raise RuntimeError(f"the evaluation graph did not finish cleanly; last lines of {out / 'graph.log'}:\n{tail}")


class Scores:
    """Confusion matrices of one group of frames (a task, or all)."""

    def __init__(self) -> None:
        self.net = ConfusionMatrix(NUM_CLASSES)
        self.dense = {m: ConfusionMatrix(NUM_CLASSES) for m in (0, 1)}
        self.sparse = {m: ConfusionMatrix(NUM_CLASSES) for m in (0, 1)}
        self.ratio = {m: [0, 0] for m in (0, 1)}
        self.thresholds = {th: [0, 0, 0] for th in THRESHOLDS}  # correct, labelled, all (hindsight)

    def add(self, gt: np.ndarray, net: np.ndarray | None, pseudo: dict[int, tuple]) -> None:
        valid = gt > 0
        if net is not None:
            self.net.update(net, gt)
        for mode, (lab, conf) in pseudo.items():
            self.dense[mode].update(lab, gt)
            self.sparse[mode].update(lab, np.where(lab > 0, gt, 0))
            self.ratio[mode][0] += int(((lab > 0) & valid).sum())
            self.ratio[mode][1] += int(valid.sum())
            if mode == 1:
                for th in THRESHOLDS:
                    keep = (lab > 0) & valid & (conf >= th)
                    self.thresholds[th][0] += int((keep & (lab == gt)).sum())
                    self.thresholds[th][1] += int(keep.sum())
                    self.thresholds[th][2] += int(valid.sum())

    def summary(self) -> dict:
        out: dict[str, Any] = {"network": {"acc": self.net.pixel_accuracy(), "miou": self.net.mean_iou()}}
        for mode, name in ((0, "online"), (1, "hindsight")):
            if self.ratio[mode][1]:
                out[f"pseudo_{name}"] = {
                    "dense_acc": self.dense[mode].pixel_accuracy(), "dense_miou": self.dense[mode].mean_iou(),
                    "sparse_acc": self.sparse[mode].pixel_accuracy(), "sparse_miou": self.sparse[mode].mean_iou(),
                    "labelled_ratio": self.ratio[mode][0] / self.ratio[mode][1]}
        if self.ratio[1][1]:
            out["hindsight_thresholds"] = {str(th): {"sparse_acc": c / max(lab, 1), "labelled_ratio": lab / max(n, 1)}
                                           for th, (c, lab, n) in self.thresholds.items()}
        return out


def score(bag: Path, net: dict[int, np.ndarray], pseudo: dict) -> tuple[dict, list]:
    per_task: dict[int, Scores] = {}
    total = Scores()
    missing = 0
    examples: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]] = []  # color, truth, net, pseudo
    for bf in read_frames(bag):
        gt = bf.frame.labels
        if gt is None:
            continue
        s = bf.frame.stamp_ns
        pred = net.get(s)
        ps = {m: pseudo[m][s] for m in (0, 1) if s in pseudo[m]}
        if pred is None:
            missing += 1
        for group in (per_task.setdefault(bf.task_id, Scores()), total):
            group.add(gt, pred, ps)
        if bf.frame_index % 40 == 0 and len(examples) < 8 and pred is not None:
            examples.append((bf.frame.color, gt, pred, ps.get(1, ps.get(0, (None, None)))[0]))
    return {"tasks": {str(t): sc.summary() for t, sc in sorted(per_task.items())}, "all": total.summary(),
            "frames_without_prediction": missing}, examples


def pct(v: float) -> str:
    return f"{v * 100:.1f}"


def report_md(result: dict, bag: Path) -> str:
    lines = [f"# clseg evaluation of {bag.name}", "",
             f"weights: {result['checkpoint']}; {result['frames_predicted']} frames in {result['wall_s']:.0f} s; "
             f"{revision_label(result.get('source'))}", "",
             "Pseudo labels: dense = unlabeled pixels count as wrong; sparse = only labelled pixels.", "",
             "| task | network Acc | network mIoU | online dense Acc / mIoU | online sparse Acc | online labelled | "
             "hindsight dense Acc / mIoU | hindsight sparse Acc | hindsight labelled |", "|---|---|---|---|---|---|---|---|---|"]
    for name, r in list(result["tasks"].items()) + [("all", result["all"])]:
        row = [name, pct(r["network"]["acc"]), pct(r["network"]["miou"])]
        for mode in ("online", "hindsight"):
            p = r.get(f"pseudo_{mode}")
            row += ([f"{pct(p['dense_acc'])} / {pct(p['dense_miou'])}", pct(p["sparse_acc"]), pct(p["labelled_ratio"])]
                    if p else ["-", "-", "-"])
        lines.append("| " + " | ".join(row) + " |")
    th = result["all"].get("hindsight_thresholds")
    if th:
        lines += ["", "Hindsight pseudo labels by confidence threshold th_repro (all frames, like thesis tables 4.4/4.5):",
                  "", "| th_repro | sparse Acc | labelled |", "|---|---|---|"]
        lines += [f"| {k} | {pct(v['sparse_acc'])} | {pct(v['labelled_ratio'])} |" for k, v in th.items()]
    lines += ["", "examples.png: image | ground truth | network | pseudo label (hindsight)"]
    return "\n".join(lines) + "\n"


def graph_run(bag: Path, out: Path, checkpoint: Path | None, seg_params: Path, map_params: Path, with_map: bool,
              tasks: list[int], trainer: dict | None = None, record_probabilities: bool = False,
              hosts: TwoHosts | None = None) -> tuple[dict, list]:
    """One run of the graph on the bag: scores of the network and pseudo labels against the ground
    truth (label-free figures when the bag has none), and examples; with `hosts`, what crossed the link."""
    t0 = time.monotonic()
    started_at = source_revision()   # the code the graph's nodes start from
    out.mkdir(parents=True, exist_ok=True)
    graph = eval_graph(bag.resolve(), out / "outputs", checkpoint, seg_params, map_params, with_map, trainer,
                       record_probabilities, hosts)
    link0 = hosts.link_bytes() if hosts else {}
    run_graph(graph, out, tasks, with_map)
    link = link_summary(out, link0, hosts.link_bytes()) if hosts else None
    rec = read_outputs(out / "outputs")
    labelled = has_ground_truth(bag)
    result, examples = score(bag, rec.net, rec.pseudo) if labelled else label_free(bag, rec)
    result.update(bag=str(bag), checkpoint=str(checkpoint or "shipped"), wall_s=time.monotonic() - t0,
                  frames_predicted=len(rec.net), source=run_revision(started_at), **({"link": link} if link else {}))
    (out / "report.json").write_text(json.dumps(result, indent=2))
    examples_png(examples, out / "examples.png")
    (out / "report.md").write_text(report_md(result, bag) if labelled else label_free_md(result, bag))
    return result, examples


def link_summary(out: Path, before: dict[str, int], after: dict[str, int]) -> dict:
    """Bytes per second on the link, per topic (the bandwidth nodes' counts) and in all (the veth
    counters, discovery and acknowledgements included), over the span of the counted messages."""
    sides = {side: json.loads((out / f"link_{side}.json").read_text()) for side in ("robot", "trainer")
             if (out / f"link_{side}.json").is_file()}
    times = [t for s in sides.values() for v in s.values() for t in v["arrivals_s"]]
    span = (max(times) - min(times)) if len(times) > 1 else float("nan")
    topics = {}
    for side, counts in sides.items():
        for topic, v in counts.items():
            topics[topic] = {"messages": v["messages"], "MB": v["bytes"] / 1e6, "MB_per_s": v["bytes"] / 1e6 / span,
                             "direction": "robot -> trainer" if side == "robot" else "trainer -> robot"}
    total = {k: (after[k] - before.get(k, 0)) / 1e6 for k in after}
    return {"span_s": span, "topics": topics, "link_MB": total, "link_MB_per_s": {k: v / span for k, v in total.items()}}


def link_md(link: dict) -> str:
    """The link section of a two-host report."""
    lines = [f"Link between the robot and the trainer host (veth pair, {link['span_s']:.0f} s of traffic):", "",
             "| topic | direction | messages | MB | MB/s |", "|---|---|---:|---:|---:|"]
    for topic, v in sorted(link["topics"].items()):
        lines.append(f"| {topic} | {v['direction']} | {v['messages']} | {v['MB']:.1f} | {v['MB_per_s']:.2f} |")
    for k, v in link["link_MB"].items():
        lines.append(f"| all (veth counters) | {k.replace('_to_', ' -> ')} | | {v:.1f} | {link['link_MB_per_s'][k]:.2f} |")
    return "\n".join(lines) + "\n"


def has_ground_truth(bag: Path) -> bool:
    with open_reader(bag) as reader:
        return reader.expected.get("/ground_truth/labels", 0) > 0


def _single_pass(args: argparse.Namespace) -> int:
    tasks = sorted({bf.task_id for bf in read_frames(args.bag)})
    print(f"[eval] running the graph on {args.bag} (tasks {tasks}, lockstep; log in {args.out / 'graph.log'})")
    result, _ = graph_run(args.bag, args.out, args.checkpoint, args.params, args.map_params, not args.no_map, tasks,
                          record_probabilities=args.record_probabilities)
    print((args.out / "report.md").read_text())
    return 0
