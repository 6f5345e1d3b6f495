"""Fill any ROS 2 message with random values, field by field, from its own type description."""
from __future__ import annotations

import importlib
import re

import numpy as np

NUMPY_TYPES = {
    "boolean": np.bool_, "octet": np.uint8, "char": np.uint8, "uint8": np.uint8, "int8": np.int8,
    "uint16": np.uint16, "int16": np.int16, "uint32": np.uint32, "int32": np.int32,
    "uint64": np.uint64, "int64": np.int64, "float": np.float32, "double": np.float64,
}
SEQ = re.compile(r"^sequence<(.+?)(?:, \d+)?>$")
ARR = re.compile(r"^(.+)\[(\d+)\]$")


def _scalar(kind: str, rng: np.random.Generator):
    if kind == "boolean":
        return bool(rng.integers(0, 2))
    if kind in ("float", "double"):
        return float(np.float32(rng.normal())) if kind == "float" else float(rng.normal())
    if kind.startswith("string") or kind.startswith("wstring"):
        return "".join(str(rng.choice(list("abcxyz_/019 "))) for _ in range(int(rng.integers(0, 12))))
    if kind in ("octet", "char"):
        return bytes([int(rng.integers(0, 256))]) if kind == "octet" else int(rng.integers(0, 128))
    info = np.iinfo(NUMPY_TYPES[kind])
    return int(rng.integers(info.min, info.max, dtype=np.int64 if info.max < 2**63 else np.uint64))


def _array(kind: str, n: int, rng: np.random.Generator):
    if kind in NUMPY_TYPES and kind not in ("boolean", "octet", "char"):
        dt = NUMPY_TYPES[kind]
        if np.issubdtype(dt, np.floating):
            return rng.normal(size=n).astype(dt)
        info = np.iinfo(dt)
        return rng.integers(info.min, info.max, size=n, dtype=dt, endpoint=True)
    return [_value(kind, rng, 0) for _ in range(n)]


def _value(kind: str, rng: np.random.Generator, big: int):
    m = SEQ.match(kind)
    if m:
        return _array(m.group(1), big if big else int(rng.integers(0, 5)), rng)
    m = ARR.match(kind)
    if m:
        return _array(m.group(1), int(m.group(2)), rng)
    if "/" in kind:
        pkg, name = kind.split("/")
        return fill(getattr(importlib.import_module(f"{pkg}.msg"), name)(), rng)
    return _scalar(kind, rng)


def fill(msg, rng: np.random.Generator, big: dict[str, int] | None = None):
    """Set every field of `msg` to random values; `big` gives sequence lengths for named fields."""
    big = big or {}
    for name, kind in msg.get_fields_and_field_types().items():
        setattr(msg, name, _value(kind, rng, big.get(name, 0)))
    return msg
