"""A graph file running in a thread of this process beside a probe node spun here (the whole-graph
benchmarks: `bench soak`, `bench live`); both are stopped together, also on an exception, Ctrl-C or SIGTERM."""
from __future__ import annotations

import io
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, TypeVar

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from clseg_tools.launcher import GraphRunner, load_graph, sigterm_as_interrupt
from benchmarks.spinning import BackgroundSpinner


ProbeT = TypeVar("ProbeT", bound=Node)


@dataclass
class RunningGraph(Generic[ProbeT]):
    runner: GraphRunner        # runner.procs: the node processes
    probe: ProbeT
    thread: threading.Thread   # alive while the graph runs
    log: io.StringIO           # the launcher's output


@contextmanager
def graph_with_probe(graph_file: Path, make_probe: Callable[[], ProbeT]) -> Iterator[RunningGraph[ProbeT]]:
    log = io.StringIO()
    runner = GraphRunner(load_graph(graph_file), out=log)
    # rclpy's own SIGINT handler would swallow Ctrl-C: the caller handles it (KeyboardInterrupt)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    probe = make_probe()
    spinner = BackgroundSpinner(probe)  # spinning before the graph starts: it sees the first messages
    thread = threading.Thread(target=runner.run, daemon=True)
    thread.start()
    try:
        with sigterm_as_interrupt():     # SIGTERM ends the benchmark as Ctrl-C does, nodes stopped below
            yield RunningGraph(runner, probe, thread, log)
    finally:
        runner.request_stop()
        thread.join(timeout=120)
        spinner.stop()
        probe.destroy_node()
        rclpy.shutdown()
