"""Messages to YAML / CSV and YAML to messages, with ros2cli's output conventions.

rosidl_runtime_py (what ros2cli uses for this) is not on PyPI, so this walks the generated
classes itself: `get_fields_and_field_types()` for the names and `SLOT_TYPES` (rosidl_parser
definitions) for what each field holds.
"""
from __future__ import annotations

import array
import importlib
from typing import Any

import numpy as np
import yaml
from clseg_nodes.runtime.node import InterfaceError, interface_class  # noqa: F401 - part of this module's API
from rosidl_parser.definition import (
    AbstractGenericString,
    AbstractNestedType,
    AbstractSequence,
    Array,
    BasicType,
    NamespacedType,
)

# ros2 topic echo's default --truncate-length
DEFAULT_TRUNCATE = 128
INT_LIMITS = {f"{s}int{b}": ((0, 2**b - 1) if s else (-(2 ** (b - 1)), 2 ** (b - 1) - 1))
              for s in ("", "u") for b in (8, 16, 32, 64)}


def type_name_of(cls: Any) -> str:
    """'pkg/msg/Name' of a generated class (its module is pkg.msg._name)."""
    pkg, kind = cls.__module__.split(".")[:2]
    return f"{pkg}/{kind}/{cls.__name__}"


def _fields(cls: Any) -> dict[str, Any]:
    """Field name -> rosidl_parser type, in declaration order."""
    return dict(zip(cls.get_fields_and_field_types(), cls.SLOT_TYPES))


def _namespaced_class(t: NamespacedType) -> Any:
    return getattr(importlib.import_module(".".join(t.namespaces)), t.name)


def _type_text(t: Any) -> str:
    if isinstance(t, BasicType):
        return t.typename
    if isinstance(t, AbstractGenericString):
        return "string"
    if isinstance(t, NamespacedType):
        return "/".join((*t.namespaces, t.name))
    if isinstance(t, AbstractNestedType):
        return _type_text(t.value_type)
    return str(t)


def is_message(value: Any) -> bool:
    return hasattr(type(value), "get_fields_and_field_types")


# --- message -> plain data -------------------------------------------------------------------
def to_plain(value: Any, truncate: int | None = DEFAULT_TRUNCATE, no_arr: bool = False, no_str: bool = False,
             slot: Any = None) -> Any:
    """A message (or a field value) as dicts / lists / scalars for YAML, with ros2 topic echo's
    shortening: arrays and strings longer than `truncate` end in '...', --no-arr / --no-str replace
    them by a one-line summary (an image's data would otherwise fill the terminal)."""
    if is_message(value):
        return {name: to_plain(getattr(value, name), truncate, no_arr, no_str, t)
                for name, t in _fields(type(value)).items()}
    if isinstance(value, (list, tuple, array.array, np.ndarray)):
        if no_arr:
            elem = _type_text(slot) if slot is not None else "unknown"
            if isinstance(slot, Array):
                return f"<array type: {elem}[{slot.size}]>"
            return f"<sequence type: {elem}, length: {len(value)}>"
        items = list(value[:truncate]) if truncate is not None and len(value) > truncate else list(value)
        elem_slot = slot.value_type if isinstance(slot, AbstractNestedType) else None
        out = [to_plain(v, truncate, no_arr, no_str, elem_slot) for v in items]
        if len(items) < len(value):
            out.append("...")
        return out
    if isinstance(value, str):
        if no_str:
            return f"<string length: {len(value)}>"
        return value[:truncate] + "..." if truncate is not None and len(value) > truncate else value
    if isinstance(value, bytes):  # byte / octet fields
        return value[0] if len(value) == 1 else list(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def to_yaml(value: Any, **shorten: Any) -> str:
    """YAML text (block style, fields in declaration order) of a message or a field value."""
    plain = to_plain(value, **shorten)
    text = yaml.safe_dump(plain, sort_keys=False, default_flow_style=False, allow_unicode=True, width=10**9)
    return text[: -len("...\n")] if text.endswith("\n...\n") else text  # a bare scalar's end-of-document mark


def to_csv(value: Any, truncate: int | None = DEFAULT_TRUNCATE, no_arr: bool = False, no_str: bool = False) -> str:
    """One line: every leaf value in field order, comma separated (ros2 topic echo --csv)."""
    out: list[str] = []

    def walk(v: Any) -> None:
        if isinstance(v, dict):
            for item in v.values():
                walk(item)
        elif isinstance(v, list):
            for item in v:
                walk(item)
        else:
            out.append(str(v))

    walk(to_plain(value, truncate, no_arr, no_str))
    return ",".join(out)


def field_value(msg: Any, path: list[str]) -> Any:
    """The value at a field path (echo --field a.b)."""
    for name in path:
        msg = getattr(msg, name)
    return msg


def check_field_path(cls: Any, path: list[str]) -> None:
    """Refuse a --field path the type does not have before waiting for a message."""
    where = type_name_of(cls)
    for i, name in enumerate(path):
        fields = _fields(cls)
        if name not in fields:
            raise InterfaceError(f"'{name}' is not a field of {where} (its fields: {', '.join(fields)})")
        t = fields[name]
        where = f"{where}.{name}"
        if i + 1 < len(path):
            if not isinstance(t, NamespacedType):
                raise InterfaceError(f"{where} is a {_type_text(t)}{'[]' if isinstance(t, AbstractNestedType) else ''}, "
                                     f"it has no field '{path[i + 1]}'")
            cls = _namespaced_class(t)


# --- plain data -> message -------------------------------------------------------------------
def fill(msg: Any, values: Any, where: str | None = None) -> Any:
    """Set the fields of `msg` from a YAML mapping (the service call's request), recursively;
    fields left out keep their defaults. Numbers are converted where that loses nothing (an int
    for a double, any scalar for a string); everything else that does not fit its field is an
    InterfaceError naming the field."""
    where = where or type_name_of(type(msg))
    if values is None:
        return msg
    if not isinstance(values, dict):
        raise InterfaceError(f"{where} needs a mapping of its fields ({', '.join(_fields(type(msg)))}), "
                             f"got {values!r}")
    fields = _fields(type(msg))
    for name, value in values.items():
        if name not in fields:
            raise InterfaceError(f"'{name}' is not a field of {where} (its fields: {', '.join(fields) or 'none'})")
        setattr(msg, name, _convert(fields[name], value, f"{where}.{name}", getattr(msg, name)))
    return msg


def _convert(t: Any, value: Any, where: str, current: Any = None) -> Any:
    if isinstance(t, NamespacedType):
        return fill(current if current is not None else _namespaced_class(t)(), value, where)
    if isinstance(t, AbstractNestedType):
        if isinstance(value, (bytes, bytearray)) or not isinstance(value, (list, tuple)):
            raise InterfaceError(f"{where} is a {_type_text(t)} array; give a list like [1, 2], got {value!r}")
        if isinstance(t, Array) and len(value) != t.size:
            raise InterfaceError(f"{where} holds exactly {t.size} values, got {len(value)}")
        if isinstance(t, AbstractSequence) and getattr(t, "maximum_size", None) and len(value) > t.maximum_size:
            raise InterfaceError(f"{where} holds at most {t.maximum_size} values, got {len(value)}")
        return [_convert(t.value_type, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(t, AbstractGenericString):
        if isinstance(value, (dict, list)) or value is None:
            raise InterfaceError(f"{where} is a string, got {value!r}")
        text = value if isinstance(value, str) else str(value).lower() if isinstance(value, bool) else str(value)
        if getattr(t, "maximum_size", None) and len(text) > t.maximum_size:
            raise InterfaceError(f"{where} is a string of at most {t.maximum_size} characters, got {len(text)}")
        return text
    if isinstance(t, BasicType):
        return _basic(t.typename, value, where)
    raise InterfaceError(f"{where}: fields of type {t} cannot be set from the command line")


def _basic(typename: str, value: Any, where: str) -> Any:
    if typename == "boolean":
        if not isinstance(value, bool):
            raise InterfaceError(f"{where} is a boolean (true / false), got {value!r}")
        return value
    if typename in ("float", "double"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InterfaceError(f"{where} is a {typename}, got {value!r}")
        return float(value)
    if typename in INT_LIMITS or typename in ("octet", "byte", "char"):
        lo, hi = INT_LIMITS.get(typename, (0, 255))
        if isinstance(value, bool) or not isinstance(value, int):
            raise InterfaceError(f"{where} is an integer ({typename}), got {value!r}")
        if not lo <= value <= hi:
            raise InterfaceError(f"{where} is a {typename}: {value} is outside [{lo}, {hi}]")
        return bytes([value]) if typename in ("octet", "byte") else value
    raise InterfaceError(f"{where}: fields of type {typename} cannot be set from the command line")


def parse_yaml_values(text: str | None, what: str) -> Any:
    """The YAML mapping given on the command line ('{path: /tmp/m}'); a YAML error says where."""
    if text is None or not text.strip():
        return None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InterfaceError(f"the {what} is not valid YAML ({' '.join(str(exc).split())}): {text!r}") from exc
