"""SIGINT / SIGTERM as a KeyboardInterrupt that cannot be lost: the one handler of the nodes
(runtime.node.run) and of the ROS command-line verbs (clseg_tools.ros_cli).

Python runs a signal handler at whatever bytecode the main thread is at, and an exception raised inside
a ``__del__``, a weakref callback or a callback that rclpy's executor catches is printed and dropped
("Exception ignored in ..."): a node spun on after SIGINT until the launcher's SIGKILL, an echo printed
for 20 s. So the signal is remembered as well as raised, and the loops check the flag after every spin.
"""
from __future__ import annotations

import signal
import threading

_ARRIVED = threading.Event()       # SIGINT / SIGTERM arrived
_CLEANING_UP = threading.Event()   # the process is destroying its node: a later signal must not abort that


def _handler(signum: int, _frame: object) -> None:
    _ARRIVED.set()
    if not _CLEANING_UP.is_set():
        raise KeyboardInterrupt


def install() -> None:
    """Make SIGINT and SIGTERM raise KeyboardInterrupt in the main thread and set `arrived()`. Installed
    even where SIGINT came in ignored (a process that a non-interactive shell started in the background
    inherits SIG_IGN, and Python then leaves it so): `kill -INT` ends it everywhere."""
    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)


def arrived() -> bool:
    """Whether SIGINT / SIGTERM came, also where its KeyboardInterrupt was swallowed."""
    return _ARRIVED.is_set()


def check() -> None:
    """Raise KeyboardInterrupt if SIGINT / SIGTERM came, even if its exception was swallowed."""
    if _ARRIVED.is_set():
        raise KeyboardInterrupt


def cleaning_up() -> None:
    """From now on a signal is only remembered, not raised: the launcher's SIGTERM, 10 s after its SIGINT,
    used to interrupt a slow destroy_node and leave the process to be killed."""
    _CLEANING_UP.set()
