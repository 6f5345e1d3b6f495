"""Live: a 30 Hz bag at real time through the whole graph (params/replay_graph.yaml) with the trainer
training, as on a robot. Per stage, frames in / processed / skipped per second; the end-to-end latency
from a camera frame to its online pseudo label (median, p95); each node's CPU share.

    ./clseg bench live [--seconds 90] [--bag bags/sample/target] [--rate 1.0] [--warmup 20]
                       [--while-training MAX_WAIT] [--set node.param=value ...]

The bag loops (the sample's 400 frames are 13 s), the player does not wait for the trainer (a camera
does not), and the trainer trains each task once, in the background, while frames keep coming: the
measured window starts after --warmup seconds (with --while-training, --warmup seconds after the
trainer first reports that it trains, so that training runs beside the whole window). Stages are
counted by a probe node in this process (each message's arrival, wall clock, keyed by the colour
image's stamp): camera frames
(/camera/color/image_raw), network labels (/segmentation/labels), synchronised frames with a pose
(/frames, pose intake), keyframes integrated (/frames with is_keyframe) and online pseudo labels
(/pseudo_labels). `--set` overrides a node's parameter (e.g. `--set segmentation.backend=onnxruntime`)
to compare graphs in one command each. CPU: user + system time of each node's process over the window,
in % of one core (the machine has os.cpu_count() of them).
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import psutil
import yaml
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image

from clseg_msgs.msg import PseudoLabel, RGBDFrame, TrainerStatus
from clseg_nodes.qos import LATCHED
from benchmarks.bench_soak import soak_graph
from benchmarks.graph_probe import graph_with_probe
from clseg_core.common.paths import ROOT

STAGES = ("camera frames", "network labels", "frames with a pose", "keyframes", "online pseudo labels")


def stamp_key(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


class Probe(Node):
    """Arrival times (time.monotonic) of every stage's messages, by colour-image stamp."""

    def __init__(self) -> None:
        super().__init__("live_probe")
        self.arrivals: dict[str, list[tuple[float, int]]] = defaultdict(list)
        self.trainer_steps: list[tuple[float, int]] = []
        self.training_since: float | None = None   # first status that said "training"
        q = QoSProfile(depth=100)
        self.create_subscription(Image, "/camera/color/image_raw", lambda m: self._at("camera frames", m.header), q)  # type: ignore[attr-defined]  # rclpy's hint: the callback's MsgType is unbound
        self.create_subscription(Image, "/segmentation/labels", lambda m: self._at("network labels", m.header), q)  # type: ignore[attr-defined]  # rclpy's hint: the callback's MsgType is unbound
        self.create_subscription(RGBDFrame, "/frames", self._on_frame, q)
        self.create_subscription(PseudoLabel, "/pseudo_labels", self._on_pseudo, q)
        self.create_subscription(TrainerStatus, "/trainer/status", self._on_status, LATCHED)

    def _at(self, stage: str, header) -> None:
        self.arrivals[stage].append((time.monotonic(), stamp_key(header)))

    def _on_frame(self, msg: RGBDFrame) -> None:
        self._at("frames with a pose", msg.header)
        if msg.is_keyframe:
            self._at("keyframes", msg.header)

    def _on_pseudo(self, msg: PseudoLabel) -> None:
        if msg.mode == PseudoLabel.MODE_ONLINE:
            self._at("online pseudo labels", msg.header)

    def _on_status(self, msg: TrainerStatus) -> None:
        self.trainer_steps.append((time.monotonic(), int(msg.step)))
        if msg.state == "training" and self.training_since is None:
            self.training_since = time.monotonic()


def live_graph(bag: Path, rate: float, out: Path, overrides: list[str]) -> Path:
    path = soak_graph(bag, rate, out)
    doc = yaml.safe_load(path.read_text())
    nodes = {n["name"]: n for n in doc["graph"]["nodes"]}
    for item in overrides:
        key, _, value = item.partition("=")
        node, _, param = key.partition(".")
        if node not in nodes or not param or not _:
            raise SystemExit(f"[live] error: --set {item!r}: expected node.param=value with node one of {sorted(nodes)}")
        # YAML, so 'true' and '0.5' get their types; an empty value is the empty string, not YAML's null
        nodes[node].setdefault("parameters", {})[param] = yaml.safe_load(value) if value else ""
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def cpu_seconds(pid: int) -> float:
    try:
        proc = psutil.Process(pid)
        return sum(sum(p.cpu_times()[:2]) for p in [proc, *proc.children(recursive=True)])
    except psutil.NoSuchProcess:
        return float("nan")


def report(probe: Probe, t_a: float, t_b: float, cpu: dict[str, float], seconds: float) -> str:
    window = {s: [(t, k) for t, k in probe.arrivals[s] if t_a <= t < t_b] for s in STAGES}
    cam: dict[int, list[float]] = defaultdict(list)  # a looping bag plays each stamp once per pass
    for t, k in probe.arrivals["camera frames"]:
        cam[k].append(t)

    def since_camera(t: float, k: int) -> float | None:
        before = [c for c in cam.get(k, []) if c <= t]
        return t - max(before) if before else None
    n_cam = len(window["camera frames"])
    lines = ["| stage | messages | per second | of the camera frames |", "|---|---:|---:|---:|"]
    for s in STAGES:
        n = len(window[s])
        lines.append(f"| {s} | {n} | {n / seconds:.1f} | {100 * n / max(n_cam, 1):.0f} % |")
    lat = {s: [d for t, k in window[s] if (d := since_camera(t, k)) is not None]
           for s in ("network labels", "online pseudo labels")}
    lines += ["", "| latency from the camera frame | median [ms] | p95 [ms] | frames |", "|---|---:|---:|---:|"]
    for s, v in lat.items():
        if v:
            lines.append(f"| {s} | {np.median(v) * 1e3:.0f} | {np.percentile(v, 95) * 1e3:.0f} | {len(v)} |")
        else:
            lines.append(f"| {s} | - | - | 0 |")
    steps = [s for t, s in probe.trainer_steps if t_a <= t < t_b]
    lines += ["", f"trainer: step {min(steps) if steps else '-'} -> {max(steps) if steps else '-'} in the window "
              f"({(max(steps) - min(steps)) if steps else 0} optimizer steps while the frames came)", "",
              "| node | CPU [% of one core] |", "|---|---:|"]
    lines += [f"| {n} | {100 * c / seconds:.0f} |" for n, c in cpu.items()]
    lines.append(f"| all ({os.cpu_count()} cores) | {100 * sum(cpu.values()) / seconds:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="clseg bench live", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=90.0, help="length of the measured window")
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "sample" / "target")
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--warmup", type=float, default=20.0, help="seconds of play before the window starts")
    ap.add_argument("--while-training", type=float, default=0.0, metavar="MAX_WAIT",
                    help="start the window --warmup seconds after the trainer first reports training (waiting "
                         "at most MAX_WAIT seconds for it), so that the whole window has training beside it")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE")
    ap.add_argument("--log", type=Path, default=None, help="write the graph's output to this file")
    args = ap.parse_args(argv)
    if not args.bag.exists():
        print(f"[live] error: {args.bag} does not exist (./clseg synth --sample makes the default)")
        return 1
    with tempfile.TemporaryDirectory(prefix="clseg_live_") as tmp:
        out = Path(tmp)
        with graph_with_probe(live_graph(args.bag, args.rate, out, args.set), Probe) as g:
            probe, procs, alive = g.probe, g.runner.procs, g.thread.is_alive
            try:
                while alive() and not probe.arrivals["camera frames"]:
                    time.sleep(0.1)  # the window counts from the first camera frame
                if args.while_training:
                    give_up = time.monotonic() + args.while_training
                    while alive() and probe.training_since is None and time.monotonic() < give_up:
                        time.sleep(0.1)
                    if probe.training_since is None:
                        print(f"[live] error: the trainer did not start training within {args.while_training:.0f} s")
                        return 1
                    print(f"[live] the trainer started training {probe.training_since - probe.arrivals['camera frames'][0][0]:.0f} s "
                          "after the first camera frame")
                t_a = time.monotonic() + args.warmup
                while alive() and time.monotonic() < t_a:
                    time.sleep(0.1)
                cpu0 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
                t_b = t_a + args.seconds
                while alive() and time.monotonic() < t_b:
                    time.sleep(0.1)
                cpu1 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
                t_b = min(t_b, time.monotonic())
            except KeyboardInterrupt:
                print("[live] interrupted")
                return 1
        log = g.log
        if args.log:
            args.log.write_text(log.getvalue())
        died = [ln for ln in log.getvalue().splitlines() if "died" in ln or "exited with code" in ln]
        seconds = t_b - t_a
        if seconds <= 1:
            print("[live] the graph ended before the window" + (f": {died}" if died else ""))
            return 1
        cpu = {n: cpu1[n] - cpu0.get(n, 0.0) for n in cpu1 if n in cpu0}
        sets = f", {', '.join(args.set)}" if args.set else ""
        print(f"\nLive: {args.bag} looping at rate {args.rate}{sets}; {seconds:.0f} s measured after {args.warmup:.0f} s\n")
        print(report(probe, t_a, t_b, cpu, seconds))
        if died:
            print("\ngraph events: " + "; ".join(died))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
