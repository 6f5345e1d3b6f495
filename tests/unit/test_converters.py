"""Dataset converters: real 7-Scenes frames (skipped without ../shared/data), TUM and ScanNet
layouts made here, multi-scene task/split marking, and clear errors for bad input."""
from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from bag_fixtures import SEVEN_SCENES
from clseg_core.io import converters as cv
from clseg_core.io.bag_io import read_frames
from clseg_core.io.bag_tools import info

needs_7scenes = pytest.mark.skipif(not SEVEN_SCENES.is_dir(), reason=f"real recordings not found at {SEVEN_SCENES}")


@needs_7scenes
def test_seven_scenes_two_sequences_become_two_tasks(tmp_path):
    scenes = [cv.Scene(name=s, task_id=i + 1, frames=lambda s=s: cv.seven_scenes(SEVEN_SCENES / s, every=5))
              for i, s in enumerate(["seq-a", "seq-b"])]
    bag = cv.write_scenes(tmp_path / "7s", scenes, log=lambda m: None)
    frames = list(read_frames(bag))
    assert len(frames) == 20
    assert [f.task_id for f in frames] == [1] * 10 + [2] * 10
    assert [f.split for f in frames[:10]] == [0] * 8 + [1] * 2
    stamps = [f.frame.stamp_ns for f in frames]
    assert stamps == sorted(stamps) and len(set(stamps)) == 20
    f0 = frames[0].frame
    raw = cv2.imread(str(SEVEN_SCENES / "seq-a" / "frame-000150.depth.png"), cv2.IMREAD_UNCHANGED)
    expected = raw.copy()
    expected[raw == 65535] = 0
    np.testing.assert_array_equal(f0.depth, expected)
    assert f0.K[0, 0] == 585.0 and f0.color.shape == (480, 640, 3)
    # 7-Scenes rotations are orthonormal only to ~1e-4; the bag stores a unit quaternion.
    np.testing.assert_allclose(f0.T_map_camera, np.loadtxt(SEVEN_SCENES / "seq-a" / "frame-000150.pose.txt"),
                               atol=5e-4)
    assert info(bag).topics["/task_events"].readable == 4


@needs_7scenes
def test_seven_scenes_bad_input_names_the_file(tmp_path):
    seq = tmp_path / "seq"
    shutil.copytree(SEVEN_SCENES / "seq-a", seq)
    (seq / "frame-000152.depth.png").write_bytes(b"not a png")
    with pytest.raises(cv.ConversionError, match=r"frame-000152\.depth\.png: not a readable image"):
        list(cv.seven_scenes(seq))
    (seq / "frame-000152.depth.png").unlink()
    with pytest.raises(cv.ConversionError, match=r"frame-000152\.depth\.png: file not found"):
        list(cv.seven_scenes(seq))
    shutil.copy(SEVEN_SCENES / "seq-a" / "frame-000152.depth.png", seq)
    np.savetxt(seq / "frame-000153.pose.txt", np.diag([2.0, 1, 1, 1]))
    with pytest.raises(cv.ConversionError, match=r"frame-000153\.pose\.txt: pose is not a rigid transform"):
        list(cv.seven_scenes(seq))


def _write_tum(root, n=6, dt_depth=0.005):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb, dep, gt = ["# rgb"], ["# depth"], ["# gt"]
    for i in range(n):
        t = 100.0 + i / 30
        cv2.imwrite(str(root / f"rgb/{t:.6f}.png"), np.full((48, 64, 3), i * 10, np.uint8))
        cv2.imwrite(str(root / f"depth/{t + dt_depth:.6f}.png"), np.full((48, 64), 5000 * (i + 1), np.uint16))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep.append(f"{t + dt_depth:.6f} depth/{t + dt_depth:.6f}.png")
        gt.append(f"{t + 0.001:.6f} {i * 0.1} 0 0 0 0 0 1")
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(dep) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")


def test_tum_association_and_depth_scale(tmp_path):
    _write_tum(tmp_path / "tum")
    frames = list(cv.tum(tmp_path / "tum"))
    assert len(frames) == 6
    assert frames[2].depth[0, 0] == 3000  # 15000 / 5000 m = 3 m = 3000 mm
    assert frames[3].T_map_camera[0, 3] == pytest.approx(0.3)


def test_tum_non_monotonic_timestamps(tmp_path):
    _write_tum(tmp_path / "tum")
    lines = (tmp_path / "tum" / "rgb.txt").read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    (tmp_path / "tum" / "rgb.txt").write_text("\n".join(lines))
    with pytest.raises(cv.ConversionError, match=r"rgb\.txt:4: timestamp .* is not after the previous one"):
        list(cv.tum(tmp_path / "tum"))


def _write_scannet(root, n=25):
    for d in ("color", "depth", "pose", "intrinsic", "label-filt"):
        (root / d).mkdir(parents=True)
    K4 = np.eye(4)
    K4[:3, :3] = [[57.7, 0, 32], [0, 57.7, 24], [0, 0, 1]]
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", K4)  # ScanNet stores a 4x4
    (root / "scannetv2-labels.combined.tsv").write_text("id\traw_category\tnyu40id\n1\twall\t1\n2\tchair\t5\n3\tfloor\t2\n")
    for i in range(n):
        cv2.imwrite(str(root / "color" / f"{i}.jpg"), np.full((96, 128, 3), 100, np.uint8))  # 2x the depth size
        cv2.imwrite(str(root / "depth" / f"{i}.png"), np.full((48, 64), 1500, np.uint16))
        cv2.imwrite(str(root / "label-filt" / f"{i}.png"), np.full((96, 128), 1 + i % 3, np.uint16))
        T = np.eye(4)
        if i == 10:
            T[:] = -np.inf  # ScanNet marks lost tracking like this
        np.savetxt(root / "pose" / f"{i}.txt", T)


def test_scannet_export_subsampling_labels_and_invalid_poses(tmp_path):
    _write_scannet(tmp_path / "scene0000_00")
    stats = cv.ConversionStats()
    frames = list(cv.scannet_export(tmp_path / "scene0000_00", every=5, stats=stats))
    assert [f.stamp_ns for f in frames] == sorted(f.stamp_ns for f in frames)
    assert len(frames) == 4 and stats.skipped_invalid_pose == 1  # 0, 5, (10 skipped), 15, 20
    assert frames[0].color.shape == (48, 64, 3)  # resized to the depth size
    assert set(np.unique(frames[1].labels)) == {2}  # frame 5: raw id 1 + 5 % 3 = 3 (floor) -> NYU40 2
    assert frames[0].K[0, 0] == pytest.approx(57.7)


def test_scannet_missing_intrinsics(tmp_path):
    _write_scannet(tmp_path / "s")
    (tmp_path / "s" / "intrinsic" / "intrinsic_depth.txt").unlink()
    with pytest.raises(cv.ConversionError, match=r"intrinsic_depth\.txt: file not found"):
        list(cv.scannet_export(tmp_path / "s"))


def test_convert_cli_reports_errors_without_a_traceback(tmp_path):
    import subprocess
    import sys
    res = subprocess.run([sys.executable, "-m", "clseg_tools.cli", "convert", "7scenes", str(tmp_path / "missing"),
                          "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert res.returncode == 1
    assert "missing: not a directory" in res.stderr and "Traceback" not in res.stderr


def _write_sens(path, n=12, bad_pose_at=4, truncate=False):
    import struct
    import zlib
    K = np.eye(4)
    K[:3, :3] = [[57.7, 0, 32], [0, 57.7, 24], [0, 0, 1]]
    with open(path, "wb") as f:
        f.write(struct.pack("<IQ", 4, 6) + b"kinect")
        for m in (K, np.eye(4), K, np.eye(4)):
            f.write(struct.pack("<16f", *m.reshape(-1)))
        f.write(struct.pack("<iiIIIIfQ", 2, 1, 128, 96, 64, 48, 1000.0, n))
        for i in range(n):
            T = np.eye(4)
            T[0, 3] = i * 0.1
            if i == bad_pose_at:
                T[:] = -np.inf
            ok, jpg = cv2.imencode(".jpg", np.full((96, 128, 3), 10 * i, np.uint8))
            depth = zlib.compress(np.full((48, 64), 1000 + i, np.uint16).tobytes())
            f.write(struct.pack("<16f", *T.reshape(-1)) + struct.pack("<QQQQ", 0, 0, len(jpg), len(depth)))
            f.write(jpg.tobytes() + depth)
    if truncate:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) - 50])


def test_scannet_sens_file(tmp_path):
    _write_sens(tmp_path / "scene.sens")
    stats = cv.ConversionStats()
    frames = list(cv.scannet_sens(tmp_path / "scene.sens", every=2, stats=stats))
    assert len(frames) == 5 and stats.skipped_invalid_pose == 1  # 0 2 (4 skipped) 6 8 10
    assert frames[1].depth[0, 0] == 1002 and frames[1].color.shape == (48, 64, 3)
    assert frames[2].T_map_camera[0, 3] == pytest.approx(0.6)


def test_truncated_sens_file_is_named(tmp_path):
    _write_sens(tmp_path / "t.sens", truncate=True)
    with pytest.raises(cv.ConversionError, match=r"t\.sens: truncated \.sens file in frame 11"):
        list(cv.scannet_sens(tmp_path / "t.sens", every=1))
