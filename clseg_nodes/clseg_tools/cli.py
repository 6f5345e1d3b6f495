"""`./clseg <command>`: the subcommands. bootstrap.py has set up the venv, the workspace and the
environment before this runs."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.common.paths import ROOT



def cmd_test(args: argparse.Namespace, extra: list[str]) -> int:
    """Lint (ruff, ruff.toml), type check (mypy, mypy.ini), then the whole test suite (pytest); exit
    code 5 (no test collected) counts as a failure."""
    lint = subprocess.call([sys.executable, "-m", "ruff", "check", "--quiet", "clseg_nodes", "benchmarks", "tests"], cwd=ROOT)
    if lint != 0:
        print("[clseg] error: lint failed (above); `ruff check --fix` repairs most findings", file=sys.stderr)
        return lint
    types = subprocess.call([sys.executable, "-m", "mypy"], cwd=ROOT)  # mypy.ini: which packages, which settings
    if types != 0:
        print("[clseg] error: type check failed (above); `python -m mypy` in the repository root repeats it",
              file=sys.stderr)
        return types
    cmd = [sys.executable, "-m", "pytest", *extra]  # pytest.ini: testpaths = tests/{unit,integration,system}
    code = subprocess.call(cmd, cwd=ROOT, env={**os.environ, "CLSEG_REQUIRE_BUILD": "1"})
    if code == 5:
        print("[clseg] error: pytest collected no tests; the suite must run tests", file=sys.stderr)
        return 1
    return code


def cmd_launch(args: argparse.Namespace, extra: list[str]) -> int:
    from clseg_tools.launcher import launch
    return launch(Path(args.graph))


BENCHMARKS = {"transport": "benchmarks.bench_transport", "player": "benchmarks.bench_player",
              "segmentation": "benchmarks.bench_segmentation", "segmentation_node": "benchmarks.bench_segmentation_node",
              "mapper": "benchmarks.bench_mapper", "map_updates": "benchmarks.bench_map_updates", "keyframe": "benchmarks.bench_keyframe", "mesh": "benchmarks.bench_mesh", "trainer": "benchmarks.bench_trainer",
              "odometry": "benchmarks.bench_odometry", "output_scale": "benchmarks.bench_output_scale",
              "pretrain": "benchmarks.bench_pretrain", "pseudo_labels": "benchmarks.bench_pseudo_labels",
              "adapt": "benchmarks.bench_adapt", "bags": "benchmarks.bench_bags",
              "soak": "benchmarks.bench_soak", "live": "benchmarks.bench_live",
              "swap_memory": "benchmarks.bench_swap_memory"}


def cmd_bench(args: argparse.Namespace, extra: list[str]) -> int:
    module = BENCHMARKS[args.name]
    # benchmarks/ is not installed: `python -m` finds it in the repository root, the working directory
    return subprocess.call([sys.executable, "-m", module, *extra], cwd=ROOT)


# Subcommands that hand all their arguments to a module's main(argv) (each has its own -h).
DELEGATES = {
    "demo": ("clseg_tools.demo", "demo", "run the main job on the bundled sample"),
    "convert": ("clseg_tools.convert", "main", "dataset layouts -> standard bag"),
    "bag": ("clseg_tools.bag_cli", "main", "bag info / compare / repair"),
    "sheet": ("clseg_tools.sheet", "main", "contact sheet PNG of bags"),
    "synth": ("clseg_tools.synth_cli", "main", "synthetic rooms with exact labels"),
    "train": ("clseg_tools.train_cli", "main", "supervised Fast-SCNN training from bags"),
    "eval": ("clseg_tools.eval.cli", "main", "bag-in / bag-out evaluation"),
    "docs": ("clseg_tools.node_docs", "main", "write the nodes' parameter tables into docs/nodes/"),
    # ros2cli's verbs over rclpy (ros2cli is not on PyPI); docs/ros_cli.md
    "topic": ("clseg_tools.ros_cli.topic", "main", "ros2 topic: list / info / echo / hz / bw / pub"),
    "node": ("clseg_tools.ros_cli.node", "main", "ros2 node: list / info"),
    "param": ("clseg_tools.ros_cli.param", "main", "ros2 param: list / get / set / describe / dump"),
    "service": ("clseg_tools.ros_cli.service", "main", "ros2 service: list / type / call"),
}


def cmd_delegate(args: argparse.Namespace, extra: list[str]) -> int:
    import importlib
    module, func, _ = DELEGATES[args.command]
    return getattr(importlib.import_module(module), func)(extra)


def cmd_env(args: argparse.Namespace, extra: list[str]) -> int:
    """Print shell exports, so that a shell can run the nodes directly: eval "$(./clseg env)"."""
    for var in ("AMENT_PREFIX_PATH", "PYTHONPATH", "LD_LIBRARY_PATH", "PATH",
                "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE",
                "CLSEG_ROOT"):
        print(f"export {var}='{os.environ.get(var, '')}'")
    return 0


def cmd_lock(args: argparse.Namespace, extra: list[str]) -> int:
    """Resolve requirements.in against the index and pin every resolved package in requirements.lock.

    The pins come from pip's resolution report, not from `pip freeze`: the ROS wheels also leave
    .egg-info metadata of names that are not on the index (rclpy, std_msgs, ...), which a frozen
    lock would then fail to install.
    """
    import json
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        subprocess.check_call([sys.executable, "-m", "pip", "install", "-q", "--dry-run", "--ignore-installed",
                               "--report", str(report), "-r", str(ROOT / "requirements.in")])
        resolved = json.loads(report.read_text())["install"]
    pins = sorted(f"{it['metadata']['name']}=={it['metadata']['version']}" for it in resolved)
    (ROOT / "requirements.lock").write_text(
        "# Generated from requirements.in by `./clseg lock`; install with: pip install -r requirements.lock\n"
        + "\n".join(pins) + "\n")
    print(f"[clseg] requirements.lock: {len(pins)} pinned packages")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="clseg", description="On-robot continual adaptation of semantic segmentation.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="command")
    sub.add_parser("test", help="lint, type check, then the whole test suite (extra args go to pytest)").set_defaults(fn=cmd_test)
    p = sub.add_parser("launch", help="start a node graph: ./clseg launch params/<graph>.yaml")
    p.add_argument("graph")
    p.set_defaults(fn=cmd_launch)
    for name, (_, _, text) in DELEGATES.items():
        sub.add_parser(name, help=f"{text} (./clseg {name} -h)", add_help=False).set_defaults(fn=cmd_delegate)
    p = sub.add_parser("bench", help="run a benchmark script (extra args go to it)")
    p.add_argument("name", choices=sorted(BENCHMARKS))
    p.set_defaults(fn=cmd_bench)
    sub.add_parser("env", help="print shell exports for running nodes by hand").set_defaults(fn=cmd_env)
    sub.add_parser("lock", help="re-pin requirements.lock from requirements.in").set_defaults(fn=cmd_lock)

    def cmd_help(args: argparse.Namespace, extra: list[str]) -> int:
        parser.print_help()
        return 0
    sub.add_parser("help", help="this list").set_defaults(fn=cmd_help)
    args, extra = parser.parse_known_args(argv)
    if extra and args.command not in ("test", "bench", *DELEGATES):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    retain_freed_memory()  # training, evaluation and benchmarks run in this process
    return args.fn(args, extra)


if __name__ == "__main__":
    raise SystemExit(main())
