"""Recordings as users bring them: each variant of clseg_tools.broken_bags (QoS mismatch, split,
bare files, legacy type names, compressed, truncated, empty, ...) made from one source bag, then
read (`rosbags` alone, and clseg's reader), and played by the player node into the recorder node in
lockstep over DDS. Prints one table: messages claimed / read / recorded / lost, or the error text.

The source is the real 7-Scenes sequence when ../shared/data is there (converted first), else the
bundled sample's target bag cut to its first 30 frames.

    ./clseg bench bags [--source BAG] [--out DIR]
"""
from __future__ import annotations

import argparse
import io
import tempfile
from pathlib import Path
from typing import Any

import yaml
from rosbags.rosbag2 import Reader

from clseg_core.io import converters as cv
from clseg_core.io.bag_io import BagError, FrameBagWriter, read_frames
from clseg_core.io.bag_tools import info
from clseg_tools import broken_bags
from clseg_tools.launcher import GraphRunner, load_graph
from clseg_core.common.paths import ROOT

SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes-kinect"
PARAMS = ROOT / "params"


def default_source(scratch: Path) -> Path:
    if SEVEN_SCENES.is_dir():
        return cv.write_scenes(scratch / "seq-a", [cv.Scene("seq-a", lambda: cv.seven_scenes(SEVEN_SCENES / "seq-a"), 1)],
                               log=lambda m: None)
    src = ROOT / "bags" / "sample" / "target"
    out = scratch / "sample30"
    with FrameBagWriter(out) as w:
        for i, bf in enumerate(read_frames(src)):
            if i == 30:
                break
            w.write_frame(bf.frame, bf.task_id, bf.split)
    return out


def rosbags_alone(path: Path) -> str:
    try:
        r = Reader(path)
        r.open()
        try:
            return str(sum(1 for _ in r.messages()))
        finally:
            r.close()
    except Exception as exc:  # noqa: BLE001 - the table shows what rosbags says
        return f"error: {type(exc).__name__}"


def play_and_record(bag: Path, out: Path) -> tuple[int, dict, str]:
    """(player exit code, recorder custom data, launcher output)."""
    nodes = [{"name": "recorder", "executable": "recorder", "required": False,
              "params": [str(PARAMS / "recorder.yaml")],
              "parameters": {"output": str(out), "discovery_period": 0.2, "ack_topic": "/camera/color/camera_info"}},
             {"name": "player", "executable": "player", "params": [str(PARAMS / "player.yaml")],
              "parameters": {"bag": str(bag), "rate": 0.0, "wait_for_subscribers": True, "lockstep": True,
                             "lockstep_topic": "/camera/color/camera_info", "lockstep_nodes": ["recorder"]}}]
    graph = out.with_name(out.name + "_graph.yaml")
    graph.write_text(yaml.safe_dump({"graph": {"name": "bench_bags", "use_sim_time": True, "nodes": nodes}}))
    log = io.StringIO()
    code = GraphRunner(load_graph(graph), out=log).run()
    custom: dict[str, Any] = {}
    if (out / "metadata.yaml").exists():
        meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        custom = meta.get("custom_data") or {}
    return code, custom, log.getvalue()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="clseg bench bags", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", type=Path, default=None, help="a standard-layout bag (default: see above)")
    ap.add_argument("--out", type=Path, default=None, help="keep the variants and recordings here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="clseg_bench_bags_") as tmp:
        work = args.out or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        source = args.source or default_source(work)
        print(f"source {source}")
        rows = []
        for name, (what, _make) in broken_bags.VARIANTS.items():
            bag = broken_bags.make(name, source, work / "variants")
            try:
                s = info(bag)
                claimed = sum(t.expected for t in s.topics.values())
                readable = sum(t.readable for t in s.topics.values())
            except BagError as exc:
                rows.append((name, what, rosbags_alone(bag), "-", "-", "-", "-", f"{str(exc)[:110]}"))
                print(f"  {name}: {exc}")
                continue
            rec = work / "recorded" / name
            rec.parent.mkdir(exist_ok=True)
            if rec.exists():
                import shutil
                shutil.rmtree(rec)
            code, custom, log = play_and_record(bag, rec)
            played_topics = [t for t in s.topics if not t.startswith("/clock")]
            received = sum(int(custom.get(f"clseg.received.{t}", 0)) for t in played_topics)
            lost = sum(int(custom.get(f"clseg.lost.{t}", 0)) for t in played_topics)
            warnings = [ln.split("]: ", 1)[-1] for ln in log.splitlines() if "[player" in ln and "WARN" in ln]
            note = "; ".join(s.notes + warnings)[:160] or "-"
            rows.append((name, what, rosbags_alone(bag), str(claimed), str(readable), str(received), str(lost),
                         f"player exit {code}; {note}"))
            print(f"  {name}: claimed {claimed}, read {readable}, recorded {received}, lost {lost}, exit {code}")
        print("\n| variant | what | rosbags alone reads | claimed | clseg reads | recorded after playing | "
              "lost (recorder) | notes / error |")
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            print("| " + " | ".join(c.replace("|", "/") for c in r) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
