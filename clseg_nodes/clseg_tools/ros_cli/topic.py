"""`./clseg topic list|info|echo|hz|bw|pub`: ros2 topic's verbs and arguments, over rclpy (ros2cli is not on PyPI)."""
from __future__ import annotations

import argparse
import math
import sys
import time
from collections import deque
from typing import Any

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSPresetProfiles, QoSProfile, ReliabilityPolicy

from clseg_tools.ros_cli.convert import (
    DEFAULT_TRUNCATE,
    check_field_path,
    field_value,
    fill,
    interface_class,
    parse_yaml_values,
    to_csv,
    to_yaml,
)
from clseg_tools.ros_cli.session import (
    CliError,
    CliNode,
    absolute,
    add_qos_arguments,
    add_spin_time,
    choose_qos,
    describe_qos,
    listing,
    run_verb,
)

PRINT_PERIOD_S = 1.0  # hz / bw print once a second, as ros2 topic hz does


def cmd_list(args: argparse.Namespace) -> int:
    with CliNode(args.spin_time) as cli:
        topics = cli.discovered(lambda: sorted(cli.topic_types(args.include_hidden_topics).items()))
    if args.count_topics:
        print(len(topics))
        return 0
    for name, types in topics:
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    topic = absolute(args.topic)
    with CliNode(args.spin_time) as cli:
        node = cli.node
        info = cli.discovered(lambda: (cli.topic_types(True).get(topic),
                                       sorted(str(p) for p in node.get_publishers_info_by_topic(topic)),
                                       sorted(str(s) for s in node.get_subscriptions_info_by_topic(topic))))
        types, pubs, subs = info
        if not types:
            raise CliError(f"unknown topic {topic}; topics: {listing(sorted(cli.topic_types()))}")
        print(f"Type: {', '.join(types)}")
        if args.verbose:
            print()
        print(f"Publisher count: {len(pubs)}")
        if args.verbose:
            print()
            for text in pubs:
                print(text + "\n")
        print(f"Subscription count: {len(subs)}")
        if args.verbose:
            print()
            for text in subs:
                print(text + "\n")
    return 0


def _subscribe_setup(cli: CliNode, args: argparse.Namespace) -> tuple[str, Any, Any]:
    """Topic name, message class and QoS for echo / hz / bw: the type given or the graph's, and the
    QoS adapted to the publishers discovered by then."""
    topic = absolute(args.topic)
    type_name = args.type or cli.topic_type(topic)
    cls = interface_class(type_name, "msg")
    if args.type:  # wait for the publishers anyway: the QoS is chosen from them
        cli.wait_until(lambda: cli.node.count_publishers(topic) > 0, cli.spin_time)
    if cli.node.count_publishers(topic):
        # Publishers of one node arrive together; of several nodes, one after another: let them settle.
        cli.settle(lambda: len(cli.node.get_publishers_info_by_topic(topic)), quiet=0.3)
    qos = choose_qos(cli.node, topic, args)
    if args.verbose:
        print(f"subscribing to {topic} [{type_name}] with QoS {describe_qos(qos)}", file=sys.stderr)
    return topic, cls, qos


def cmd_echo(args: argparse.Namespace) -> int:
    path = [p for p in (args.field or "").split(".") if p]
    truncate = None if args.full_length else args.truncate_length
    with CliNode(args.spin_time) as cli:
        topic, cls, qos = _subscribe_setup(cli, args)
        if path:
            check_field_path(cls, path)
        received = 0

        def on_message(msg: Any) -> None:
            nonlocal received
            if args.once and received:
                return
            received += 1
            value = field_value(msg, path)
            if args.csv:
                text = to_csv(value, truncate, args.no_arr, args.no_str)
            else:
                text = to_yaml(value, truncate=truncate, no_arr=args.no_arr, no_str=args.no_str) + "---"
            print(text, flush=True)

        cli.node.create_subscription(cls, topic, on_message, qos)
        deadline = time.monotonic() + args.timeout if args.timeout else math.inf
        while not (args.once and received) and time.monotonic() < deadline:
            cli.spin_once(0.1)
        if not received:
            raise CliError(f"no message on {topic} within {args.timeout:g} s (QoS {describe_qos(qos)})")
    return 0


class RateWindow:
    """Arrival times (and sizes) of the last `window` messages: the figures of ros2 topic hz / bw."""

    def __init__(self, window: int) -> None:
        self.times: deque[float] = deque(maxlen=window)
        self.sizes: deque[int] = deque(maxlen=window)
        self.total = 0

    def add(self, t: float, size: int) -> None:
        self.times.append(t)
        self.sizes.append(size)
        self.total += 1

    def rate_lines(self) -> str | None:
        """ros2 topic hz's two lines, or None before there are two messages."""
        if len(self.times) < 2:
            return None
        ts = list(self.times)
        gaps = [b - a for a, b in zip(ts, ts[1:])]
        mean = sum(gaps) / len(gaps)
        std = math.sqrt(sum((g - mean) ** 2 for g in gaps) / len(gaps))
        rate = 1.0 / mean if mean > 0 else math.inf
        return (f"average rate: {rate:.3f}\n"
                f"\tmin: {min(gaps):.3f}s max: {max(gaps):.3f}s std dev: {std:.5f}s window: {len(ts)}")

    def bw_lines(self) -> str | None:
        """ros2 topic bw's two lines, or None before there are two messages."""
        if len(self.times) < 2:
            return None
        span = self.times[-1] - self.times[0]
        sizes = list(self.sizes)
        per_s = sum(sizes[1:]) / span if span > 0 else math.inf  # the bytes that arrived within the span
        return (f"{human_bytes(per_s)}/s from {len(sizes)} messages\n"
                f"\tMessage size mean: {human_bytes(sum(sizes) / len(sizes))} min: {human_bytes(min(sizes))} "
                f"max: {human_bytes(max(sizes))}")


def human_bytes(n: float) -> str:
    for unit, scale in (("MB", 1e6), ("KB", 1e3)):
        if n >= scale:
            return f"{n / scale:.2f} {unit}"
    return f"{n:.0f} B"


def _measure(args: argparse.Namespace, lines: str) -> int:
    """hz and bw: a raw subscription (no deserialisation, so an image topic costs little), one report
    a second until Ctrl-C or --duration."""
    with CliNode(args.spin_time) as cli:
        topic, cls, qos = _subscribe_setup(cli, args)
        if not (args.qos_durability or args.qos_profile):
            # Volatile, as ros2cli's hz and bw are (sensor-data QoS): a transient-local reader is handed the
            # writer's whole history at once when it matches (clseg's pipeline topics keep 10-100 messages),
            # and that burst would be counted as a rate.
            qos.durability = DurabilityPolicy.VOLATILE
        window = RateWindow(args.window)
        cli.node.create_subscription(cls, topic, lambda raw: window.add(time.monotonic(), len(raw)), qos,  # type: ignore[arg-type]  # rclpy's hint: the callback's MsgType is unbound
                                     raw=True)
        if lines == "bw_lines":
            print(f"Subscribed to [{topic}]", flush=True)
        end = time.monotonic() + args.duration if args.duration else math.inf
        next_print, seen = time.monotonic() + PRINT_PERIOD_S, 0
        while time.monotonic() < end:
            cli.spin_once(0.05)
            if time.monotonic() >= next_print:
                next_print += PRINT_PERIOD_S
                text = getattr(window, lines)() if window.total > seen else None
                print(text if text else "no new messages", flush=True)
                seen = window.total
    return 0


def cmd_hz(args: argparse.Namespace) -> int:
    return _measure(args, "rate_lines")


def cmd_bw(args: argparse.Namespace) -> int:
    return _measure(args, "bw_lines")


def cmd_pub(args: argparse.Namespace) -> int:
    """Publish a message given as YAML (ros2 topic pub). The default QoS is reliable and transient
    local, the writer every reader matches: clseg's pipeline and latched topics have transient-local
    readers, which a volatile writer (ros2 topic pub's default) never reaches."""
    topic = absolute(args.topic)
    cls = interface_class(args.type, "msg")
    msg = fill(cls(), parse_yaml_values(args.values, "message"))
    times = 1 if args.once else args.times
    wait = args.wait_matching_subscriptions if args.wait_matching_subscriptions is not None else (1 if times else 0)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    if args.qos_profile:
        preset = QoSPresetProfiles.get_from_short_key(args.qos_profile)
        qos = QoSProfile(history=preset.history, depth=preset.depth, reliability=preset.reliability,
                         durability=preset.durability)
    if args.qos_depth is not None:
        qos.depth = args.qos_depth
    if args.qos_reliability:
        qos.reliability = ReliabilityPolicy.get_from_short_key(args.qos_reliability)
    if args.qos_durability:
        qos.durability = DurabilityPolicy.get_from_short_key(args.qos_durability)
    with CliNode(args.spin_time) as cli:
        pub = cli.node.create_publisher(cls, topic, qos)
        if wait:
            print(f"Waiting for at least {wait} matching subscription(s)...", flush=True)
            while pub.get_subscription_count() < wait:
                cli.spin_once(0.1)
        print("publisher: beginning loop", flush=True)
        count, next_at = 0, time.monotonic()
        while True:
            count += 1
            pub.publish(msg)
            if args.print and count % args.print == 0:
                print(f"publishing #{count}: {msg!r}\n", flush=True)
            if times and count >= times:
                break
            next_at += 1.0 / args.rate
            while (left := next_at - time.monotonic()) > 0:
                cli.spin_once(min(left, 0.1))
        pub.wait_for_all_acked(Duration(seconds=args.keep_alive))  # delivered before the process ends
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clseg topic", description="ros2 topic over rclpy: list, info, echo, hz, bw, pub")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="verb")
    p = verbs.add_parser("list", help="the topics (-t with types)")
    p.add_argument("-t", "--show-types", action="store_true", help="each topic's type")
    p.add_argument("-c", "--count-topics", action="store_true", help="only the number of topics")
    p.add_argument("--include-hidden-topics", action="store_true", help="also topics with a '_' token")
    p.set_defaults(fn=cmd_list)
    p = verbs.add_parser("info", help="type, publisher / subscription counts (-v: endpoints and QoS)")
    p.add_argument("topic")
    p.add_argument("-v", "--verbose", action="store_true", help="node, GID and QoS of every endpoint")
    p.set_defaults(fn=cmd_info)
    for name, text in (("echo", "print the messages as YAML"), ("hz", "message rate"), ("bw", "bandwidth")):
        p = verbs.add_parser(name, help=text)
        p.add_argument("topic")
        p.add_argument("type", nargs="?", help="pkg/msg/Type (default: the topic's type in the graph)")
        add_qos_arguments(p)
        p.add_argument("-v", "--verbose", action="store_true", help="say which QoS the subscription uses")
        p.set_defaults(fn={"echo": cmd_echo, "hz": cmd_hz, "bw": cmd_bw}[name], streaming=True)
        if name == "echo":
            p.add_argument("--once", action="store_true", help="print one message and exit")
            p.add_argument("--timeout", type=float, default=0.0, metavar="S",
                           help="exit 1 when no message came within S seconds (default: wait for ever)")
            p.add_argument("--field", metavar="A.B", help="print only this field of each message")
            p.add_argument("--csv", action="store_true", help="one comma-separated line per message")
            p.add_argument("--no-arr", action="store_true", help="arrays as '<sequence type: T, length: N>'")
            p.add_argument("--no-str", action="store_true", help="strings as '<string length: N>'")
            p.add_argument("-l", "--truncate-length", type=int, default=DEFAULT_TRUNCATE, metavar="N",
                           help=f"cut arrays and strings after N items (default {DEFAULT_TRUNCATE})")
            p.add_argument("-f", "--full-length", action="store_true", help="never cut arrays and strings")
        else:
            default = 10000 if name == "hz" else 100
            p.add_argument("-w", "--window", type=int, default=default, metavar="N",
                           help=f"compute over the last N messages (default {default})")
            p.add_argument("--duration", type=float, default=0.0, metavar="S",
                           help="stop after S seconds (default: until Ctrl-C)")
    p = verbs.add_parser("pub", help="publish a message given as YAML")
    p.add_argument("topic")
    p.add_argument("type", help="pkg/msg/Type")
    p.add_argument("values", nargs="?", help="the message's fields as YAML, e.g. \"{task_id: 1}\" (default: all defaults)")
    p.add_argument("-r", "--rate", type=float, default=1.0, metavar="HZ", help="messages a second (default 1)")
    p.add_argument("-1", "--once", action="store_true", help="publish one message and exit")
    p.add_argument("-t", "--times", type=int, default=0, metavar="N", help="publish N messages and exit")
    p.add_argument("-w", "--wait-matching-subscriptions", type=int, metavar="N",
                   help="first wait for N matched subscriptions (default 1 with --once / --times, else 0)")
    p.add_argument("-p", "--print", type=int, default=1, metavar="N", help="print every N-th message (0: none)")
    p.add_argument("--keep-alive", type=float, default=2.0, metavar="S",
                   help="at the end wait at most S seconds until the subscribers acknowledged (default 2)")
    p.add_argument("--qos-profile", choices=[k for k in QoSPresetProfiles.short_keys() if k != "unknown"])
    p.add_argument("--qos-depth", type=int)
    p.add_argument("--qos-reliability", choices=["reliable", "best_effort", "system_default"],
                   help="default reliable")
    p.add_argument("--qos-durability", choices=["transient_local", "volatile", "system_default"],
                   help="default transient_local")
    p.set_defaults(fn=cmd_pub, streaming=True)
    for p in verbs.choices.values():
        add_spin_time(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_verb(args.fn, args, streaming=getattr(args, "streaming", False))
