"""`./clseg service list|type|call`: ros2 service's verbs over rclpy, e.g.

    ./clseg service call /mapper/save_map clseg_msgs/srv/SaveMap "{path: /tmp/m}"
"""
from __future__ import annotations

import argparse
import time

from clseg_tools.ros_cli.convert import fill, interface_class, parse_yaml_values, type_name_of
from clseg_tools.ros_cli.session import CliError, CliNode, absolute, add_spin_time, listing, run_verb


def cmd_list(args: argparse.Namespace) -> int:
    with CliNode(args.spin_time) as cli:
        services = cli.discovered(lambda: cli.servers(args.include_hidden_services))
    if args.count_services:
        print(len(services))
        return 0
    for name, types in services.items():
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def cmd_type(args: argparse.Namespace) -> int:
    name = absolute(args.service)
    with CliNode(args.spin_time) as cli:
        cli.wait_until(lambda: name in cli.servers(True), cli.spin_time)
        services = cli.servers(True)
        if name not in services:
            raise CliError(f"unknown service {name}; services: {listing(list(cli.servers()))}")
    print("\n".join(services[name]))
    return 0


def cmd_call(args: argparse.Namespace) -> int:
    name = absolute(args.service)
    srv = interface_class(args.type, "srv")
    request = fill(srv.Request(), parse_yaml_values(args.values, "request"), f"{type_name_of(srv)} request")
    with CliNode(args.spin_time) as cli:
        client = cli.node.create_client(srv, name)
        if not client.service_is_ready():
            print("waiting for service to become available...", flush=True)
        if not client.wait_for_service(timeout_sec=args.timeout):
            # a server of another type never matches: say so rather than "not there"
            servers = cli.servers(True)
            if name in servers and type_name_of(srv) not in servers[name]:
                raise CliError(f"{name} is a {', '.join(servers[name])} service, not {type_name_of(srv)}")
            raise CliError(f"timed out after {args.timeout:g} s waiting for the service {name}; services: "
                           f"{listing(list(cli.servers()))}")
        while True:
            print(f"requester: making request: {request!r}\n", flush=True)
            t0 = time.monotonic()
            response = cli.wait_future(client.call_async(request), args.response_timeout, f"the response of {name}",
                                       client)
            print(f"response:\n{response!r}\n", flush=True)
            if args.verbose:
                print(f"({time.monotonic() - t0:.3f} s)\n", flush=True)
            if not args.rate:
                return 0
            time.sleep(max(0.0, 1.0 / args.rate - (time.monotonic() - t0)))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clseg service", description="ros2 service over rclpy: list, type, call")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="verb")
    p = verbs.add_parser("list", help="the services (-t with types)")
    p.add_argument("-t", "--show-types", action="store_true", help="each service's type")
    p.add_argument("-c", "--count-services", action="store_true", help="only the number of services")
    p.add_argument("--include-hidden-services", action="store_true", help="also services with a '_' token")
    p.set_defaults(fn=cmd_list)
    p = verbs.add_parser("type", help="a service's type")
    p.add_argument("service")
    p.set_defaults(fn=cmd_type)
    p = verbs.add_parser("call", help="call a service and print the request and the response")
    p.add_argument("service", help="e.g. /mapper/save_map")
    p.add_argument("type", help="pkg/srv/Type, e.g. clseg_msgs/srv/SaveMap")
    p.add_argument("values", nargs="?", help="the request's fields as YAML, e.g. \"{path: /tmp/m}\" (default: all defaults)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="wait at most S seconds for the service to appear (default 10)")
    p.add_argument("--response-timeout", type=float, default=300.0, metavar="S",
                   help="wait at most S seconds for the response (default 300)")
    p.add_argument("-r", "--rate", type=float, default=0.0, metavar="HZ",
                   help="call again HZ times a second until Ctrl-C (default: once)")
    p.add_argument("-v", "--verbose", action="store_true", help="also how long each call took")
    p.set_defaults(fn=cmd_call)
    for p in verbs.choices.values():
        add_spin_time(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_verb(args.fn, args, streaming=args.verb == "call" and args.rate > 0)
