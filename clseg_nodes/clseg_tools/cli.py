"""`./clseg <command>`: the subcommands. bootstrap.py has set up the venv, the workspace and the
environment before this runs."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(os.environ.get("CLSEG_ROOT", Path(__file__).resolve().parents[2]))


def cmd_test(args: argparse.Namespace, extra: list[str]) -> int:
    """The whole test suite (pytest); exit code 5 (no test collected) counts as a failure."""
    cmd = [sys.executable, "-m", "pytest", *extra]  # pytest.ini: testpaths = tests
    code = subprocess.call(cmd, cwd=ROOT)
    if code == 5:
        print("[clseg] error: pytest collected no tests; the suite must run tests", file=sys.stderr)
        return 1
    return code


def cmd_launch(args: argparse.Namespace, extra: list[str]) -> int:
    from clseg_tools.launcher import launch
    return launch(Path(args.graph))


BENCHMARKS = {"transport": "clseg_tools.bench_transport", "player": "clseg_tools.bench_player",
              "segmentation": "clseg_tools.bench_segmentation", "segmentation_node": "clseg_tools.bench_segmentation_node",
              "mapper": "clseg_tools.bench_mapper"}


def cmd_bench(args: argparse.Namespace, extra: list[str]) -> int:
    module = BENCHMARKS[args.name]
    return subprocess.call([sys.executable, "-m", module, *extra], cwd=ROOT)


def cmd_convert(args: argparse.Namespace, extra: list[str]) -> int:
    from clseg_tools.convert import main as convert_main
    return convert_main(extra)


def cmd_bag(args: argparse.Namespace, extra: list[str]) -> int:
    from clseg_tools.bag_cli import main as bag_main
    return bag_main(extra)


def cmd_sheet(args: argparse.Namespace, extra: list[str]) -> int:
    from clseg_tools.sheet import main as sheet_main
    return sheet_main(extra)


def cmd_synth(args: argparse.Namespace, extra: list[str]) -> int:
    from clseg_tools.synth_cli import main as synth_main
    return synth_main(extra)


def cmd_train(args: argparse.Namespace, extra: list[str]) -> int:
    from clseg_tools.train_cli import main as train_main
    return train_main(extra)


def cmd_eval(args: argparse.Namespace, extra: list[str]) -> int:
    from clseg_tools.evaluate import main as eval_main
    return eval_main(extra)


def cmd_demo(args: argparse.Namespace, extra: list[str]) -> int:
    from clseg_tools.demo import demo
    return demo(extra)


def cmd_env(args: argparse.Namespace, extra: list[str]) -> int:
    """Print shell exports, so that a shell can run the nodes directly: eval "$(./clseg env)"."""
    for var in ("AMENT_PREFIX_PATH", "PYTHONPATH", "LD_LIBRARY_PATH", "PATH",
                "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "ROS_AUTOMATIC_DISCOVERY_RANGE", "CLSEG_ROOT"):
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
    sub.add_parser("demo", help="run the main job on the bundled sample").set_defaults(fn=cmd_demo)
    sub.add_parser("test", help="run the whole test suite (extra args go to pytest)").set_defaults(fn=cmd_test)
    p = sub.add_parser("launch", help="start a node graph: ./clseg launch params/<graph>.yaml")
    p.add_argument("graph")
    p.set_defaults(fn=cmd_launch)
    sub.add_parser("convert", help="dataset layouts -> standard bag (./clseg convert -h)", add_help=False
                   ).set_defaults(fn=cmd_convert)
    sub.add_parser("bag", help="bag info / compare / repair (./clseg bag -h)", add_help=False).set_defaults(fn=cmd_bag)
    sub.add_parser("sheet", help="contact sheet PNG of bags (./clseg sheet -h)", add_help=False).set_defaults(fn=cmd_sheet)
    sub.add_parser("synth", help="synthetic rooms with exact labels (./clseg synth -h)", add_help=False).set_defaults(fn=cmd_synth)
    sub.add_parser("train", help="supervised Fast-SCNN training from bags (./clseg train -h)", add_help=False).set_defaults(fn=cmd_train)
    sub.add_parser("eval", help="bag-in / bag-out evaluation (./clseg eval -h)", add_help=False).set_defaults(fn=cmd_eval)
    p = sub.add_parser("bench", help="run a benchmark script (extra args go to it)")
    p.add_argument("name", choices=sorted(BENCHMARKS))
    p.set_defaults(fn=cmd_bench)
    sub.add_parser("env", help="print shell exports for running nodes by hand").set_defaults(fn=cmd_env)
    sub.add_parser("lock", help="re-pin requirements.lock from requirements.in").set_defaults(fn=cmd_lock)
    args, extra = parser.parse_known_args(argv)
    if extra and args.command not in ("test", "bench", "demo", "convert", "bag", "sheet", "synth", "train", "eval"):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args.fn(args, extra)


if __name__ == "__main__":
    raise SystemExit(main())
