"""The command-line node every `./clseg topic|node|param|service` verb runs in, and what the verbs share:
discovery waits, name resolution, the QoS choice of echo / hz / bw, error and Ctrl-C handling.

There is no ros2 daemon here: each command discovers the graph itself. A command that looks for one
thing (a topic's publisher, a node, a service) stops waiting as soon as it is there; a list (and a
count) waits the whole --spin-time, since nothing tells when discovery is complete. Measured with
./clseg's Fast DDS profile on this machine: a new process sees the running nodes within 0.1 s when
nothing else started just before, and only after 1 to 3.4 s when other processes came and went in
the seconds before (each running node's periodic announcement then finds it, at its own phase),
hence a default spin time of 4 s."""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import Any, TypeVar

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSPresetProfiles, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from clseg_nodes.runtime import interrupt
from clseg_nodes.runtime.teardown import bounded_teardown
from clseg_tools.ros_cli.convert import InterfaceError

T = TypeVar("T")
DEFAULT_SPIN_TIME = 4.0


class CliError(Exception):
    """A user-facing failure: printed as one line, exit code 1."""


def add_spin_time(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--spin-time", type=float, default=DEFAULT_SPIN_TIME, metavar="S",
                        help=f"wait at most S seconds for discovery (default {DEFAULT_SPIN_TIME}; "
                             "less once the graph stops changing)")


def absolute(name: str) -> str:
    """'/x' for 'x': the CLI node has no namespace, so a relative name means the same thing."""
    return name if name.startswith("/") else "/" + name


def is_hidden(name: str) -> bool:
    """ROS hides names with a token that starts with '_' (our own node, action internals)."""
    return any(token.startswith("_") for token in name.split("/") if token)


def listing(names: list[str], limit: int = 30) -> str:
    shown = ", ".join(names[:limit])
    return (shown + f", ... ({len(names)} in all)" if len(names) > limit else shown) or "none"


_open_sessions: list[CliNode] = []   # created and not closed yet


class CliNode:
    """A hidden node (`_clseg_cli_<pid>`, no parameter services, no rosout) and its executor.

    Uses the environment ./clseg gives the nodes (ROS_DOMAIN_ID, discovery range, Fast DDS profile)."""

    def __init__(self, spin_time: float = DEFAULT_SPIN_TIME) -> None:
        self.spin_time = spin_time
        # Ctrl-C must raise KeyboardInterrupt here (rclpy's handler would shut the context down under us).
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(f"_clseg_cli_{os.getpid()}", start_parameter_services=False, enable_rosout=False)
        self.started = time.monotonic()  # discovery starts with the node's participant
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        _open_sessions.append(self)

    def close(self) -> None:
        """Destroy the node and its DDS participant; a teardown that hangs ends the process with exit
        code 1 (runtime/teardown.py says why it can). Once only."""
        if self not in _open_sessions:
            return
        sys.stdout.flush()       # first: a closed pipe raises here, and run_verb closes us again
        _open_sessions.remove(self)
        with bounded_teardown():
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            rclpy.try_shutdown()

    def __enter__(self) -> CliNode:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        # A failing verb's session is closed by run_verb after it has printed the error: the
        # teardown may end the process (see close), and the error line must be out by then.
        if exc_type is None:
            self.close()

    # --- discovery ----------------------------------------------------------------------
    def other_nodes(self) -> list[str]:
        own = self.node.get_fully_qualified_name()
        return sorted({fqn(n, ns) for n, ns in self.node.get_node_names_and_namespaces()} - {own})

    def discovered(self, query: Callable[[], T]) -> T:
        """query() after the whole spin time (since this node was created): for lists and counts."""
        time.sleep(max(0.0, self.started + self.spin_time - time.monotonic()))
        return query()

    def settle(self, query: Callable[[], T], quiet: float) -> T:
        """query() once its answer stayed the same for `quiet` s after other nodes were seen, or at the
        end of the spin time: for what arrives together (one node's endpoints)."""
        deadline = time.monotonic() + self.spin_time
        last, since = query(), time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.05)
            now = query()
            if now != last:
                last, since = now, time.monotonic()
            elif self.other_nodes() and time.monotonic() - since >= quiet:
                break
        return last

    def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)
        return True

    def spin_once(self, timeout_sec: float) -> None:
        """One executor step, then end the verb if Ctrl-C / SIGTERM came meanwhile."""
        self.executor.spin_once(timeout_sec=timeout_sec)
        interrupt.check()

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self.spin_once(min(left, 0.1))

    def wait_future(self, future: Any, timeout: float, what: str, client: Any = None) -> Any:
        """The future's result, spinning meanwhile; CliError naming `what` after `timeout` s, or as soon
        as the server of `client` has left the graph (a node that died while serving the call)."""
        deadline = time.monotonic() + timeout
        next_check = time.monotonic() + 0.5
        while not future.done():
            now = time.monotonic()
            if now >= deadline:
                raise CliError(f"timed out after {timeout:g} s waiting for {what}")
            if client is not None and now >= next_check:
                next_check = now + 0.5
                if not client.service_is_ready():
                    raise CliError(f"the server of {client.srv_name} left the graph before it answered "
                                   "(did the node die? see its log)")
            self.spin_once(0.1)
        return future.result()

    def topic_types(self, include_hidden: bool = False) -> dict[str, list[str]]:
        return {name: types for name, types in self.node.get_topic_names_and_types()
                if include_hidden or not is_hidden(name)}

    def topic_type(self, topic: str) -> str:
        """The one type of `topic`, after waiting for a publisher to be discovered (at most spin_time).

        A topic that only has subscribers gives its type too (the command then waits for a publisher,
        as ros2 topic echo does); an unknown topic is a CliError that lists the topics there are."""
        found = self.wait_until(lambda: self.node.count_publishers(topic) > 0, self.spin_time)
        types = self.topic_types(include_hidden=True).get(topic)
        if not types:
            raise CliError(f"no publishers on {topic}; topics: {listing(sorted(self.topic_types()))} "
                           f"(give the type to wait for one: {topic} pkg/msg/Type)")
        if len(types) > 1:
            raise CliError(f"{topic} has more than one type ({', '.join(types)}); give the type to use")
        if not found:
            print(f"no publishers on {topic} yet (it has subscribers of {types[0]}); waiting for one",
                  file=sys.stderr)
        return types[0]

    def servers(self, include_hidden: bool = False) -> dict[str, list[str]]:
        """Service name -> types of the service *servers* of the other nodes (the graph's plain service
        list also names the services that only have clients, this CLI's own included)."""
        own = self.node.get_fully_qualified_name()
        found: dict[str, set[str]] = {}
        for name, ns in self.node.get_node_names_and_namespaces():
            if fqn(name, ns) == own:
                continue
            try:
                entries = self.node.get_service_names_and_types_by_node(name, ns)
            except RuntimeError:  # the node left between the two calls
                continue
            for service, types in entries:
                if include_hidden or not is_hidden(service):
                    found.setdefault(service, set()).update(types)
        return {name: sorted(types) for name, types in sorted(found.items())}

    def require_node(self, name: str) -> str:
        """The fully qualified name of a node in the graph, waiting for it; CliError listing the nodes."""
        target = absolute(name)
        if not self.wait_until(lambda: target in self.other_nodes(), self.spin_time):
            raise CliError(f"node {target} not found after {self.spin_time:g} s; nodes: "
                           f"{listing([n for n in self.other_nodes() if not is_hidden(n)])}")
        return target


def fqn(name: str, namespace: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


# --- QoS of echo / hz / bw -------------------------------------------------------------------
def add_qos_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--qos-profile", choices=[k for k in QoSPresetProfiles.short_keys() if k != "unknown"],
                        help="start from this preset (default: adapt to the publishers)")
    parser.add_argument("--qos-depth", type=int, help="queue depth (default 10 or the preset's)")
    parser.add_argument("--qos-history", choices=["keep_last", "keep_all", "system_default"])
    parser.add_argument("--qos-reliability", choices=["reliable", "best_effort", "system_default", "best_available"],
                        help="default: reliable if every publisher is, else best effort")
    parser.add_argument("--qos-durability", choices=["transient_local", "volatile", "system_default", "best_available"],
                        help="default: transient local if every publisher is (latched topics), else volatile")


def choose_qos(node: Node, topic: str, args: argparse.Namespace) -> QoSProfile:
    """The subscription's QoS: what the user gave, the rest adapted to the publishers.

    Reliable only if every publisher is reliable (a best-effort writer does not match a reliable
    reader), transient local only if every publisher is (so that a latched topic's last message
    arrives; a transient-local reader does not match a volatile writer). ros2cli does the same."""
    if args.qos_profile:
        base = QoSPresetProfiles.get_from_short_key(args.qos_profile)
        qos = QoSProfile(history=base.history, depth=base.depth, reliability=base.reliability,
                         durability=base.durability)
    else:
        qos = QoSProfile(depth=10)
        pubs = node.get_publishers_info_by_topic(topic)
        reliable = bool(pubs) and all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
        latched = bool(pubs) and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
        qos.reliability = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
    if args.qos_depth is not None:
        qos.depth = args.qos_depth
    if args.qos_history:
        qos.history = HistoryPolicy.get_from_short_key(args.qos_history)
    if args.qos_reliability:
        qos.reliability = ReliabilityPolicy.get_from_short_key(args.qos_reliability)
    if args.qos_durability:
        qos.durability = DurabilityPolicy.get_from_short_key(args.qos_durability)
    return qos


def describe_qos(qos: QoSProfile) -> str:
    return f"{qos.reliability.name.lower()}, {qos.durability.name.lower()}, depth {qos.depth}"


# --- running a verb --------------------------------------------------------------------------
def run_verb(fn: Callable[[argparse.Namespace], int], args: argparse.Namespace, streaming: bool = False) -> int:
    """Run a verb: a CliError / InterfaceError is one 'error:' line and exit 1; Ctrl-C ends a streaming
    verb (echo, hz, bw, pub) with 0 as ros2cli does, any other with 130, and so does SIGTERM (`timeout 5
    ./clseg topic hz ...`, a script's kill); a closed pipe (`| head`) ends quietly."""
    interrupt.install()
    try:
        code = fn(args)
    except (CliError, InterfaceError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        code = 0 if streaming else 130
    except BrokenPipeError:
        # stdout is gone: point it at /dev/null so that the interpreter's final flush does not fail too
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = 0
    finally:
        try:
            for session in list(_open_sessions):    # those of a verb that failed (see CliNode.__exit__)
                session.close()
        except KeyboardInterrupt:                   # a second Ctrl-C: leave the rest to the exit
            pass
    return code
