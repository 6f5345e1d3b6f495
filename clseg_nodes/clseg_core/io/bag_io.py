"""Reading and writing the standard clseg bag layout (bags/README.md) with `rosbags`, without ROS.

Every converter and generator writes frames through `FrameBagWriter`; `read_frames` reads them
back. CDR bytes produced here are byte-compatible with rclpy's, so the bag player can publish them
unchanged.
"""
from __future__ import annotations

import functools
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from clseg_core.io.bag_source import BagError, BagSource
from clseg_core.common.frames import SensorFrame
from clseg_core.common.geometry import matrix_to_quaternion, pose_to_matrix, rigid_error
from clseg_core.common.images import ImageError, decode_image

def _msg_dir() -> Path:
    """clseg_msgs' .msg files: from the source tree, else from an installed prefix."""
    src = Path(__file__).resolve().parents[3] / "clseg_msgs" / "msg"
    if src.is_dir():
        return src
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        d = Path(prefix) / "share" / "clseg_msgs" / "msg"
        if d.is_dir():
            return d
    raise BagError("clseg_msgs .msg files not found (source tree or AMENT_PREFIX_PATH)")


@dataclass(frozen=True)
class Topics:
    """Topic names of the standard layout."""

    color: str = "/camera/color/image_raw"
    color_compressed: str = "/camera/color/image_raw/compressed"
    depth: str = "/camera/depth/image_raw"
    camera_info: str = "/camera/color/camera_info"
    pose: str = "/camera/pose"
    tf: str = "/tf"
    labels: str = "/ground_truth/labels"
    task_events: str = "/task_events"
    frame_meta: str = "/frame_meta"


TOPICS = Topics()
MAP_FRAME = "map"
CAMERA_FRAME = "camera_color_optical_frame"
SPLIT_TRAIN, SPLIT_TEST = 0, 1
EVENT_START, EVENT_END = 0, 1

_ZERO = QosTime(0, 0)
SENSOR_QOS = Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE, _ZERO, _ZERO,
                 QosLiveliness.AUTOMATIC, _ZERO, False)
LATCHED_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, _ZERO,
                  _ZERO, QosLiveliness.AUTOMATIC, _ZERO, False)


@functools.cache
def typestore() -> Typestore:
    """ROS 2 Jazzy types plus clseg_msgs, parsed from the .msg files of this repository."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for f in sorted(_msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"clseg_msgs/msg/{f.stem}"))
    store.register(types)
    return store


def _header(stamp_ns: int, frame_id: str):
    t = typestore().types
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                             nanosec=stamp_ns % 10**9),
                                    frame_id=frame_id)


def header_stamp_ns(raw: bytes) -> int:
    """Stamp of a CDR message that starts with a std_msgs/Header, read without deserialising it
    (little-endian CDR: 4-byte encapsulation, then int32 sec, uint32 nanosec)."""
    if len(raw) < 12 or raw[1] != 1:
        raise BagError("not a little-endian CDR message with a header")
    sec, nsec = np.frombuffer(raw, dtype="<i4,<u4", count=1, offset=4)[0]
    return int(sec) * 10**9 + int(nsec)


def stamp_of(header) -> int:
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def image_msg(array: np.ndarray, encoding: str, stamp_ns: int, frame_id: str = CAMERA_FRAME):
    """sensor_msgs/Image from an array (rgb8, mono8, 16UC1, 32FC1, bgr8, bgra8)."""
    array = np.ascontiguousarray(array)
    h, w = array.shape[:2]
    return typestore().types["sensor_msgs/msg/Image"](
        header=_header(stamp_ns, frame_id), height=h, width=w, encoding=encoding,
        is_bigendian=0, step=array.strides[0], data=array.view(np.uint8).reshape(-1))


def image_array(msg) -> np.ndarray:
    """The pixels of a sensor_msgs/Image, with a clear error for encodings clseg does not handle."""
    try:
        return decode_image(msg)
    except ImageError as exc:
        raise BagError(str(exc)) from exc


def camera_info_msg(K: np.ndarray, width: int, height: int, stamp_ns: int):
    t = typestore().types
    P = np.zeros((3, 4))
    P[:3, :3] = K
    return t["sensor_msgs/msg/CameraInfo"](
        header=_header(stamp_ns, CAMERA_FRAME), height=height, width=width, distortion_model="plumb_bob",
        d=np.zeros(5), k=np.asarray(K, np.float64).reshape(9), r=np.eye(3).reshape(9), p=P.reshape(12),
        binning_x=0, binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def _pose_fields(T: np.ndarray):
    t = typestore().types
    q = matrix_to_quaternion(T[:3, :3])
    return (t["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
            t["geometry_msgs/msg/Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
            t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))


class FrameBagWriter:
    """Writes frames in the standard layout to a new rosbag2 bag (MCAP or sqlite3).

    The bag is written to `<path>.partial` and renamed to `path` on a clean close, so a bag at
    `path` is always complete. When an error interrupts the writing, the frames written so far
    are kept, readable, in `<path>.incomplete` and the error says so.
    """

    def __init__(self, path: Path, storage: str = "mcap", color_format: str = "raw") -> None:
        if color_format not in ("raw", "jpeg"):
            raise ValueError(f"color_format must be 'raw' or 'jpeg', not '{color_format}'")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; remove it or choose another output path")
        self.partial = self.path.with_name(self.path.name + ".partial")
        shutil.rmtree(self.partial, ignore_errors=True)
        self.color_format = color_format
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        self.writer = Writer(self.partial, version=9, storage_plugin=plugin)
        self.writer.open()
        self.frames = 0
        self._conns: dict[str, Connection] = {}
        self._last_stamp = -1

    def _write(self, topic: str, msgtype: str, msg, stamp_ns: int, qos: Qos = SENSOR_QOS) -> None:
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = self.writer.add_connection(topic, msgtype, typestore=typestore(),
                                                                   offered_qos_profiles=[qos])
        self.writer.write(conn, stamp_ns, typestore().serialize_cdr(msg, msgtype))

    def task_event(self, task_id: int, name: str, event: int, stamp_ns: int) -> None:
        msg = typestore().types["clseg_msgs/msg/TaskEvent"](header=_header(stamp_ns, MAP_FRAME), task_id=task_id,
                                                             task_name=name, event=event)
        self._write(TOPICS.task_events, "clseg_msgs/msg/TaskEvent", msg, stamp_ns, LATCHED_QOS)

    def write_frame(self, frame: SensorFrame, task_id: int = 0, split: int = SPLIT_TRAIN, with_pose: bool = True) -> None:
        """Write one frame: color, depth, camera info, tf + pose (unless with_pose is False: a
        recording without poses), labels (if any), frame meta."""
        s = int(frame.stamp_ns)
        if s <= self._last_stamp:
            raise BagError(f"frame {self.frames}: stamp {s} ns is not after the previous frame's {self._last_stamp}")
        if frame.depth.shape[:2] != frame.color.shape[:2]:
            raise BagError(f"frame {self.frames}: depth {frame.depth.shape[1]}x{frame.depth.shape[0]} does not "
                           f"match color {frame.width}x{frame.height}")
        err = rigid_error(frame.T_map_camera)
        if err:
            raise BagError(f"frame {self.frames}: camera pose is not a rigid transform: {err}")
        t = typestore().types
        if self.color_format == "jpeg":
            ok, buf = cv2.imencode(".jpg", frame.color[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
            msg = t["sensor_msgs/msg/CompressedImage"](header=_header(s, CAMERA_FRAME), format="rgb8; jpeg compressed bgr8",
                                                       data=np.frombuffer(buf.tobytes(), np.uint8))
            self._write(TOPICS.color_compressed, "sensor_msgs/msg/CompressedImage", msg, s)
        else:
            self._write(TOPICS.color, "sensor_msgs/msg/Image", image_msg(frame.color, "rgb8", s), s)
        depth_enc = "16UC1" if frame.depth.dtype == np.uint16 else "32FC1"
        depth = frame.depth if depth_enc == "16UC1" else frame.depth.astype(np.float32)
        self._write(TOPICS.depth, "sensor_msgs/msg/Image", image_msg(depth, depth_enc, s), s)
        self._write(TOPICS.camera_info, "sensor_msgs/msg/CameraInfo",
                    camera_info_msg(frame.K, frame.width, frame.height, s), s)
        if with_pose:
            vec, point, quat = _pose_fields(frame.T_map_camera)
            tf = t["geometry_msgs/msg/TransformStamped"](header=_header(s, MAP_FRAME), child_frame_id=CAMERA_FRAME,
                                                          transform=t["geometry_msgs/msg/Transform"](translation=vec,
                                                                                                      rotation=quat))
            self._write(TOPICS.tf, "tf2_msgs/msg/TFMessage", t["tf2_msgs/msg/TFMessage"](transforms=[tf]), s)
            pose = t["geometry_msgs/msg/PoseStamped"](header=_header(s, MAP_FRAME),
                                                      pose=t["geometry_msgs/msg/Pose"](position=point, orientation=quat))
            self._write(TOPICS.pose, "geometry_msgs/msg/PoseStamped", pose, s)
        if frame.labels is not None:
            self._write(TOPICS.labels, "sensor_msgs/msg/Image", image_msg(frame.labels.astype(np.uint8), "mono8", s), s)
        meta = t["clseg_msgs/msg/FrameMeta"](header=_header(s, CAMERA_FRAME), frame_index=self.frames,
                                             task_id=task_id, split=split)
        self._write(TOPICS.frame_meta, "clseg_msgs/msg/FrameMeta", meta, s)
        self.frames += 1
        self._last_stamp = s

    def close(self, ok: bool = True) -> Path:
        """Finish the bag; returns where it is (`path`, or `<path>.incomplete` when not ok)."""
        self.writer.close()
        final = self.path if ok else self.path.with_name(self.path.name + ".incomplete")
        shutil.rmtree(final, ignore_errors=True)
        os.replace(self.partial, final)
        # rosbag2 names the storage file after the directory; keep that true after the rename.
        for f in final.iterdir():
            if f.name.startswith(self.partial.name):
                f.rename(final / (final.name + f.name[len(self.partial.name):]))
        meta = final / "metadata.yaml"
        meta.write_text(meta.read_text().replace(self.partial.name, final.name))
        return final

    def __enter__(self) -> "FrameBagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        where = self.close(ok=exc_type is None)
        if exc_type is not None and isinstance(exc, Exception):
            note = f"{self.frames} frames written before the error are kept in {where}"
            if hasattr(exc, "add_note"):
                exc.add_note(note)


@dataclass
class BagFrame:
    frame: SensorFrame
    frame_index: int
    task_id: int
    split: int


def open_reader(path: Path) -> BagSource:
    """Open a recording (directory, split files, bare .mcap / .db3 folder or file); BagError if it cannot be."""
    return BagSource(path)


def read_frames(path: Path) -> Iterator[BagFrame]:
    """The frames of a standard-layout bag (written by FrameBagWriter), in order.

    All messages of one frame share one log time; a frame is complete when color, depth, camera
    info and pose are present.
    """
    ts = typestore()
    wanted = {TOPICS.color, TOPICS.color_compressed, TOPICS.depth, TOPICS.camera_info, TOPICS.pose,
              TOPICS.labels, TOPICS.frame_meta}
    reader = open_reader(path)
    try:
        present = wanted & set(reader.topics)
        missing = {TOPICS.depth, TOPICS.camera_info, TOPICS.pose} - present
        if missing or not {TOPICS.color, TOPICS.color_compressed} & present:
            raise BagError(f"bag {path} is not in the standard clseg layout (bags/README.md): missing topics "
                           f"{sorted(missing) or [TOPICS.color]}; convert it with `./clseg convert`")
        group: dict[str, object] = {}
        group_time = None
        index = 0
        for conn, t, raw in reader.messages(present):
            if group_time is not None and t != group_time:
                bf = _assemble(group, index, path)
                if bf:
                    index += 1
                    yield bf
                group = {}
            group_time = t
            try:
                group[conn.topic] = ts.deserialize_cdr(raw, conn.msgtype)
            except Exception as exc:
                raise BagError(f"bag {path}: message on {conn.topic} at {t} ns cannot be decoded: {exc}") from exc
        bf = _assemble(group, index, path)
        if bf:
            yield bf
    finally:
        reader.close()


def _assemble(group: dict, index: int, path: Path) -> BagFrame | None:
    if not group or not ({TOPICS.color, TOPICS.color_compressed} & group.keys()):
        return None
    if TOPICS.color in group:
        color = image_array(group[TOPICS.color])
    else:
        buf = np.frombuffer(bytes(group[TOPICS.color_compressed].data), np.uint8)
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if bgr is None:
            raise BagError(f"bag {path}: frame {index}: compressed color image cannot be decoded")
        color = bgr[..., ::-1].copy()
    depth = image_array(group[TOPICS.depth])
    info = group[TOPICS.camera_info]
    p = group[TOPICS.pose].pose
    T = pose_to_matrix(np.array([p.position.x, p.position.y, p.position.z]),
                       np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]))
    labels = image_array(group[TOPICS.labels]) if TOPICS.labels in group else None
    meta = group.get(TOPICS.frame_meta)
    stamp = stamp_of(group[TOPICS.camera_info].header)
    frame = SensorFrame(stamp_ns=stamp, color=color, depth=depth, K=np.asarray(info.k, np.float64).reshape(3, 3),
                        T_map_camera=T, labels=labels)
    return BagFrame(frame, int(meta.frame_index) if meta else index, int(meta.task_id) if meta else 0,
                    int(meta.split) if meta else SPLIT_TRAIN)
