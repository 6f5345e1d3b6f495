"""`./clseg param list|get|set|describe|dump`: ros2 param's verbs, through each node's standard
rcl_interfaces services (<node>/list_parameters, get_parameters, set_parameters, describe_parameters)."""
from __future__ import annotations

import argparse
from typing import Any

import yaml
from rcl_interfaces.msg import Parameter, ParameterDescriptor, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rclpy.parameter import parameter_value_to_python

from clseg_tools.ros_cli.session import CliError, CliNode, add_spin_time, is_hidden, run_verb

SERVICE_TIMEOUT_S = 5.0

# ros2 param get's labels
LABELS = {
    ParameterType.PARAMETER_BOOL: "Boolean value is:", ParameterType.PARAMETER_INTEGER: "Integer value is:",
    ParameterType.PARAMETER_DOUBLE: "Double value is:", ParameterType.PARAMETER_STRING: "String value is:",
    ParameterType.PARAMETER_BYTE_ARRAY: "Byte values are:", ParameterType.PARAMETER_BOOL_ARRAY: "Boolean values are:",
    ParameterType.PARAMETER_INTEGER_ARRAY: "Integer values are:",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "Double values are:",
    ParameterType.PARAMETER_STRING_ARRAY: "String values are:",
}
TYPE_NAMES = {ParameterType.PARAMETER_NOT_SET: "not set", ParameterType.PARAMETER_BOOL: "boolean",
              ParameterType.PARAMETER_INTEGER: "integer", ParameterType.PARAMETER_DOUBLE: "double",
              ParameterType.PARAMETER_STRING: "string", ParameterType.PARAMETER_BYTE_ARRAY: "byte array",
              ParameterType.PARAMETER_BOOL_ARRAY: "boolean array",
              ParameterType.PARAMETER_INTEGER_ARRAY: "integer array",
              ParameterType.PARAMETER_DOUBLE_ARRAY: "double array",
              ParameterType.PARAMETER_STRING_ARRAY: "string array"}


def call(cli: CliNode, node: str, srv_type: Any, suffix: str, request: Any) -> Any:
    """Call <node>/<suffix>, naming the service and the wait in a timeout."""
    name = f"{node}/{suffix}"
    client = cli.node.create_client(srv_type, name)
    try:
        if not client.wait_for_service(timeout_sec=SERVICE_TIMEOUT_S):
            raise CliError(f"timed out after {SERVICE_TIMEOUT_S:g} s waiting for the service {name} "
                           f"(is the node {node} running? nodes: {', '.join(cli.other_nodes()) or 'none'})")
        return cli.wait_future(client.call_async(request), SERVICE_TIMEOUT_S, f"the answer of {name}", client)
    finally:
        cli.node.destroy_client(client)


def list_names(cli: CliNode, node: str) -> list[str]:
    return sorted(call(cli, node, ListParameters, "list_parameters", ListParameters.Request()).result.names)


def get_values(cli: CliNode, node: str, names: list[str]) -> list[ParameterValue]:
    return list(call(cli, node, GetParameters, "get_parameters", GetParameters.Request(names=names)).values)


def describe(cli: CliNode, node: str, names: list[str]) -> list[ParameterDescriptor]:
    return list(call(cli, node, DescribeParameters, "describe_parameters",
                     DescribeParameters.Request(names=names)).descriptors)


def value_from_text(text: str, declared: int = ParameterType.PARAMETER_NOT_SET) -> ParameterValue:
    """The value of `param set`: the text parsed as YAML (as ros2 param set does: 5 is an integer, 5.0
    a double, [1, 2] an integer array, anything else a string), then converted to the declared type
    where that loses nothing: an integer for a double parameter, the text itself for a string one
    (ros2 param set refuses both with 'Wrong parameter type')."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        value = text
    P = ParameterType
    if declared == P.PARAMETER_STRING:
        value = text
    elif declared == P.PARAMETER_DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    elif declared == P.PARAMETER_DOUBLE_ARRAY and isinstance(value, list) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        value = [float(v) for v in value]
    out = ParameterValue()
    kinds = [(bool, P.PARAMETER_BOOL, "bool_value"), (int, P.PARAMETER_INTEGER, "integer_value"),
             (float, P.PARAMETER_DOUBLE, "double_value"), (str, P.PARAMETER_STRING, "string_value")]
    for py, ptype, attr in kinds:
        if isinstance(value, py):
            out.type = ptype
            setattr(out, attr, value)
            return out
    if isinstance(value, list) and value:
        arrays = [(bool, P.PARAMETER_BOOL_ARRAY, "bool_array_value"),
                  (int, P.PARAMETER_INTEGER_ARRAY, "integer_array_value"),
                  (float, P.PARAMETER_DOUBLE_ARRAY, "double_array_value"),
                  (str, P.PARAMETER_STRING_ARRAY, "string_array_value")]
        for py, ptype, attr in arrays:
            # bool is an int in Python: an integer array holds no booleans
            if all(isinstance(v, py) and (py is bool or not isinstance(v, bool)) for v in value):
                out.type = ptype
                setattr(out, attr, value)
                return out
    out.type, out.string_value = P.PARAMETER_STRING, text  # mappings, mixed lists, empty: the text as is
    return out


def cmd_list(args: argparse.Namespace) -> int:
    with CliNode(args.spin_time) as cli:
        if args.node:
            nodes = [cli.require_node(args.node)]
        else:
            nodes = [n for n in cli.discovered(cli.other_nodes) if not is_hidden(n)]
        for node in nodes:
            names = list_names(cli, node)
            if not args.node:
                print(f"{node}:")
            if args.param_type:
                types = [TYPE_NAMES.get(d.type, str(d.type)) for d in describe(cli, node, names)]
                names = [f"{n} (type: {t})" for n, t in zip(names, types)]
            for name in names:
                print(f"  {name}")
    return 0


def cmd_get(args: argparse.Namespace) -> int:
    with CliNode(args.spin_time) as cli:
        node = cli.require_node(args.node)
        value = get_values(cli, node, [args.name])
    if not value or value[0].type == ParameterType.PARAMETER_NOT_SET:
        raise CliError(f"Parameter not set: {node} has no parameter '{args.name}'")
    python = parameter_value_to_python(value[0])
    print(python if args.hide_type else f"{LABELS[value[0].type]} {python}")
    return 0


def cmd_set(args: argparse.Namespace) -> int:
    with CliNode(args.spin_time) as cli:
        node = cli.require_node(args.node)
        declared = describe(cli, node, [args.name])
        value = value_from_text(args.value, declared[0].type if declared else ParameterType.PARAMETER_NOT_SET)
        request = SetParameters.Request(parameters=[Parameter(name=args.name, value=value)])
        result = call(cli, node, SetParameters, "set_parameters", request).results[0]
        if not result.successful and declared and declared[0].type == ParameterType.PARAMETER_NOT_SET:
            # rclpy's reason for an undeclared name is "Invalid access to undeclared parameter(s): []"
            result.reason += f" ({node} has no parameter '{args.name}'; it has: {', '.join(list_names(cli, node))})"
    if not result.successful:
        raise CliError("Setting parameter failed" + (f": {result.reason}" if result.reason else ""))
    print("Set parameter successful")
    return 0


def cmd_describe(args: argparse.Namespace) -> int:
    with CliNode(args.spin_time) as cli:
        node = cli.require_node(args.node)
        descriptors = describe(cli, node, args.names)
    for name, d in zip(args.names, descriptors):
        print(f"Parameter name: {name}")
        print(f"  Type: {TYPE_NAMES.get(d.type, d.type)}")
        if d.description:
            print(f"  Description: {d.description}")
        lines = []
        if d.read_only:
            lines.append("Read only: true")
        for r in list(d.integer_range) + list(d.floating_point_range):
            lines += [f"Min value: {r.from_value}", f"Max value: {r.to_value}"] + (
                [f"Step: {r.step}"] if r.step else [])
        if d.additional_constraints:
            lines.append(d.additional_constraints)
        if lines:
            print("  Constraints:")
            for line in lines:
                print(f"    {line}")
    return 0


def cmd_dump(args: argparse.Namespace) -> int:
    """The node's parameters in the parameter-file layout (params/*.yaml): /node: ros__parameters: ..."""
    with CliNode(args.spin_time) as cli:
        node = cli.require_node(args.node)
        names = list_names(cli, node)
        values = get_values(cli, node, names)
    tree: dict[str, Any] = {}
    for name, value in zip(names, values):
        *parents, leaf = name.split(".")  # ros2 nests dotted names
        level = tree
        for part in parents:
            level = level.setdefault(part, {})
        level[leaf] = parameter_value_to_python(value)
    print(yaml.safe_dump({node: {"ros__parameters": tree}}, sort_keys=False, default_flow_style=False), end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clseg param", description="ros2 param over rclpy: list, get, set, "
                                     "describe, dump (through the node's parameter services)")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="verb")
    p = verbs.add_parser("list", help="parameter names of a node (of every node without NODE)")
    p.add_argument("node", nargs="?")
    p.add_argument("--param-type", action="store_true", help="each parameter's type")
    p.set_defaults(fn=cmd_list)
    p = verbs.add_parser("get", help="a parameter's value")
    p.add_argument("node")
    p.add_argument("name")
    p.add_argument("--hide-type", action="store_true", help="only the value")
    p.set_defaults(fn=cmd_get)
    p = verbs.add_parser("set", help="set a parameter (VALUE is YAML: 5, 0.5, true, [1, 2], text)")
    p.add_argument("node")
    p.add_argument("name")
    p.add_argument("value")
    p.set_defaults(fn=cmd_set)
    p = verbs.add_parser("describe", help="type, description, read-only and range of parameters")
    p.add_argument("node")
    p.add_argument("names", nargs="+")
    p.set_defaults(fn=cmd_describe)
    p = verbs.add_parser("dump", help="all parameters as a parameter file")
    p.add_argument("node")
    p.set_defaults(fn=cmd_dump)
    for p in verbs.choices.values():
        add_spin_time(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_verb(args.fn, args)
