"""A time limit on destroying a process's DDS participant, for the short-lived processes that own one
(the ROS command-line verbs, the tests' own nodes).

Fast DDS 2.14 can spin forever in a participant's teardown when a discovery callback is in flight
(rmw's destroy_participant -> DomainParticipant::set_listener, a busy wait without timeout; cf.
eProsima/Fast-DDS#6513): seen once as a `./clseg topic echo` that never exited while other processes
started and stopped beside it, its main thread spinning in set_listener, two discovery threads waiting
on its mutex. It spins holding the GIL, so no Python thread or signal handler could end it;
faulthandler's watchdog is a C thread: it writes 'Timeout (…)!' and every thread's stack to stderr and
_exits with code 1. Nodes are not wrapped: their destroy_node saves maps and bags for as long as that
takes, and the launcher's shutdown timeout (SIGUSR1 for the stacks, then SIGKILL) bounds them.
"""
from __future__ import annotations

import faulthandler
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

# Normally well under a second; an environment variable so that a test can make it short.
TEARDOWN_TIMEOUT_S = float(os.environ.get("CLSEG_TEARDOWN_TIMEOUT_S", "10"))


@contextmanager
def bounded_teardown(timeout_s: float | None = None) -> Iterator[None]:
    """Run the block (destroy nodes, executors, contexts); if it has not finished after timeout_s
    (default TEARDOWN_TIMEOUT_S), the process ends with exit code 1. What was printed before is
    flushed first, so that it is not lost with the process."""
    sys.stdout.flush()
    sys.stderr.flush()
    faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT_S if timeout_s is None else timeout_s, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
