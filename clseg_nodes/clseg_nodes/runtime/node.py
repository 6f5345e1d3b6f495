"""What every clseg node shares: parameter declaration with descriptors and the `main()` pattern."""
from __future__ import annotations

import faulthandler
import importlib
import signal
import sys
import time
from typing import Any, Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from clseg_core.common.allocator import release_freed_memory, retain_freed_memory
from clseg_core.common import memory_trace
from clseg_core.common.run_events import RunEvents
from clseg_nodes.params import ParamTable
from clseg_nodes.runtime import interrupt
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
)


class PipelinePublisher:
    """A publisher whose first message waits until DDS has matched it with every subscription the
    ROS graph already shows on its topic (up to `timeout` seconds).

    The graph (who subscribes) is known before the DDS endpoints are matched (who receives): a
    node that publishes the first frame of a run right after its subscribers appeared in the graph
    can lose it, more often on a loaded machine. `get_subscription_count()` counts matched
    subscriptions, `count_subscribers()` the graph's, so waiting for the first to reach the second
    closes that window. Only the first message waits; later subscribers are not waited for.
    """

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: Any, timeout: float = 5.0) -> None:
        self._node = node
        self._pub = node.create_publisher(msg_type, topic, qos)
        self._timeout = timeout
        self._waited = False

    def publish(self, msg: Any) -> None:
        if not self._waited:
            self._waited = True
            self.wait_matched()
        self._pub.publish(msg)

    def wait_matched(self, timeout: float | None = None) -> bool:
        """Until DDS has matched every subscription the graph shows (at most `timeout` s, the
        publisher's own by default); False, with a warning, when it gave up."""
        timeout = self._timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while True:
            matched, known = self._pub.get_subscription_count(), self._node.count_subscribers(self._pub.topic_name)
            if matched >= known:
                return True
            if time.monotonic() >= deadline:
                self._node.get_logger().warning(
                    f"{self._pub.topic_name}: {matched} of {known} subscriptions matched after {timeout:.0f} s; "
                    "publishing anyway")
                return False
            time.sleep(0.01)

    def __getattr__(self, name: str) -> Any:  # topic_name, qos_profile, get_subscription_count, ...
        return getattr(self._pub, name)


def declare(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    read_only: bool = False,
    int_range: tuple[int, int] | None = None,
    float_range: tuple[float, float] | None = None,
) -> Any:
    """Declare a parameter with a descriptor and return its value."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if int_range is not None:
        descriptor.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    if float_range is not None:
        descriptor.floating_point_range = [
            FloatingPointRange(from_value=float_range[0], to_value=float_range[1], step=0.0)
        ]
    return node.declare_parameter(name, default, descriptor).value


def declare_table(node: Node, table: ParamTable) -> dict[str, Any]:
    """Declare every parameter of `table` with its descriptor and return the values, each checked
    against its range and choices (ValueError naming it)."""
    values: dict[str, Any] = {}
    for p in table:
        int_range = float_range = None
        if p.range is not None and isinstance(p.default, int) and not isinstance(p.default, bool):
            int_range = (int(p.range[0]), int(p.range[1]))
        elif p.range is not None and isinstance(p.default, float):
            float_range = (float(p.range[0]), float(p.range[1]))
        text = p.description + (f" (one of: {', '.join(repr(c) for c in p.choices)})" if p.choices else "")
        values[p.name] = p.check(declare(node, p.name, p.default, text, read_only=p.read_only,
                                         int_range=int_range, float_range=float_range))
    return values


class InterfaceError(ValueError):
    """An unknown interface type, an unknown field or a value that does not fit its field."""


def interface_class(type_name: str, kind: str, noun: str | None = None) -> Any:
    """The generated class of 'pkg/<kind>/Name' ('pkg/Name' too), kind 'msg' or 'srv'.

    The error names the type and what is missing (the package, or the name in it), since a
    typo in a type is the most common mistake on a command line; `noun` words the kind in it
    (default: the kind itself, as ros2cli says "msg type")."""
    noun = noun or kind
    parts = type_name.strip("/").split("/")
    if len(parts) == 2:
        parts = [parts[0], kind, parts[1]]
    if len(parts) != 3 or not all(parts):
        raise InterfaceError(f"'{type_name}' is not a {noun} type of the form pkg/{kind}/Name")
    pkg, got_kind, name = parts
    if got_kind != kind:
        raise InterfaceError(f"'{type_name}' is a '{got_kind}' type; a {noun} type (pkg/{kind}/Name) is needed here")
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
    except ImportError as exc:
        raise InterfaceError(f"unknown {noun} type '{type_name}': no interface package '{pkg}' with {kind}s "
                             f"in this environment ({exc})") from exc
    cls = getattr(module, name, None)
    if not hasattr(cls, "Request" if kind == "srv" else "get_fields_and_field_types"):
        known = sorted(n for n in dir(module) if n[:1].isupper() and not n.endswith(("_Request", "_Response", "_Event")))
        raise InterfaceError(f"unknown {noun} type '{type_name}': {pkg}/{kind} has no '{name}' "
                             f"(it has: {', '.join(known) or 'nothing'})")
    return cls


def message_class(type_name: str) -> type:
    """The message class for 'pkg/msg/Type' (or 'pkg/Type'); rosidl_runtime_py is not on PyPI."""
    return interface_class(type_name, "msg", noun="message")


def _half_built_node(exc: BaseException) -> Node | None:
    """The Node whose constructor raised `exc`, found in the traceback (the outermost frame whose `self`
    is a Node). Its DDS participant, publishers and timers exist already; destroying it before
    rclpy.shutdown instead of leaving it to the interpreter's exit keeps a failed start as quick and as
    clean as a normal stop."""
    tb = exc.__traceback__
    while tb is not None:
        candidate = tb.tb_frame.f_locals.get("self")
        if isinstance(candidate, Node):
            return candidate
        tb = tb.tb_next
    return None


# Seconds between giving a node's free heap memory back to the kernel. The retained heap (allocator.py) keeps
# per-frame buffers mapped; without a release now and then it would also keep every one-off peak (a
# burst of queued frames while segmentation swaps weights, a large task's training batch) for the
# process's life. One release costs the next frame its page faults once (a few ms).
MEMORY_RELEASE_PERIOD_S = 30.0


def steady_clock() -> Clock:
    """The clock of every node's periodic timers (reports, flushes, discovery, memory release). A node's own clock is the bag's under use_sim_time
    (every replay graph): a timer on it fires at the bag's pace in lockstep, and never where the bag
    loops in less than its period (the sample's 13 s against the 30 s memory release: the soaks ran
    without it)."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def _trace_memory(node: Node) -> None:
    """Where CLSEG_TRACE_MEMORY asks for it (a soak's diagnosis), the run event memory_trace every period."""
    period = memory_trace.period_from_env()
    if period is None:
        return
    events = RunEvents.from_env(node.get_name())
    if events.path is None:
        node.get_logger().warning(f"{memory_trace.ENV} is set but CLSEG_EVENTS is not: no trace would be written, "
                                  "so none is taken; set CLSEG_EVENTS to a file for the memory_trace events")
        return
    trace = memory_trace.MemoryTrace()
    node.get_logger().info(f"tracing Python memory, a memory_trace event every {period:g} s to {events.path} "
                           f"({memory_trace.ENV})")
    node.create_timer(period, lambda: events.emit("memory_trace", **trace.sample()), clock=steady_clock())


def run(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Initialise rclpy, spin the node until Ctrl-C / SIGTERM, always destroy it.

    A node with a `finished` Future is spun until it completes (its exception, if any, fails the
    process). Returns the process exit code: 0 on a clean shutdown, 1 when the node failed; the failure is
    logged through the node's logger (or stderr when the node could not be constructed).
    """
    # SIGINT and SIGTERM raise KeyboardInterrupt in the spinning thread, so that the node is
    # destroyed (bags closed, files flushed) while its context is still valid.
    retain_freed_memory()  # per-frame buffers are reused instead of page-faulted in again
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    interrupt.install()
    # SIGUSR1 prints every thread's stack from C (no GIL, no Python handler needed): the launcher sends it
    # to a node that ignored SIGINT for its shutdown timeout, so a hang in C code says where it is.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    node: Node | None = None
    half_built: Node | None = None
    code = 0
    try:
        node = node_factory()
        node.create_timer(MEMORY_RELEASE_PERIOD_S, release_freed_memory, clock=steady_clock())
        _trace_memory(node)
        # A node that finishes on its own (the bag player) exposes a Future `finished`. The wait
        # times out every 0.1 s so that the Python signal handlers above get to run.
        finished = getattr(node, "finished", None)
        executor = rclpy.get_global_executor()
        executor.add_node(node)
        while rclpy.ok() and not interrupt.arrived() and not (finished is not None and finished.done()):
            executor.spin_once(timeout_sec=0.1)
        if finished is not None and finished.done() and finished.exception() is not None:
            raise finished.exception()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001 - report any failure with the node's name, then exit 1
        if node is not None and interrupt.arrived():
            # The stop signal's KeyboardInterrupt, raised while the executor was inside rclpy's C++ code,
            # comes out of pybind11 as another exception ("Unable to convert call argument ..."): a stop,
            # not a failure. Said, since a real failure at that moment would look the same.
            node.get_logger().warning(f"stopping on a signal; it interrupted: {type(exc).__name__}: {exc}")
        else:
            if node is not None:
                node.get_logger().fatal(f"{type(exc).__name__}: {exc}")
            else:
                print(f"[FATAL] node failed to start: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
                half_built = _half_built_node(exc)
            code = 1
    finally:
        interrupt.cleaning_up()
        if node is not None:
            node.destroy_node()
        if half_built is not None:
            # Node's own destroy_node: a subclass's override may use attributes its constructor never set.
            Node.destroy_node(half_built)
        if rclpy.ok():
            rclpy.shutdown()
    return code
