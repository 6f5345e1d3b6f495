"""A small tf buffer without ROS (tf2_ros is not on PyPI): a tree of timed transforms, looked up
along the tree with linear / spherical interpolation between stamps."""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from clseg_core.common.geometry import matrix_to_quaternion, quaternion_to_matrix


class TfLookupError(LookupError):
    """A transform cannot be looked up; the message says which frames and why."""


def slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - a) * theta) * q0 + np.sin(a * theta) * q1) / np.sin(theta)


@dataclass
class _Edge:
    parent: str
    static: bool = False
    stamps: list[int] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    rotations: list[np.ndarray] = field(default_factory=list)  # quaternions x, y, z, w

    def at(self, stamp_ns: int, tolerance_ns: int, child: str) -> np.ndarray:
        if self.static:
            return _matrix(self.translations[0], self.rotations[0])
        i = bisect.bisect_left(self.stamps, stamp_ns)
        if i < len(self.stamps) and self.stamps[i] == stamp_ns:
            return _matrix(self.translations[i], self.rotations[i])
        if 0 < i < len(self.stamps):
            t0, t1 = self.stamps[i - 1], self.stamps[i]
            a = (stamp_ns - t0) / (t1 - t0)
            return _matrix((1 - a) * self.translations[i - 1] + a * self.translations[i],
                           slerp(self.rotations[i - 1], self.rotations[i], a))
        j = 0 if i == 0 else len(self.stamps) - 1
        gap = abs(self.stamps[j] - stamp_ns)
        if gap <= tolerance_ns:
            return _matrix(self.translations[j], self.rotations[j])
        where = "before the first" if i == 0 else "after the last"
        raise TfLookupError(f"{self.parent} -> {child} at {stamp_ns} ns is {gap / 1e6:.1f} ms {where} transform "
                            f"(tolerance {tolerance_ns / 1e6:.1f} ms)")


def _matrix(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(q)
    T[:3, 3] = t
    return T


class TfBuffer:
    """Transforms parent -> child (p_parent = T @ p_child) over time; static ones hold forever.

    ``cache_ns``: how far behind the newest transform of an edge older ones are kept (tf2's Buffer
    ``cache_time``, 10 s there). None keeps everything (converting a whole recording); a node must set
    it, or a 30 Hz tf stream grows the buffer by about 25 MB an hour.
    """

    def __init__(self, cache_ns: int | None = None) -> None:
        if cache_ns is not None and cache_ns <= 0:
            raise ValueError(f"cache_ns must be positive or None, got {cache_ns}")
        self.cache_ns = cache_ns
        self._edges: dict[str, _Edge] = {}

    def add(self, parent: str, child: str, stamp_ns: int, T: np.ndarray, static: bool = False) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent or edge.static != static:
            edge = self._edges[child] = _Edge(parent, static)
        t, q = np.asarray(T[:3, 3], np.float64), matrix_to_quaternion(T[:3, :3])
        if static:
            edge.stamps, edge.translations, edge.rotations = [stamp_ns], [t], [q]
            return
        i = bisect.bisect_left(edge.stamps, stamp_ns)
        if i < len(edge.stamps) and edge.stamps[i] == stamp_ns:
            edge.translations[i], edge.rotations[i] = t, q
        else:
            edge.stamps.insert(i, stamp_ns)
            edge.translations.insert(i, t)
            edge.rotations.insert(i, q)
        if self.cache_ns is not None and edge.stamps[-1] - edge.stamps[0] > self.cache_ns:
            k = bisect.bisect_left(edge.stamps, edge.stamps[-1] - self.cache_ns)
            del edge.stamps[:k], edge.translations[:k], edge.rotations[:k]

    def clear(self, keep_static: bool = True) -> None:
        """Forget the transforms over time (a bag loop or a clock jump); static ones stay unless asked."""
        self._edges = {c: e for c, e in self._edges.items() if keep_static and e.static}

    def __len__(self) -> int:
        """Transforms held, all edges together."""
        return sum(len(e.stamps) for e in self._edges.values())

    def newest_stamp(self) -> int:
        """Stamp of the newest non-static transform (0 if none)."""
        return max((e.stamps[-1] for e in self._edges.values() if e.stamps and not e.static), default=0)

    def _chain(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self._edges:
            chain.append(self._edges[chain[-1]].parent)
            if len(chain) > 100:
                raise TfLookupError(f"tf tree has a loop at {frame}")
        return chain

    def lookup(self, target: str, source: str, stamp_ns: int, tolerance_ns: int = 50_000_000) -> np.ndarray:
        """T_target_source at stamp_ns: maps points in `source` coordinates into `target`."""
        target, source = target.lstrip("/"), source.lstrip("/")
        up_s, up_t = self._chain(source), self._chain(target)
        common = next((f for f in up_s if f in up_t), None)
        if common is None:
            known = sorted(set(self._edges) | {e.parent for e in self._edges.values()})
            raise TfLookupError(f"no tf path from '{source}' to '{target}'; known frames: {known}")

        def to_common(chain: list[str]) -> np.ndarray:
            T = np.eye(4)
            for child in chain[: chain.index(common)]:
                T = self._edges[child].at(stamp_ns, tolerance_ns, child) @ T
            return T

        return np.linalg.inv(to_common(up_t)) @ to_common(up_s)
