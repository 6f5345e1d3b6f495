"""One parameter table per node: name, type, default, range or choices, read-only, description.

A table is the only place a node parameter is defined. The node declares it from there
(`runtime.node.declare_table`), the tools that configure the core without a running node take their
defaults from there (`ParamTable.resolve`), and `docs/nodes/<node>.md` is generated from it
(`./clseg docs`; `tests/integration/test_param_tables.py` fails when a page is stale or a parameter file names
a parameter no table has).

The tables import nothing heavy (no rclpy, torch or Open3D): the launcher checks every graph against
them, and importing torch there cost each launch 8 s. So where a core class has a default of its own
(`TrainerConfig`, `BufferConfig`, `RefineConfig`, `SemanticMap`, `RgbdOdometry`), the table writes the
value and `tests/integration/test_param_tables.py` checks that the two agree.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Iterator, Mapping, Sequence

NODES = ("relay", "bandwidth", "player", "recorder", "pose_intake", "segmentation", "mapper", "pseudo_labels",
         "trainer", "foxglove_bridge")


def field_default(cls: type, name: str) -> Any:
    """The default of dataclass field `name` of `cls` (so that a table does not repeat it)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
            raise ValueError(f"{cls.__name__}.{name} has no default")
    raise ValueError(f"{cls.__name__} has no field '{name}'")


def arg_default(func: Any, name: str) -> Any:
    """The default of keyword argument `name` of `func` (a class: its constructor)."""
    import inspect
    param = inspect.signature(func).parameters.get(name)
    if param is None or param.default is inspect.Parameter.empty:
        raise ValueError(f"{getattr(func, '__name__', func)} has no argument '{name}' with a default")
    return param.default


@dataclass(frozen=True)
class Param:
    """One ROS parameter. `description` is the descriptor's one line; `doc` adds what the page says."""
    name: str
    default: Any
    description: str
    read_only: bool = False
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] = ()
    doc: str = ""
    shown_default: str = ""   # what the page shows where the default depends on the machine (a path)

    def __post_init__(self) -> None:
        if isinstance(self.default, tuple):
            object.__setattr__(self, "default", list(self.default))
        if self.choices and self.default not in self.choices:
            raise ValueError(f"parameter '{self.name}': default {self.default!r} is not one of {self.choices}")

    @property
    def type_name(self) -> str:
        """The ROS parameter type of the default."""
        d = self.default
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "int"
        if isinstance(d, float):
            return "double"
        if isinstance(d, str):
            return "string"
        if isinstance(d, list):
            inner = {bool: "bool", int: "integer", float: "double", str: "string"}[type(d[0])] if d else "string"
            return f"{inner}[]"
        raise TypeError(f"parameter '{self.name}': unsupported default {d!r}")

    def check(self, value: Any) -> Any:
        """`value` if it is allowed, else ValueError naming the parameter and what it accepts."""
        if self.choices and value not in self.choices:
            allowed = ", ".join(repr(c) for c in self.choices)
            raise ValueError(f"parameter {self.name} must be one of {allowed}, not {value!r}")
        if self.range is not None and not isinstance(value, (bool, str, list)) and \
                not self.range[0] <= value <= self.range[1]:
            raise ValueError(f"parameter {self.name} must be in [{self.range[0]}, {self.range[1]}], not {value!r}")
        return value


class ParamTable:
    """The parameters of one node, in the order its page lists them."""

    def __init__(self, node: str, params: Sequence[Param], summary: str = "") -> None:
        self.node = node
        self.summary = summary
        self.params: dict[str, Param] = {}
        for p in params:
            if p.name in self.params:
                raise ValueError(f"{node}: parameter '{p.name}' defined twice")
            self.params[p.name] = p

    def __iter__(self) -> Iterator[Param]:
        return iter(self.params.values())

    def __getitem__(self, name: str) -> Param:
        return self.params[name]

    def __contains__(self, name: object) -> bool:
        return name in self.params

    def defaults(self) -> dict[str, Any]:
        return {p.name: p.default for p in self}

    def resolve(self, values: Mapping[str, Any] | None = None, strict: bool = True) -> dict[str, Any]:
        """Every parameter's value: `values` where given (checked), the default elsewhere. A name the
        table does not have is an error (a typo in a parameter file would otherwise be ignored)."""
        values = dict(values or {})
        unknown = sorted(set(values) - set(self.params))
        if unknown and strict:
            raise ValueError(f"{self.node}: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(self.params)}")
        out = self.defaults()
        for name in self.params:
            if name in values:
                out[name] = self.params[name].check(values[name])
        return out

    def markdown(self) -> str:
        """The page's parameter table."""
        rows = ["| parameter | type | default | range / choices | read-only | description |",
                "|---|---|---|---|---|---|"]
        for p in self:
            if p.choices:
                allowed = ", ".join(f"`{c}`" if c else "`''`" for c in p.choices)
            elif p.range is not None:
                allowed = f"{_fmt(p.range[0])} … {_fmt(p.range[1])}"
            else:
                allowed = ""
            text = p.description.rstrip(".") + "." + (f" {p.doc}" if p.doc else "")
            rows.append(f"| `{p.name}` | {p.type_name} | {_default(p)} | {allowed} | {'yes' if p.read_only else ''} "
                        f"| {text.replace('|', '\\|')} |")
        return "\n".join(rows)


def _fmt(x: float) -> str:
    """A number as a parameter file would write it (a float keeps its point: 0.0, 1e-05)."""
    if not isinstance(x, float):
        return str(x)
    text = f"{x:g}"
    return text if any(c in text for c in ".en") else text + ".0"


def _default(p: Param) -> str:
    if p.shown_default:
        return f"`{p.shown_default}`"
    d = p.default
    if isinstance(d, list):
        d = [x for x in d if x != ""]
        return "`[" + ", ".join(str(x) for x in d) + "]`"
    if isinstance(d, bool):
        return f"`{str(d).lower()}`"
    if isinstance(d, str):
        return f"`{d}`" if d else "`''`"
    return f"`{_fmt(d)}`"


def table(node: str) -> ParamTable:
    """The table of `node` (one of NODES)."""
    import importlib
    if node not in NODES:
        raise ValueError(f"no parameter table for node '{node}'; nodes: {', '.join(NODES)}")
    return importlib.import_module(f"clseg_nodes.params.{node}").PARAMS
