"""Bag utilities without ROS: summary, message-by-message comparison, repair of an interrupted
MCAP recording."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos

from clseg_core.io.bag_io import BagError, open_reader, typestore


@dataclass
class TopicSummary:
    msgtype: str
    expected: int  # what the recording claims (metadata.yaml, else the storage summaries)
    readable: int  # what can be read
    qos: str

    @property
    def shortfall(self) -> int:
        return max(0, self.expected - self.readable)


@dataclass
class BagSummary:
    path: Path
    storage_files: list[str]
    compression: str | None
    duration_s: float
    topics: dict[str, TopicSummary]
    notes: list[str]
    error: str | None = None  # reading stopped here (messages before it are counted)

    def lines(self) -> list[str]:
        out = [f"bag {self.path}: {len(self.storage_files)} storage file(s), {self.duration_s:.1f} s"
               + (f", compression {self.compression}" if self.compression else "")]
        out += [f"note: {n}" for n in self.notes]
        out.append(f"{'readable':>9} {'claimed':>8}  topic [type] qos")
        for topic, t in sorted(self.topics.items()):
            flag = f"  <- {t.shortfall} claimed messages cannot be read" if t.shortfall else ""
            out.append(f"{t.readable:9d} {t.expected:8d}  {topic} [{t.msgtype}] {t.qos}{flag}")
        if self.error:
            out.append(f"error: {self.error}")
        return out


def _qos_text(profiles: list) -> str:
    if not profiles:
        return "(qos unknown)"
    p = profiles[0]
    return f"{p.reliability.name.lower()}/{p.durability.name.lower()}/depth {p.depth}"


def info(path: Path) -> BagSummary:
    """What a recording claims and what can be read of it, per topic (a full read pass)."""
    with open_reader(path) as reader:
        readable = dict.fromkeys(reader.topics, 0)
        error = None
        try:
            for t, _stamp, _raw in reader.messages():
                readable[t.topic] += 1
        except BagError as exc:
            error = str(exc)
        topics = {name: TopicSummary(t.msgtype, t.expected, readable[name], _qos_text(t.qos))
                  for name, t in reader.topics.items()}
        return BagSummary(Path(path), reader.storage_files, reader.compression, reader.duration / 1e9, topics,
                          list(reader.notes), error)


def same_payload(a: bytes, b: bytes) -> bool:
    """Equal CDR payloads; DDS may pad a payload with up to 3 zero bytes to a multiple of 4."""
    short, long_ = (a, b) if len(a) <= len(b) else (b, a)
    pad = len(long_) - len(short)
    return pad < 4 and long_[: len(short)] == short and not any(long_[len(short):])


@dataclass
class TopicDiff:
    source: int
    copy: int
    first_mismatch: int | None = None  # index of the first message whose bytes differ

    @property
    def identical(self) -> bool:
        return self.source == self.copy and self.first_mismatch is None


@dataclass
class BagDiff:
    topics: dict[str, TopicDiff] = field(default_factory=dict)

    @property
    def identical(self) -> bool:
        return all(d.identical for d in self.topics.values())

    def summary(self) -> str:
        return "\n".join(f"  {t}: {d.source} -> {d.copy} messages"
                         + ("" if d.first_mismatch is None else f", first differing message #{d.first_mismatch}")
                         for t, d in sorted(self.topics.items()))


def _payloads(path: Path, topics: set[str] | None) -> dict[str, list[bytes]]:
    with open_reader(path) as reader:
        out: dict[str, list[bytes]] = {t: [] for t in reader.topics if topics is None or t in topics}
        for info_, _t, raw in reader.messages(list(out)):
            out[info_.topic].append(bytes(raw))
        return out


def compare(source: Path, copy: Path, topics: list[str] | None = None) -> BagDiff:
    """Compare every message of the source's topics (count, order, bytes; header stamps are part
    of the bytes) with the copy's. Topics only in the copy (e.g. /clock) are ignored."""
    src = _payloads(source, set(topics) if topics else None)
    dst = _payloads(copy, set(src))
    diff = BagDiff()
    for topic, msgs in src.items():
        got = dst.get(topic, [])
        mismatch = next((i for i, (a, b) in enumerate(zip(msgs, got)) if not same_payload(a, b)), None)
        diff.topics[topic] = TopicDiff(len(msgs), len(got), mismatch)
    return diff


def repair(bag_dir: Path, out: Path | None = None) -> tuple[Path, int]:
    """Recover an MCAP recording that was not closed (crash, kill, full disk): read every complete
    record up to where the file ends and write them to a complete bag (`<bag>.repaired` unless
    `out` is given). Returns the new bag and the number of messages recovered."""
    bag_dir = Path(bag_dir)
    files = sorted(bag_dir.glob("*.mcap")) if bag_dir.is_dir() else [bag_dir]
    if not files or not files[0].is_file():
        raise BagError(f"{bag_dir}: no .mcap file to repair")
    out = Path(out) if out else bag_dir.with_name(bag_dir.name + ".repaired")
    if out.exists():
        raise BagError(f"{out} exists already; remove it first")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns: dict[int, Connection] = {}
    count = 0
    try:
        for f in files:
            with open(f, "rb") as stream:
                try:
                    for rec in StreamReader(stream, skip_magic=False).records:
                        if isinstance(rec, Schema):
                            schemas[rec.id] = rec
                        elif isinstance(rec, Channel):
                            channels[rec.id] = rec
                        elif isinstance(rec, Message):
                            conn = conns.get(rec.channel_id)
                            if conn is None:
                                conn = conns[rec.channel_id] = _add_connection(writer, channels[rec.channel_id],
                                                                               schemas)
                            writer.write(conn, rec.log_time, rec.data)
                            count += 1
                except (McapError, EOFError, ValueError, KeyError) as exc:
                    _ = exc  # the file ends here: everything before it is kept
    finally:
        writer.close()
    return out, count


def _add_connection(writer: Writer, channel: Channel, schemas: dict[int, Schema]) -> Connection:
    msgtype = schemas[channel.schema_id].name if channel.schema_id in schemas else ""
    qos = []
    raw_qos = channel.metadata.get("offered_qos_profiles", "")
    if raw_qos:
        try:
            qos = parse_qos(yaml.safe_load(raw_qos) or [])
        except Exception:  # noqa: BLE001 - QoS is informative only; keep the messages
            qos = []
    return writer.add_connection(channel.topic, msgtype, typestore=typestore(), offered_qos_profiles=qos)
