"""Soak: the whole graph (params/replay_graph.yaml: segmentation, pose intake, mapper, pseudo labels,
trainer) on a looping bag at real time for a long while. Samples every node's resident memory
(RSS) and counts what flows (camera frames played, network labels, pseudo labels, checkpoints);
prints per node the RSS after warm-up and at the end, the growth (also over the second half of the
window alone: a leak grows there too, a one-time high-water mark does not), and the frame counts.

    ./clseg bench soak [--minutes 30] [--bag bags/sample/target] [--rate 1.0] [--warmup 120] [--trace-memory mapper]

Growth is measured from the end of the warm-up (models loaded, first task trained or training),
so that start-up allocations do not count as a leak, and again from the first sample after the first
checkpoint (the first training and the first hot swap are one-time steps). Pose intake's frame-sync
high-water marks and the mapper's largest map update are printed with their times, to line up with
steps in the RSS, and where each node's RSS lies (heap, anonymous mappings, DDS shared memory, files;
from the processes' memory maps) after warm-up and at the end, with the samples at which each stepped
up, and for a node with child processes (the hindsight worker) the node's own RSS and theirs. The trainer trains each task of the bag once
(a task it has done is not trained again when the loop replays it); the rest of the graph keeps
working on every pass.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import psutil
import yaml
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image

from clseg_msgs.msg import Checkpoint, PseudoLabel
from clseg_nodes.qos import LATCHED
from benchmarks.graph_probe import graph_with_probe
from clseg_core.common.paths import ROOT
from clseg_core.common.run_events import ENV as EVENTS_ENV
from clseg_core.common.run_events import read_events
from clseg_core.common.memory_trace import ENV as TRACE_ENV



class Counter(Node):
    def __init__(self) -> None:
        super().__init__("soak_counter")
        self.counts = {"camera frames": 0, "network labels": 0, "pseudo labels online": 0,
                       "pseudo labels hindsight": 0, "checkpoints": 0}
        q = QoSProfile(depth=50)
        self.create_subscription(Image, "/camera/color/image_raw", lambda _m: self._n("camera frames"), q)
        self.create_subscription(Image, "/segmentation/labels", lambda _m: self._n("network labels"), q)
        self.create_subscription(PseudoLabel, "/pseudo_labels", self._on_pseudo, q)
        self.create_subscription(Checkpoint, "/checkpoints", lambda _m: self._n("checkpoints"), LATCHED)

    def _n(self, key: str) -> None:
        self.counts[key] += 1

    def _on_pseudo(self, msg: PseudoLabel) -> None:
        self._n("pseudo labels hindsight" if msg.mode == PseudoLabel.MODE_HINDSIGHT else "pseudo labels online")


def soak_graph(bag: Path, rate: float, out: Path, trace: dict[str, float] | None = None) -> Path:
    """The soak's graph file in `out`; `trace`: node name -> memory_trace period [s] for the nodes to trace."""
    doc = yaml.safe_load((ROOT / "params" / "replay_graph.yaml").read_text())
    names = [n["name"] for n in doc["graph"]["nodes"]]
    unknown = set(trace or {}) - set(names)
    if unknown:
        raise ValueError(f"--trace-memory: no node {', '.join(sorted(unknown))} in the graph; its nodes: {', '.join(names)}")
    for n in doc["graph"]["nodes"]:
        n["params"] = [str(ROOT / "params" / p) for p in n.get("params", [])]
        n["env"] = {**n.get("env", {}), EVENTS_ENV: str(out / "events.jsonl")}
        if trace and n["name"] in trace:
            n["env"][TRACE_ENV] = f"{trace[n['name']]:g}"
        if n["name"] == "player":
            n["parameters"] = {**n.get("parameters", {}), "bag": str(bag), "rate": rate, "loop": True,
                               "task_gate_topic": ""}
        if n["name"] == "trainer":
            n["parameters"] = {**n.get("parameters", {}), "output_dir": str(out / "trainer"), "resume": False,
                               "pretrain_bag": str(ROOT / "bags" / "sample" / "source")}
    path = out / "soak_graph.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def rss_mb(pid: int) -> tuple[float, float]:
    """RSS [MB] of a node's process and of its child processes together (the pseudo-label node's
    hindsight worker is one), and of the children alone."""
    try:
        proc = psutil.Process(pid)
        children = sum(c.memory_info().rss for c in proc.children(recursive=True)) / 1e6
        return proc.memory_info().rss / 1e6 + children, children
    except psutil.NoSuchProcess:
        return float("nan"), float("nan")


KINDS = ("heap", "anonymous", "shared memory", "files")


def memory_kinds(pid: int) -> dict[str, float]:
    """Where the RSS of the same processes as rss_mb lies [MB], from their memory maps: glibc's main heap
    ([heap]: the small and medium allocations of every thread, clseg's one arena), anonymous mappings
    (allocations above the mmap threshold, allocator pools of Open3D / TBB / torch, thread stacks), DDS
    shared memory (Fast DDS's segments in /dev/shm, counted once touched; no allocator setting gives them
    back) and mapped files (libraries)."""
    out = dict.fromkeys(KINDS, 0.0)
    try:
        proc = psutil.Process(pid)
        for p in [proc, *proc.children(recursive=True)]:
            for m in p.memory_maps(grouped=True):
                kind = ("heap" if m.path == "[heap]" else "anonymous" if m.path in ("", "[anon]", "[stack]")
                        else "shared memory" if m.path.startswith("/dev/shm") else "files")
                out[kind] += m.rss / 1e6
    except (psutil.NoSuchProcess, psutil.AccessDenied, OSError):
        return dict.fromkeys(KINDS, float("nan"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="clseg bench soak", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "sample" / "target")
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--warmup", type=float, default=120.0, help="seconds before the first RSS sample that counts")
    ap.add_argument("--sample-period", type=float, default=30.0)
    ap.add_argument("--trace-memory", default="", metavar="NODE[,NODE]",
                    help="trace these nodes' Python allocations (tracemalloc, slower; clseg_core/common/memory_trace.py), "
                         "a snapshot every warm-up period, the first at the end of the warm-up, and print what grew")
    args = ap.parse_args(argv)
    if not args.bag.exists():
        print(f"[soak] error: {args.bag} does not exist (./clseg synth --sample makes the default)")
        return 1
    with tempfile.TemporaryDirectory(prefix="clseg_soak_") as tmp:
        out = Path(tmp)
        samples: list[tuple[float, dict[str, float], dict[str, int], dict[str, dict[str, float]]]] = []
        traced = [n for n in args.trace_memory.split(",") if n]
        try:
            graph = soak_graph(args.bag, args.rate, out, {n: args.warmup for n in traced})
        except ValueError as exc:
            print(f"[soak] error: {exc}")
            return 1
        with graph_with_probe(graph, Counter) as g:
            counter = g.probe
            t0, wall0 = time.monotonic(), time.time()
            end = t0 + args.warmup + args.minutes * 60
            try:
                while time.monotonic() < end and g.thread.is_alive():  # Ctrl-C ends the soak early, with its table
                    time.sleep(args.sample_period)
                    t = time.monotonic() - t0
                    both = {name: rss_mb(p.pid) for name, p in g.runner.procs.items()}
                    rss = {name: v[0] for name, v in both.items()}
                    kinds = {name: memory_kinds(p.pid) for name, p in g.runner.procs.items()}
                    for name, (_, children) in both.items():
                        kinds[name]["child processes"] = children
                    samples.append((t, rss, dict(counter.counts), kinds))
                    print(f"[soak] {t / 60:5.1f} min  " + "  ".join(f"{n} {v:.0f} MB" for n, v in rss.items())
                          + "  | " + ", ".join(f"{k} {v}" for k, v in counter.counts.items()), flush=True)
            except KeyboardInterrupt:
                print("[soak] interrupted: stopping the graph")
        log = g.log
        died = [ln for ln in log.getvalue().splitlines() if "died" in ln or "exited with code" in ln]
        warm = [s for s in samples if s[0] >= args.warmup]
        if len(warm) < 2:
            print("[soak] too short to measure growth" + (f"; graph: {died}" if died else ""))
            return 1
        (ta, first, c0, kinds0), (tb, last, c1, kinds1) = warm[0], warm[-1]
        minutes = (tb - ta) / 60
        print(f"\nSoak: {args.bag} looping at rate {args.rate}, {minutes:.1f} min measured after {ta / 60:.1f} min "
              "of warm-up\n")
        # A leak grows in both halves of the window; a high-water mark (a burst, a hot swap: the nodes keep
        # freed memory for reuse) is a step, after which the second half stays flat.
        mid = warm[len(warm) // 2][1]
        # The first training and the first hot swap are one-time steps too (the trainer's optimiser and
        # buffer, the segmentation node's second network, pose intake's sync buffers while predictions
        # wait for the swap): growth is also given from the first sample after the first checkpoint.
        swapped = next((s for s in warm if s[2]["checkpoints"] > 0 and s is not warm[-1]), None)
        since = f"growth after the first checkpoint ({swapped[0] / 60:.1f} min)" if swapped else "growth after the first checkpoint"
        # The nodes give freed memory back every 30 s, so RSS swings between samples (the mapper by some 100 MB
        # as its map grows and is reset): the median of the last quarter of the samples against the first
        # quarter's says whether the level rises, where two single samples may catch opposite ends of a swing.
        quarter = max(1, len(warm) // 4)
        print(f"| node | RSS after warm-up [MB] | RSS at the end [MB] | growth | growth in the second half | {since} "
              "| median, last quarter against first | peak [MB] |")
        print("|---|---|---|---|---|---|---|---|")
        for name in first:
            peak = max(s[1][name] for s in warm)
            after = f"{100 * (last[name] / swapped[1][name] - 1):+.1f} %" if swapped else "no checkpoint"
            q0 = statistics.median(s[1][name] for s in warm[:quarter])
            q1 = statistics.median(s[1][name] for s in warm[-quarter:])
            print(f"| {name} | {first[name]:.0f} | {last[name]:.0f} | {100 * (last[name] / first[name] - 1):+.1f} % "
                  f"| {100 * (last[name] / mid[name] - 1):+.1f} % | {after} | {q0:.0f} → {q1:.0f}: "
                  f"{100 * (q1 / q0 - 1):+.1f} % | {peak:.0f} |")
        # Which memory grew: a heap that grows while its allocations do not is fragmentation or a Python-side
        # leak; anonymous mappings are large buffers and library pools; shared memory is DDS's, bounded.
        print("\n| node | " + " | ".join(f"{k}, after warm-up → end [MB]" for k in KINDS) + " |")
        print("|---|" + "---|" * len(KINDS))
        for name in first:
            print(f"| {name} | " + " | ".join(f"{kinds0[name][k]:.0f} → {kinds1[name][k]:.0f}" for k in KINDS) + " |")
        # When each kind stepped up (2 MB or more from one sample to the next), to line up with the events below
        for name in first:
            steps = [f"{b[0] / 60:.1f} min {k} {b[3][name][k] - a[3][name][k]:+.0f}" for a, b in zip(warm, warm[1:])
                     for k in (*KINDS, "child processes") if b[3][name][k] - a[3][name][k] >= 2.0]
            if steps:
                print(f"{name} stepped up at: " + ", ".join(steps))
        # A node with child processes (the hindsight worker): which of the two grew
        for name in first:
            if kinds1[name]["child processes"] > 0 or kinds0[name]["child processes"] > 0:
                own0, own1 = first[name] - kinds0[name]["child processes"], last[name] - kinds1[name]["child processes"]
                print(f"{name}: its own process {own0:.0f} → {own1:.0f} MB, its child processes "
                      f"{kinds0[name]['child processes']:.0f} → {kinds1[name]['child processes']:.0f} MB")
        print("\n| stream | in the measured window | per second |")
        print("|---|---|---|")
        for k in c1:
            print(f"| {k} | {c1[k] - c0[k]} | {(c1[k] - c0[k]) / max(tb - ta, 1e-9):.1f} |")
        cam = c1["camera frames"] - c0["camera frames"]
        net = c1["network labels"] - c0["network labels"]
        online = c1["pseudo labels online"] - c0["pseudo labels online"]
        print(f"\nframes not segmented: {cam - net} of {cam}; frames without an online pseudo label: {cam - online}")
        if died:
            print("graph events: " + "; ".join(died))
        # What pose intake held at its worst, and when: a step in its RSS that comes with a rise here is
        # its frame sync's buffers filling while a partner stream lags, a high-water mark, not a leak.
        for e in read_events(out / "events.jsonl", "sync_high_water"):
            held = ", ".join(f"{s} {n}" for s, n in e["messages"].items())
            print(f"pose intake at {(e['t'] - wall0) / 60:5.1f} min: frame sync's high-water mark {held} "
                  f"messages; frames waiting for tf: {e['waiting_for_tf']}")
        # The mapper's largest map update so far: its DDS sample and array buffers are reused at their largest
        # size, so a new largest update can step the mapper's RSS up (the soaks of docs/benchmarks.md show
        # mapper steps that came without one).
        for e in read_events(out / "events.jsonl", "update_high_water"):
            if e["t"] - wall0 >= args.warmup:
                print(f"mapper at {(e['t'] - wall0) / 60:5.1f} min: largest map update so far {e['bytes'] / 1e6:.2f} MB "
                      f"({e['blocks']} blocks)")
        # Traced Python memory against the process's RSS: a step that the traced total does not follow lies in
        # C / C++ libraries or the allocator, not in Python objects or numpy arrays
        for name in traced:
            trace = [e for e in read_events(out / "events.jsonl", "memory_trace") if e["node"] == name]
            if not trace:
                print(f"{name}: no memory_trace events (did it start?)")
                continue
            print(f"\n{name}, traced Python memory (tracemalloc) against its own RSS:")
            for e in trace:
                print(f"  {(e['t'] - wall0) / 60:5.1f} min: RSS {e['rss_mb']:.0f} MB, traced {e['traced_mb']:.1f} MB "
                      f"(peak {e['peak_mb']:.1f})")
            if len(trace) > 1:
                print(f"  grew most from the first trace ({(trace[0]['t'] - wall0) / 60:.1f} min) to the last:")
                for line in trace[-1]["growth"]:
                    print(f"    {line['diff_mb']:+.2f} MB ({line['count_diff']:+d} blocks, now {line['mb']:.2f} MB) {line['where']}"
                          + (f", by {line['by']}" if line["by"] and line["by"] != line["where"] else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
