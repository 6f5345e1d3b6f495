"""Dataset layouts -> standard clseg bags (bags/README.md). ROS-free.

Sources: 7-Scenes (`frame-NNNNNN.{color,depth}.png`, `.pose.txt`), TUM RGB-D (`rgb.txt`,
`depth.txt`, `groundtruth.txt`) and ScanNet's exported layout (`color/`, `depth/`, `pose/`,
`intrinsic/`, optional `label-filt/`). Each source yields `SensorFrame`s; `write_scenes` puts one
or several scenes into one bag as consecutive tasks with an 80/20 train/test split per scene.
Bad input raises `ConversionError` naming the file and the problem.
"""
from __future__ import annotations

import csv
import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import cv2
import numpy as np

from clseg_core.io.bag_io import SPLIT_TEST, SPLIT_TRAIN, EVENT_END, EVENT_START, FrameBagWriter
from clseg_core.common.frames import SensorFrame
from clseg_core.common.progress import progress
from clseg_core.common.geometry import pose_to_matrix, rigid_error


class ConversionError(ValueError):
    """The source data is unusable; the message names the file and the problem."""


@dataclass
class ConversionStats:
    frames: int = 0
    skipped_invalid_pose: int = 0


def read_image(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    if not path.is_file():
        raise ConversionError(f"{path}: file not found")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise ConversionError(f"{path}: not a readable image (corrupt or truncated?)")
    return img


def read_color(path: Path) -> np.ndarray:
    img = read_image(path, cv2.IMREAD_COLOR)
    return img[..., ::-1].copy()  # OpenCV decodes BGR


def read_depth_mm(path: Path, invalid: int | None = None) -> np.ndarray:
    d = read_image(path)
    if d.dtype != np.uint16 or d.ndim != 2:
        raise ConversionError(f"{path}: depth must be a single-channel 16-bit PNG (mm), got {d.dtype} {d.shape}")
    if invalid is not None:
        d = d.copy()
        d[d == invalid] = 0
    return d


def read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    if not path.is_file():
        raise ConversionError(f"{path}: file not found")
    try:
        m = np.loadtxt(path, dtype=np.float64)
    except ValueError as exc:
        raise ConversionError(f"{path}: not a whitespace-separated matrix ({exc})") from exc
    if m.size != shape[0] * shape[1] and not (shape == (3, 3) and m.shape == (4, 4)):
        raise ConversionError(f"{path}: expected a {shape[0]}x{shape[1]} matrix, got shape {m.shape}")
    return m[:3, :3].copy() if shape == (3, 3) and m.shape == (4, 4) else m.reshape(shape)


def read_pose(path: Path) -> np.ndarray | None:
    """A 4x4 camera-to-world pose; None for ScanNet's invalid (-inf) poses; error if not rigid."""
    T = read_matrix(path, (4, 4))
    if not np.all(np.isfinite(T)):
        return None
    err = rigid_error(T)
    if err:
        raise ConversionError(f"{path}: pose is not a rigid transform: {err}")
    return T


def match_size(color: np.ndarray, depth: np.ndarray, where: str, resize_color: bool) -> np.ndarray:
    """Color at the depth's size: resized when the source says so (ScanNet), else an error."""
    if color.shape[:2] == depth.shape[:2]:
        return color
    if not resize_color:
        raise ConversionError(f"{where}: color {color.shape[1]}x{color.shape[0]} and depth "
                              f"{depth.shape[1]}x{depth.shape[0]} differ in size")
    return cv2.resize(color, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_AREA)


# --- 7-Scenes -------------------------------------------------------------------------------

SEVEN_SCENES_K = np.array([[585.0, 0, 320.0], [0, 585.0, 240.0], [0, 0, 1]])
_FRAME_RE = re.compile(r"frame-(\d{6})\.color\.png$")


def seven_scenes(seq_dir: Path, every: int = 1, intrinsics: Path | None = None,
                 fps: float = 30.0, stats: ConversionStats | None = None) -> Iterator[SensorFrame]:
    """Frames of a 7-Scenes sequence folder. Depth 65535 (invalid in 7-Scenes) becomes 0.

    Color and depth come from two Kinect cameras and are not registered; like most users of the
    dataset we use them as if they were (documented in bags/README.md). Stamps are frame number / fps.
    """
    seq_dir = Path(seq_dir)
    if not seq_dir.is_dir():
        raise ConversionError(f"{seq_dir}: not a directory")
    if intrinsics is None:
        candidate = seq_dir.parent / "camera-intrinsics.txt"
        K = read_matrix(candidate, (3, 3)) if candidate.is_file() else SEVEN_SCENES_K
    else:
        K = read_matrix(Path(intrinsics), (3, 3))
    frames = sorted((int(m.group(1)), p) for p in seq_dir.iterdir() if (m := _FRAME_RE.search(p.name)))
    if not frames:
        raise ConversionError(f"{seq_dir}: no frame-NNNNNN.color.png files (is this a 7-Scenes sequence?)")
    for n, color_path in frames[::every]:
        base = seq_dir / f"frame-{n:06d}"
        depth = read_depth_mm(Path(f"{base}.depth.png"), invalid=65535)
        color = match_size(read_color(color_path), depth, str(color_path), resize_color=False)
        T = read_pose(Path(f"{base}.pose.txt"))
        if T is None:
            if stats:
                stats.skipped_invalid_pose += 1
            continue
        if stats:
            stats.frames += 1
        yield SensorFrame(stamp_ns=int(round(n / fps * 1e9)) + 1, color=color, depth=depth, K=K, T_map_camera=T)


# --- TUM RGB-D ------------------------------------------------------------------------------

def _read_tum_list(path: Path, columns: int) -> list[tuple[float, list[str]]]:
    if not path.is_file():
        raise ConversionError(f"{path}: file not found")
    rows = []
    prev = -np.inf
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < columns:
            raise ConversionError(f"{path}:{lineno}: expected {columns} columns, got {len(parts)}")
        t = float(parts[0])
        if t <= prev:
            raise ConversionError(f"{path}:{lineno}: timestamp {parts[0]} is not after the previous one")
        prev = t
        rows.append((t, parts[1:]))
    return rows


def _nearest(times: np.ndarray, t: float) -> int:
    i = int(np.searchsorted(times, t))
    cands = [j for j in (i - 1, i) if 0 <= j < len(times)]
    return min(cands, key=lambda j: abs(times[j] - t))


TUM_DEFAULT_K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])  # TUM's ROS default


def tum(seq_dir: Path, every: int = 1, max_dt: float = 0.02, K: np.ndarray | None = None,
        stats: ConversionStats | None = None) -> Iterator[SensorFrame]:
    """Frames of a TUM RGB-D sequence, associating depth and ground-truth pose to each rgb stamp
    (nearest within max_dt seconds, as TUM's associate.py). Depth PNGs are scaled by 5000 (TUM)
    and converted to millimetres."""
    seq_dir = Path(seq_dir)
    rgb = _read_tum_list(seq_dir / "rgb.txt", 2)
    depth = _read_tum_list(seq_dir / "depth.txt", 2)
    gt = _read_tum_list(seq_dir / "groundtruth.txt", 8)
    dt_depth = np.array([t for t, _ in depth])
    dt_gt = np.array([t for t, _ in gt])
    K = TUM_DEFAULT_K if K is None else K
    for t, (rel,) in [(t, p[:1]) for t, p in rgb][::every]:
        j, k = _nearest(dt_depth, t), _nearest(dt_gt, t)
        if abs(dt_depth[j] - t) > max_dt or abs(dt_gt[k] - t) > max_dt:
            if stats:
                stats.skipped_invalid_pose += 1
            continue
        d = read_image(seq_dir / depth[j][1][0])
        if d.dtype != np.uint16:
            raise ConversionError(f"{seq_dir / depth[j][1][0]}: depth must be 16-bit")
        d_mm = np.clip(np.round(d.astype(np.float64) / 5.0), 0, 65535).astype(np.uint16)
        color = match_size(read_color(seq_dir / rel), d_mm, str(seq_dir / rel), resize_color=False)
        vals = [float(v) for v in gt[k][1][:7]]
        T = pose_to_matrix(np.array(vals[:3]), np.array(vals[3:7]))
        if stats:
            stats.frames += 1
        yield SensorFrame(stamp_ns=int(round(t * 1e9)), color=color, depth=d_mm, K=K, T_map_camera=T)


# --- ScanNet export -------------------------------------------------------------------------

def scannet_label_map(tsv: Path) -> np.ndarray:
    """Lookup table ScanNet raw id -> NYU40 id from scannetv2-labels.combined.tsv."""
    lut = np.zeros(65536, np.uint8)
    with open(tsv, newline="") as f:
        reader = csv.DictReader(f, delimiter="\t")
        if not reader.fieldnames or "id" not in reader.fieldnames or "nyu40id" not in reader.fieldnames:
            raise ConversionError(f"{tsv}: expected the columns 'id' and 'nyu40id'")
        for row in reader:
            if row["id"] and row["nyu40id"]:
                lut[int(row["id"])] = int(row["nyu40id"])
    return lut


def scannet_export(scene_dir: Path, every: int = 10, label_tsv: Path | None = None,
                   stats: ConversionStats | None = None, fps: float = 30.0) -> Iterator[SensorFrame]:
    """Frames of a ScanNet scene exported by ScanNet's SensReader (color/N.jpg, depth/N.png,
    pose/N.txt, intrinsic/intrinsic_depth.txt, optional label-filt/N.png). Color is resized to the
    depth size; frames with -inf poses are skipped and counted."""
    scene_dir = Path(scene_dir)
    K = read_matrix(scene_dir / "intrinsic" / "intrinsic_depth.txt", (3, 3))
    color_dir = scene_dir / "color"
    if not color_dir.is_dir():
        raise ConversionError(f"{color_dir}: not found (is this a ScanNet export?)")
    ids = sorted(int(p.stem) for p in color_dir.glob("*.jpg") if p.stem.isdigit())
    if not ids:
        raise ConversionError(f"{color_dir}: no N.jpg color images")
    lut = None
    label_dir = scene_dir / "label-filt"
    if label_dir.is_dir():
        tsv = label_tsv or next((p for p in (scene_dir / "scannetv2-labels.combined.tsv",
                                             scene_dir.parent / "scannetv2-labels.combined.tsv") if p.is_file()), None)
        lut = scannet_label_map(tsv) if tsv else None
    for n in ids[::every]:
        T = read_pose(scene_dir / "pose" / f"{n}.txt")
        if T is None:
            if stats:
                stats.skipped_invalid_pose += 1
            continue
        depth = read_depth_mm(scene_dir / "depth" / f"{n}.png")
        color = match_size(read_color(color_dir / f"{n}.jpg"), depth, str(color_dir / f"{n}.jpg"), resize_color=True)
        labels = None
        if lut is not None:
            raw = read_image(label_dir / f"{n}.png")
            raw = cv2.resize(raw, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_NEAREST)
            labels = lut[raw.astype(np.int64)]
        if stats:
            stats.frames += 1
        yield SensorFrame(stamp_ns=int(round(n / fps * 1e9)) + 1, color=color, depth=depth, K=K,
                          T_map_camera=T, labels=labels)


def scannet_sens(path: Path, every: int = 10, stats: ConversionStats | None = None,
                 fps: float = 30.0) -> Iterator[SensorFrame]:
    """Frames of a ScanNet .sens file (the format of ScanNet's SensorData.py, version 4): jpeg
    color, zlib-compressed uint16 depth, 4x4 camera-to-world poses. Color is resized to the depth
    size; depth is converted to millimetres with the file's depth shift; -inf poses are skipped."""
    path = Path(path)
    if not path.is_file():
        raise ConversionError(f"{path}: file not found")
    with open(path, "rb") as f:
        def read(fmt: str):
            size = struct.calcsize(fmt)
            buf = f.read(size)
            if len(buf) != size:
                raise ConversionError(f"{path}: truncated .sens file (ended at byte {f.tell()})")
            return struct.unpack("<" + fmt, buf)

        (version,) = read("I")
        if version != 4:
            raise ConversionError(f"{path}: .sens version {version}, only version 4 is supported")
        (name_len,) = read("Q")
        f.read(name_len)
        mats = [np.array(read("16f"), np.float64).reshape(4, 4) for _ in range(4)]
        K = mats[2][:3, :3].copy()  # intrinsic_depth
        color_comp, depth_comp = read("ii")
        cw, ch, dw, dh = read("IIII")
        (depth_shift,) = read("f")
        (n_frames,) = read("Q")
        if color_comp != 2 or depth_comp != 1:
            raise ConversionError(f"{path}: color compression {color_comp} / depth compression {depth_comp}; "
                                  "only jpeg (2) / zlib (1), as ScanNet ships, are supported")
        for i in range(n_frames):
            T = np.array(read("16f"), np.float64).reshape(4, 4)
            t_color, _t_depth, c_size, d_size = read("QQQQ")
            color_bytes, depth_bytes = f.read(c_size), f.read(d_size)
            if len(color_bytes) != c_size or len(depth_bytes) != d_size:
                raise ConversionError(f"{path}: truncated .sens file in frame {i}")
            if i % every:
                continue
            if not np.all(np.isfinite(T)):
                if stats:
                    stats.skipped_invalid_pose += 1
                continue
            err = rigid_error(T)
            if err:
                raise ConversionError(f"{path}: frame {i}: pose is not a rigid transform: {err}")
            bgr = cv2.imdecode(np.frombuffer(color_bytes, np.uint8), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ConversionError(f"{path}: frame {i}: color jpeg cannot be decoded")
            try:
                raw = np.frombuffer(zlib.decompress(depth_bytes), np.uint16)
            except zlib.error as exc:
                raise ConversionError(f"{path}: frame {i}: depth cannot be decompressed ({exc})") from exc
            if raw.size != dw * dh:
                raise ConversionError(f"{path}: frame {i}: depth has {raw.size} pixels, header says {dw}x{dh}")
            depth = raw.reshape(dh, dw)
            if depth_shift != 1000.0:
                depth = np.clip(np.round(depth.astype(np.float64) * (1000.0 / depth_shift)), 0, 65535).astype(np.uint16)
            color = match_size(bgr[..., ::-1].copy(), depth, f"{path} frame {i}", resize_color=True)
            if stats:
                stats.frames += 1
            stamp = int(t_color) * 1000 if t_color else int(round(i / fps * 1e9)) + 1
            yield SensorFrame(stamp_ns=stamp, color=color, depth=depth, K=K, T_map_camera=T)


# --- Bags recorded from real drivers ---------------------------------------------------------

DRIVER_KEYS = {"color_topic", "depth_topic", "camera_info_topic", "map_frame", "camera_frame", "labels_topic",
               "sync_tolerance_ms", "tf_tolerance_ms"}


def load_driver_profile(path: Path) -> dict:
    """A driver profile from params/drivers/*.yaml (topic names, frames, tolerances)."""
    import yaml
    try:
        prof = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConversionError(f"{path}: cannot read driver profile ({exc})") from exc
    unknown = set(prof or {}) - DRIVER_KEYS
    missing = {"color_topic", "depth_topic", "camera_info_topic"} - set(prof or {})
    if unknown or missing:
        raise ConversionError(f"{path}: unknown keys {sorted(unknown)} / missing keys {sorted(missing)}")
    return {"map_frame": "map", "camera_frame": "", "labels_topic": "", "sync_tolerance_ms": 20,
            "tf_tolerance_ms": 50, **prof}


def driver_bag(bag: Path, profile: dict, every: int = 1, stats: ConversionStats | None = None) -> Iterator[SensorFrame]:
    """Frames of a bag recorded from a camera driver plus a SLAM's tf: color (rgb8/bgr8/bgra8) paired
    with the nearest depth (16UC1 / 32FC1) within the sync tolerance, the latest camera info, and the
    camera pose looked up in tf (map -> camera optical frame) at the color stamp. Frames without a
    depth partner or a pose are skipped and counted."""
    from clseg_core.io.bag_io import BagError, image_array, open_reader, stamp_of, typestore
    from clseg_core.sensing.tf_buffer import TfBuffer, TfLookupError

    ts = typestore()
    reader = open_reader(bag)
    try:
        topics = reader.topics
        for key in ("color_topic", "depth_topic", "camera_info_topic"):
            if profile[key] not in topics:
                raise ConversionError(f"bag {bag}: no {key.replace('_topic', '')} topic {profile[key]}; "
                                      f"topics in the bag: {sorted(topics)}")
        tf = TfBuffer()
        for conn, _t, raw in reader.messages(["/tf", "/tf_static"]):
            tf_msg: Any = ts.deserialize_cdr(raw, conn.msgtype)    # a generated message class
            for tr in tf_msg.transforms:
                q, v = tr.transform.rotation, tr.transform.translation
                T = pose_to_matrix(np.array([v.x, v.y, v.z]), np.array([q.x, q.y, q.z, q.w]))
                tf.add(tr.header.frame_id, tr.child_frame_id, stamp_of(tr.header), T, static=conn.topic == "/tf_static")
        wanted = [profile[k] for k in ("color_topic", "depth_topic", "camera_info_topic", "labels_topic")
                  if profile[k] and profile[k] in topics]
        depths: list[tuple[int, np.ndarray]] = []
        labels: dict[int, np.ndarray] = {}
        colors: list[tuple[int, np.ndarray, str]] = []
        info: Any = None
        for conn, _t, raw in reader.messages(wanted):
            msg: Any = ts.deserialize_cdr(raw, conn.msgtype)
            try:
                if conn.topic == profile["camera_info_topic"]:
                    info = info if info is not None else msg
                elif conn.topic == profile["depth_topic"]:
                    depths.append((stamp_of(msg.header), image_array(msg)))
                elif conn.topic == profile["labels_topic"]:
                    labels[stamp_of(msg.header)] = image_array(msg)
                else:
                    colors.append((stamp_of(msg.header), image_array(msg), msg.header.frame_id))
            except BagError as exc:
                raise ConversionError(f"bag {bag}: {conn.topic}: {exc}") from exc
    finally:
        reader.close()
    if info is None:
        raise ConversionError(f"bag {bag}: no message on {profile['camera_info_topic']}")
    K = np.asarray(info.k, np.float64).reshape(3, 3)
    depth_stamps = np.array([s for s, _ in depths], np.int64)
    tol = int(profile["sync_tolerance_ms"] * 1e6)
    for n, (stamp, color, frame_id) in enumerate(colors[::every]):
        j = _nearest(depth_stamps, stamp) if len(depth_stamps) else -1
        if j < 0 or abs(int(depth_stamps[j]) - stamp) > tol:
            if stats:
                stats.skipped_invalid_pose += 1
            continue
        try:
            T = tf.lookup(profile["map_frame"], profile["camera_frame"] or frame_id, stamp,
                          int(profile["tf_tolerance_ms"] * 1e6))
        except TfLookupError:
            if stats:
                stats.skipped_invalid_pose += 1
            continue
        depth = depths[j][1]
        color = match_size(color, depth, f"bag {bag} color at {stamp}", resize_color=False)
        if stats:
            stats.frames += 1
        yield SensorFrame(stamp_ns=stamp, color=color, depth=depth, K=K, T_map_camera=T, labels=labels.get(stamp))


# --- Multi-scene bags -----------------------------------------------------------------------

@dataclass
class Scene:
    name: str
    frames: Callable[[], Iterator[SensorFrame]]  # called twice (count, write) unless count is given
    task_id: int
    count: int | None = None  # frames the scene yields, when known up front


def write_scenes(out: Path, scenes: list[Scene], train_fraction: float = 0.8, storage: str = "mcap",
                 color_format: str = "raw", log: Callable[[str], None] = print) -> Path:
    """Write scenes into one bag as consecutive tasks. Per scene the first `train_fraction` of the
    frames are training frames, the rest test frames (FrameMeta.split). Stamps are shifted so that
    they increase across scenes."""
    with FrameBagWriter(out, storage=storage, color_format=color_format) as writer:
        offset = 0
        for scene in scenes:
            n = scene.count if scene.count is not None else sum(1 for _ in scene.frames())
            if n == 0:
                raise ConversionError(f"scene {scene.name}: no usable frames")
            n_train = int(round(n * train_fraction))
            first = last = None
            for i, frame in enumerate(progress(scene.frames(), n, f"scene {scene.name}")):
                if first is None:
                    first = frame.stamp_ns
                    shift = max(0, offset - first + 1)
                    writer.task_event(scene.task_id, scene.name, EVENT_START, first + shift)
                frame.stamp_ns += shift
                writer.write_frame(frame, scene.task_id, SPLIT_TRAIN if i < n_train else SPLIT_TEST)
                last = frame.stamp_ns
            assert last is not None, f"scene {scene.name}: frames() yielded nothing"
            writer.task_event(scene.task_id, scene.name, EVENT_END, last + 1)
            offset = last + 2
            log(f"scene {scene.name}: task {scene.task_id}, {n} frames ({n_train} train, {n - n_train} test)")
    return out
