"""Test isolation and shared fixtures.

The suite is in three folders (pytest.ini runs them in this order): `unit/` (ROS-free: no rclpy node,
no DDS), `integration/` (real nodes over DDS, one or a few at a time), `system/` (the whole graph:
evaluation, closed loop, two hosts, crash recovery). The shared helpers stay here in tests/
(ros_helpers, bag_fixtures, msg_fill), which pytest.ini puts on sys.path for all three.

Every test run gets its own ROS_DOMAIN_ID, localhost-only discovery and a temporary ROS log
directory, so that two runs on one machine (or a robot on the same network) do not talk to each
other. These are set before rclpy is imported anywhere, and child processes inherit them.
"""
from __future__ import annotations

import os
import random
import re
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

if "CLSEG_TEST_DOMAIN_ID" in os.environ:
    os.environ["ROS_DOMAIN_ID"] = os.environ["CLSEG_TEST_DOMAIN_ID"]
else:
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 100))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_LOG_DIR"] = tempfile.mkdtemp(prefix="clseg-test-roslog-")
os.environ.setdefault("CLSEG_ROOT", str(ROOT))

try:
    import clseg_core  # noqa: F401  (the colcon build's symlink to the sources, on the PYTHONPATH ./clseg sets)
except ImportError:  # `python -m pytest tests/unit` with nothing but the venv: the sources themselves
    sys.path.insert(0, str(ROOT / "clseg_nodes"))

# Test modules that need the colcon build (clseg_msgs, the node executables) say so by what they import.
_NEEDS_BUILD = re.compile(r"^\s*(from|import)\s+(clseg_msgs|clseg_nodes|clseg_tools|ros_helpers|integration)\b", re.M)
try:
    # a generated class, not just the package: the repository root is on sys.path (pytest.ini, `python -m`), and
    # there clseg_msgs/msg/ (the .msg sources) would import as an empty namespace package
    from clseg_msgs.msg import RGBDFrame  # noqa: F401  (built by colcon into ros2_ws/install)
    BUILD_ERROR = None
except ImportError as exc:
    BUILD_ERROR = str(exc)
    if os.environ.get("CLSEG_REQUIRE_BUILD"):  # `./clseg test`: the whole suite or nothing
        sys.exit(f"clseg_msgs is not importable ({exc}); run the tests with `./clseg test`, which builds "
                 "the workspace and sets the environment")
_skipped_modules: list[str] = []


def pytest_ignore_collect(collection_path, config):
    """Without a colcon build, only the ROS-free modules (clseg_core's tests) are collected, so the
    core can be tested with nothing but the venv: `python -m pytest tests/unit/test_synth.py`."""
    if BUILD_ERROR is None or collection_path.suffix != ".py" or not collection_path.name.startswith("test_"):
        return None
    if _NEEDS_BUILD.search(collection_path.read_text(errors="replace")):
        _skipped_modules.append(collection_path.name)
        return True
    return None


def pytest_terminal_summary(terminalreporter):
    if _skipped_modules:
        terminalreporter.write_line(
            f"clseg: {len(_skipped_modules)} test modules need the colcon build and were not collected "
            f"({BUILD_ERROR}); `./clseg test` runs them all: {', '.join(sorted(_skipped_modules))}", yellow=True)


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a test module: fast and steady on a shared machine (and the inference setting)."""
    import torch
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def pytest_report_header(config):
    return f"clseg: ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} (localhost only), ROS_LOG_DIR={os.environ['ROS_LOG_DIR']}"
