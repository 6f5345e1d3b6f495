"""`./clseg node list|info`: ros2 node's verbs over rclpy."""
from __future__ import annotations

import argparse
import sys
from collections import Counter

from clseg_tools.ros_cli.session import CliNode, add_spin_time, is_hidden, run_verb


def cmd_list(args: argparse.Namespace) -> int:
    with CliNode(args.spin_time) as cli:
        names = cli.discovered(lambda: sorted(fqn for fqn in _all_nodes(cli) if args.all or not is_hidden(fqn)))
    if args.count_nodes:
        print(len(names))
        return 0
    twice = sorted(n for n, k in Counter(names).items() if k > 1)
    if twice:  # two processes with one name: parameters and services then reach either
        print(f"WARNING: more than one node is named {', '.join(twice)}", file=sys.stderr)
    for name in names:
        print(name)
    return 0


def _all_nodes(cli: CliNode) -> list[str]:
    own = cli.node.get_fully_qualified_name()
    found = [f"{ns.rstrip('/')}/{n}" for n, ns in cli.node.get_node_names_and_namespaces()]
    return [n for n in found if n != own]


def cmd_info(args: argparse.Namespace) -> int:
    with CliNode(args.spin_time) as cli:
        target = cli.require_node(args.node)
        ns, _, name = target.rpartition("/")
        ns = ns or "/"
        node = cli.node
        # A list: the whole spin time. A node's endpoints do not come together: under load (a suite run
        # beside a soak) its publishers were there and its subscriptions and services not yet, 0.5 s
        # after the last change.
        sections = cli.discovered(lambda: [
            ("Subscribers", node.get_subscriber_names_and_types_by_node(name, ns)),
            ("Publishers", node.get_publisher_names_and_types_by_node(name, ns)),
            ("Service Servers", node.get_service_names_and_types_by_node(name, ns)),
            ("Service Clients", node.get_client_names_and_types_by_node(name, ns)),
        ])
    print(target)
    for title, entries in sections:
        print(f"  {title}:")
        for topic, types in sorted(entries):
            if args.include_hidden or not is_hidden(topic):
                print(f"    {topic}: {', '.join(types)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clseg node", description="ros2 node over rclpy: list, info")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="verb")
    p = verbs.add_parser("list", help="the running nodes")
    p.add_argument("-a", "--all", action="store_true", help="also hidden nodes (a '_' token, e.g. this CLI's)")
    p.add_argument("-c", "--count-nodes", action="store_true", help="only the number of nodes")
    p.set_defaults(fn=cmd_list)
    p = verbs.add_parser("info", help="a node's subscribers, publishers, service servers and clients")
    p.add_argument("node", help="node name, e.g. /mapper")
    p.add_argument("--include-hidden", action="store_true", help="also hidden topics and services")
    p.set_defaults(fn=cmd_info)
    for p in verbs.choices.values():
        add_spin_time(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_verb(args.fn, args)
