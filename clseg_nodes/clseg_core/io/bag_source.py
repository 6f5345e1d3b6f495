"""Reading every message of a rosbag2 recording that `rosbags` can read, whatever its metadata says.

rosbags' directory reader pairs the storage file's connections with metadata.yaml's by topic, type
*and* QoS; a recording whose metadata QoS was written differently from its storage file (rosbag2's
Eloquent-era bags, some split recordings) then yields nothing for those topics, silently. Here a
recording is read storage file by storage file and messages are matched by topic and type only,
as `ros2 bag play` does:

- a bag directory with metadata.yaml (any number of split files, zstd file or message compression);
- a bare storage folder (only `*.mcap` / `*.db3`, no metadata.yaml) or a single storage file;
- legacy type names (`pkg/Type`) are read as `pkg/msg/Type`.

`BagSource.expected` is what the recording claims (metadata.yaml, or the storage files' own
summaries); `readable_counts()` is what can actually be read. Their difference is loss that a
player or `bag info` must report.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Collection, Iterator

from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader

STORAGE_SUFFIXES = (".mcap", ".db3")


class BagError(RuntimeError):
    """A bag cannot be read or written; the message names the bag, the problem and what to do."""


def normalise_type(name: str) -> str:
    """'pkg/Type' (ROS 1 style names in early rosbag2 recordings) -> 'pkg/msg/Type'."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


@dataclass
class TopicInfo:
    """One topic of a recording: its type, the QoS its publisher offered, and the message count the
    recording claims (metadata.yaml, else the storage summaries)."""

    topic: str
    msgtype: str
    qos: list[Qos] = field(default_factory=list)
    expected: int = 0
    other_types: dict[str, int] = field(default_factory=dict)  # further types on the same topic: skipped


def _storage_files(path: Path) -> list[Path]:
    return sorted(p for p in path.iterdir() if p.suffix in STORAGE_SUFFIXES and p.is_file())


class BagSource:
    """A recording, opened: `topics`, `start_time` / `end_time` (ns), `messages()`.

    Raises BagError naming the problem: missing path, unreadable metadata, a storage file that
    is truncated (run `./clseg bag repair`), an unknown storage format.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._claimed_override: dict[tuple[str, str], int] = {}
        self.notes: list[str] = []  # how the recording was read, for `bag info` and the player's log
        self._readers: list[Reader] = []
        if not self.path.exists():
            raise BagError(f"bag {self.path} does not exist")
        try:
            self._open()
        except BagError:
            self.close()
            raise
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for unreadable files
            self.close()
            hint = (f"If a recording was interrupted, run `./clseg bag repair {self.path}`"
                    if "magic" in str(exc).lower() or "footer" in str(exc).lower() or "summary" in str(exc).lower()
                    else "Check that it is a rosbag2 recording (MCAP or sqlite3)")
            raise BagError(f"bag {self.path} cannot be opened: {str(exc).rstrip('.')}. {hint}") from exc

    def _open(self) -> None:
        if self.path.is_dir() and not (self.path / "metadata.yaml").exists():
            files = _storage_files(self.path)
            if not files:
                raise BagError(f"bag {self.path}: neither metadata.yaml nor a .mcap / .db3 storage file in it")
            self.notes.append(f"no metadata.yaml: reading the {len(files)} storage file(s) in the folder "
                              f"({', '.join(f.name for f in files)})")
            self._readers = [Reader(f) for f in files]
        elif self.path.is_dir() and (lost := self._missing_files()):
            files = [f for f in _storage_files(self.path)]
            if not files:
                raise BagError(f"bag {self.path}: every storage file metadata.yaml lists is missing ({', '.join(lost)})")
            self.notes.append(f"storage files listed in metadata.yaml are missing ({', '.join(lost)}): reading the "
                              f"{len(files)} present; the missing messages are reported per topic")
            self._readers = [Reader(f) for f in files]
            self._claimed_override = self._metadata_counts()
        else:
            if self.path.is_file() and self.path.suffix not in STORAGE_SUFFIXES:
                raise BagError(f"bag {self.path}: not a bag directory nor a .mcap / .db3 file")
            self._readers = [Reader(self.path)]
        for r in self._readers:
            r.open()
        self.compression = None
        self._storages: list = []  # (storage reader, decompress per message)
        for r in self._readers:
            storage = r.storage
            subs = getattr(storage, "storages", None)
            if subs is None:
                self._storages.append((storage, False))
            else:  # a directory: its split files, in recorded order
                per_message = r.compression_mode == "message"
                self.compression = r.compression_mode and f"{r.compression_format} per {r.compression_mode}"
                self._storages.extend((s, per_message) for s in subs)
                if len(subs) > 1:
                    self.notes.append(f"split recording: {len(subs)} storage files")
        self._collect_topics()

    def _metadata(self) -> dict:
        import yaml
        try:
            return yaml.safe_load((self.path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        except Exception as exc:  # noqa: BLE001 - reported with the file's name
            raise BagError(f"bag {self.path}: metadata.yaml cannot be read: {exc}") from exc

    def _missing_files(self) -> list[str]:
        names = [Path(p).name for p in self._metadata().get("relative_file_paths", [])]
        return [n for n in names if not (self.path / n).exists()]

    def _metadata_counts(self) -> dict[tuple[str, str], int]:
        return {(t["topic_metadata"]["name"], normalise_type(t["topic_metadata"]["type"])): int(t["message_count"])
                for t in self._metadata().get("topics_with_message_count", [])}

    def _collect_topics(self) -> None:
        # Claimed counts: metadata.yaml when there is one (a directory reader's connections), else the
        # storage files' summaries.
        claimed: dict[tuple[str, str], int] = {}
        qos: dict[str, list[Qos]] = {}
        for r in self._readers:
            for c in r.connections:
                key = (c.topic, normalise_type(c.msgtype))
                claimed[key] = claimed.get(key, 0) + int(c.msgcount)
                qos.setdefault(c.topic, list(getattr(c.ext, "offered_qos_profiles", []) or []))
        if self._claimed_override:
            claimed = dict(self._claimed_override)
        for storage, _ in self._storages:
            for c in storage.connections:
                key = (c.topic, normalise_type(c.msgtype))
                claimed.setdefault(key, 0)
                qos.setdefault(c.topic, list(getattr(c.ext, "offered_qos_profiles", []) or []))
        legacy = sorted({c.msgtype for r in self._readers for c in r.connections if normalise_type(c.msgtype) != c.msgtype})
        if legacy:
            self.notes.append(f"legacy type names read as pkg/msg/Type: {', '.join(legacy)}")
        by_topic: dict[str, dict[str, int]] = {}
        for (topic, msgtype), n in claimed.items():
            by_topic.setdefault(topic, {})[msgtype] = n
        self.topics: dict[str, TopicInfo] = {}
        for topic, types in sorted(by_topic.items()):
            main = max(types, key=lambda t: (types[t], t))  # one type per topic can be published
            others = {t: n for t, n in types.items() if t != main}
            if others:
                self.notes.append(f"{topic} is recorded with several types; playing {main}, skipping {sorted(others)}")
            self.topics[topic] = TopicInfo(topic, main, qos.get(topic, []), types[main], others)

    # -- what the recording claims ---------------------------------------------------------------
    @property
    def start_time(self) -> int:
        return min((r.start_time for r in self._readers if r.message_count), default=0)

    @property
    def end_time(self) -> int:
        return max((r.end_time for r in self._readers if r.message_count), default=0)

    @property
    def duration(self) -> int:
        return max(0, self.end_time - self.start_time)

    @property
    def expected(self) -> dict[str, int]:
        return {t: i.expected for t, i in self.topics.items()}

    @property
    def message_count(self) -> int:
        return sum(self.expected.values())

    @property
    def storage_files(self) -> list[str]:
        return [str(getattr(s, "path", "?")) for s, _ in self._storages]

    # -- reading -------------------------------------------------------------------------------
    def messages(self, topics: Collection[str] | None = None, start: int | None = None,
                 stop: int | None = None) -> Iterator[tuple[TopicInfo, int, bytes]]:
        """(topic info, log time ns, CDR bytes) of every readable message on `topics` (None = all),
        in log-time order across the storage files."""
        want = set(self.topics) if topics is None else set(topics) & set(self.topics)
        streams = []
        for storage, per_message in self._storages:
            conns = [c for c in storage.connections if c.topic in want
                     and normalise_type(c.msgtype) == self.topics[c.topic].msgtype]
            if conns:
                streams.append(self._stream(storage, conns, per_message, start, stop))
        yield from heapq.merge(*streams, key=lambda m: m[1])

    def _stream(self, storage, conns, per_message: bool, start, stop) -> Iterator[tuple[TopicInfo, int, bytes]]:
        if per_message:
            from rosbags.rosbag2.reader import zstd  # the same zstd module rosbags decompresses with
        try:
            for c, t, data in storage.messages(conns, start, stop):
                yield self.topics[c.topic], t, (zstd.decompress(data) if per_message else data)
        except Exception as exc:  # noqa: BLE001 - a corrupt chunk or page deep in a file
            raise BagError(f"bag {self.path}: {getattr(storage, 'path', '?')} cannot be read past some point: "
                               f"{exc}. Messages before it were read; `./clseg bag repair` recovers what an MCAP "
                               "file holds") from exc

    def readable_counts(self, topics: Collection[str] | None = None) -> dict[str, int]:
        """Messages per topic that can actually be read (a full pass over the recording)."""
        counts = dict.fromkeys(self.topics if topics is None else topics, 0)
        for info, _t, _raw in self.messages(topics):
            counts[info.topic] += 1
        return counts

    def close(self) -> None:
        for r in self._readers:
            try:
                if r.is_open:
                    r.close()
            except Exception:  # noqa: BLE001 - closing a half-opened reader
                pass
        self._readers = []

    def __enter__(self) -> "BagSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
