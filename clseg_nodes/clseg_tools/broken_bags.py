"""Realistically broken and unusual recordings, made from one good clseg bag: the cases a user's real
recordings bring (rosbag2 of other distributions and tools, interrupted recorders, edited folders).

Used by the tests (tests/integration/test_bag_source.py) and by `./clseg bench bags`, which reads, plays and
records each one and prints the table. Every variant is a copy; the source is never touched.
"""
from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path
from typing import Any, Callable

import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from clseg_core.io.bag_io import open_reader, typestore


_OTHER_QOS = [Qos(QosHistory.KEEP_LAST, 7, QosReliability.BEST_EFFORT, QosDurability.VOLATILE, QosTime(0, 0),
                  QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False)]


def _copy(src: Path, dst: Path, storage: str = "mcap", compression: CompressionMode = CompressionMode.NONE,
          type_name: Callable[[str], str] = lambda t: t, max_messages: int | None = None,
          split_every: int | None = None) -> Path:
    """Re-write `src` message by message into `dst` (a new directory)."""
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    ts = typestore()
    with open_reader(src) as reader:
        msgs = list(reader.messages())
        topics = dict(reader.topics)
    if max_messages is not None:
        msgs = msgs[:max_messages]
    parts = [msgs] if not split_every else [msgs[i:i + split_every] for i in range(0, len(msgs), split_every)]
    written = []
    for k, part in enumerate(parts):
        path = dst if len(parts) == 1 else dst.with_name(f"{dst.name}_part{k}")
        w = Writer(path, version=9, storage_plugin=plugin)
        if compression != CompressionMode.NONE:
            w.set_compression(compression, CompressionFormat.ZSTD)
        w.open()
        # rosbag2 writes the QoS of the publishers it sees into each split file; later files can differ
        # from the first (publishers that joined or left), which is what defeats QoS-exact matching.
        conns = {name: w.add_connection(name, info.msgtype, typestore=ts,
                                        offered_qos_profiles=info.qos if k == 0 else _OTHER_QOS)
                 for name, info in topics.items()}
        for info, t, raw in part:
            w.write(conns[info.topic], t, raw)
        w.close()
        written.append(path)
    if len(written) > 1:  # one split recording: all storage files in one folder, one metadata.yaml
        _merge_split(written, dst)
    if type_name("x/msg/Y") != "x/msg/Y":
        _rename_types(dst, type_name)
    return dst


def _merge_split(parts: list[Path], dst: Path) -> None:
    dst.mkdir()
    metas = [yaml.safe_load((p / "metadata.yaml").read_text())["rosbag2_bagfile_information"] for p in parts]
    files = []
    for k, p in enumerate(parts):
        for f in p.iterdir():
            if f.name != "metadata.yaml":
                name = f"{dst.name}_{k}{f.suffix}"
                shutil.move(str(f), dst / name)
                files.append(name)
        shutil.rmtree(p)
    meta = metas[0]
    meta["relative_file_paths"] = files
    counts: dict[str, int] = {}
    for m in metas:
        for t in m["topics_with_message_count"]:
            counts[t["topic_metadata"]["name"]] = counts.get(t["topic_metadata"]["name"], 0) + t["message_count"]
    for t in meta["topics_with_message_count"]:
        t["message_count"] = counts[t["topic_metadata"]["name"]]
    meta["message_count"] = sum(counts.values())
    start = min(m["starting_time"]["nanoseconds_since_epoch"] for m in metas)
    end = max(m["starting_time"]["nanoseconds_since_epoch"] + m["duration"]["nanoseconds"] for m in metas)
    meta["starting_time"]["nanoseconds_since_epoch"], meta["duration"]["nanoseconds"] = start, end - start
    meta["files"] = [dict(f, path=files[k]) for k, m in enumerate(metas) for f in m.get("files", [])]
    (dst / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": meta}, sort_keys=False))


def _edit_metadata(bag: Path, edit: Callable[[dict], None]) -> None:
    path = bag / "metadata.yaml"
    doc = yaml.safe_load(path.read_text())
    edit(doc["rosbag2_bagfile_information"])
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


def _rename_types(bag: Path, type_name: Callable[[str], str]) -> None:
    """ROS 1 style type names ('pkg/Type'), as early rosbag2 recordings carry, in metadata and storage."""
    def edit(meta: dict) -> None:
        for t in meta["topics_with_message_count"]:
            t["topic_metadata"]["type"] = type_name(t["topic_metadata"]["type"])
    _edit_metadata(bag, edit)
    for db in bag.glob("*.db3"):
        with sqlite3.connect(db) as con:
            for (tid, name) in con.execute("SELECT id, type FROM topics").fetchall():
                con.execute("UPDATE topics SET type = ? WHERE id = ?", (type_name(name), tid))


def _legacy(name: str) -> str:
    pkg, _msg, typ = name.split("/")
    return f"{pkg}/{typ}"


def _qos_mismatch(bag: Path) -> None:
    """The metadata's QoS differs from the storage file's (as in Eloquent-era and some tool-written bags)."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    def edit(meta: dict) -> None:
        for t in meta["topics_with_message_count"]:
            t["topic_metadata"]["offered_qos_profiles"] = dump_qos_v9(_OTHER_QOS)
    _edit_metadata(bag, edit)


def _truncate(bag: Path, keep: float = 0.6) -> None:
    """Cut the storage file as a killed recorder or a full disk leaves it (no summary, no footer)."""
    f = next(bag.glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * keep)])


def _overclaim(bag: Path) -> None:
    """metadata.yaml lists more messages than the storage holds (an edited or stale metadata file)."""
    def edit(meta: dict) -> None:
        for t in meta["topics_with_message_count"]:
            t["message_count"] += 5
        meta["message_count"] += 5 * len(meta["topics_with_message_count"])
    _edit_metadata(bag, edit)


def _unknown_type(bag: Path) -> None:
    """One topic of a type this machine has no definition for (a vendor's message package)."""
    def edit(meta: dict) -> None:
        meta["topics_with_message_count"][0]["topic_metadata"]["type"] = "acme_msgs/msg/Widget"
    _edit_metadata(bag, edit)
    first = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    topic = first["topics_with_message_count"][0]["topic_metadata"]["name"]
    for db in bag.glob("*.db3"):
        with sqlite3.connect(db) as con:
            con.execute("UPDATE topics SET type = 'acme_msgs/msg/Widget' WHERE name = ?", (topic,))


def _bare(bag: Path) -> None:
    (bag / "metadata.yaml").unlink()


def _missing_file(bag: Path) -> None:
    """A split recording one of whose storage files was deleted."""
    files = sorted(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    files[-1].unlink()


def _copy_then(edit: Callable[[Path], None], storage: str = "mcap", **copy_kw: Any) -> Callable[[Path, Path], Path]:
    """A variant maker: _copy(src, dst, storage, **copy_kw), then edit(dst); returns what _copy returned."""
    def make(src: Path, dst: Path) -> Path:
        out = _copy(src, dst, storage, **copy_kw)
        edit(dst)
        return out
    return make


# name -> (what it is, how to make it from the source bag into the destination)
VARIANTS: dict[str, tuple[str, Callable[[Path, Path], Path]]] = {
    "reference_mcap": ("the source re-written, MCAP", lambda s, d: _copy(s, d)),
    "sqlite3": ("sqlite3 storage", lambda s, d: _copy(s, d, "sqlite3")),
    "qos_mismatch_mcap": ("metadata QoS differs from the MCAP file's",
                          _copy_then(_qos_mismatch)),
    "qos_mismatch_sqlite3": ("metadata QoS differs from the db3's",
                             _copy_then(_qos_mismatch, "sqlite3")),
    "split_mcap": ("split into storage files of 40 messages (--max-bag-size)",
                   lambda s, d: _copy(s, d, split_every=40)),
    "split_sqlite3": ("sqlite3 split into files of 40 messages", lambda s, d: _copy(s, d, "sqlite3", split_every=40)),
    "bare_mcap_folder": ("a folder holding only the .mcap (metadata.yaml lost)",
                         _copy_then(_bare)),
    "bare_db3_file": ("a single .db3 file", lambda s, d: next(_copy(s, d, "sqlite3").glob("*.db3"))),
    "legacy_types_sqlite3": ("type names 'pkg/Type' (early rosbag2)",
                             lambda s, d: _copy(s, d, "sqlite3", type_name=_legacy)),
    "zstd_file": ("zstd file compression (ros2 bag record --compression-mode file)",
                  lambda s, d: _copy(s, d, "sqlite3", compression=CompressionMode.FILE)),
    "zstd_message": ("zstd message compression", lambda s, d: _copy(s, d, "sqlite3", compression=CompressionMode.MESSAGE)),
    "zstd_chunks_mcap": ("MCAP with zstd-compressed chunks (rosbag2's storage preset)",
                         lambda s, d: _copy(s, d, compression=CompressionMode.STORAGE)),
    "overclaiming_metadata": ("metadata.yaml lists 5 more messages per topic than stored",
                              _copy_then(_overclaim)),
    "unknown_type": ("one topic of a message type this machine does not know",
                     _copy_then(_unknown_type, "sqlite3")),
    "split_missing_file": ("split recording with its last storage file deleted",
                           _copy_then(_missing_file, split_every=40)),
    "truncated_mcap": ("MCAP cut at 60 % (killed recorder, full disk)",
                       _copy_then(_truncate)),
    "empty": ("a recording with topics and no messages", lambda s, d: _copy(s, d, max_messages=0)),
}


def make(name: str, source: Path, out_dir: Path) -> Path:
    """Make variant `name` of `source` under `out_dir`; returns the path to hand to a reader."""
    if name not in VARIANTS:
        raise KeyError(f"unknown variant {name}; known: {sorted(VARIANTS)}")
    dst = Path(out_dir) / name
    if dst.exists():
        shutil.rmtree(dst)
    return VARIANTS[name][1](Path(source), dst)
