"""Test isolation and shared fixtures.

Every test run gets its own ROS_DOMAIN_ID, localhost-only discovery and a temporary ROS log
directory, so that two runs on one machine (or a robot on the same network) do not talk to each
other. These are set before rclpy is imported anywhere, and child processes inherit them.
"""
from __future__ import annotations

import os
import random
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
    import clseg_msgs.msg  # noqa: F401  (built by colcon into ros2_ws/install)
except ImportError as exc:  # pragma: no cover - a usage error, not a test result
    sys.exit(f"clseg_msgs is not importable ({exc}); run the tests with `./clseg test`, which builds "
             "the workspace and sets the environment")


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
