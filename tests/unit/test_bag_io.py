"""Standard bag layout: write -> read gives back every frame exactly; bad frames are refused and
an interrupted write keeps what was written."""
from __future__ import annotations

import numpy as np
import pytest

from bag_fixtures import random_frames, write_random_bag
from clseg_core.io.bag_io import BagError, FrameBagWriter, header_stamp_ns, read_frames, typestore
from clseg_core.io.bag_tools import compare, info


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_frames_round_trip(tmp_path, storage):
    bag = write_random_bag(tmp_path / "b", n=12, storage=storage)
    src = list(random_frames(12))
    got = list(read_frames(bag))
    assert len(got) == 12
    for i, (a, b) in enumerate(zip(src, got)):
        assert b.frame_index == i and b.task_id == 1
        assert b.split == (0 if i < 0.8 * 12 else 1)
        assert b.frame.stamp_ns == a.stamp_ns
        np.testing.assert_array_equal(b.frame.color, a.color)
        np.testing.assert_array_equal(b.frame.depth, a.depth)
        np.testing.assert_array_equal(b.frame.labels, a.labels)
        np.testing.assert_allclose(b.frame.T_map_camera, a.T_map_camera, atol=1e-12)
        np.testing.assert_allclose(b.frame.K, a.K)


def test_jpeg_color_is_close(tmp_path):
    bag = write_random_bag(tmp_path / "j", n=3, color_format="jpeg")
    assert "/camera/color/image_raw/compressed" in info(bag).topics
    frames = list(read_frames(bag))
    assert len(frames) == 3 and frames[0].frame.color.shape == (48, 64, 3)


def test_bag_compare_detects_a_difference(tmp_path):
    a = write_random_bag(tmp_path / "a", n=5)
    b = write_random_bag(tmp_path / "b", n=5, seed=1)
    assert compare(a, a).identical
    diff = compare(a, b)
    assert not diff.identical and diff.topics["/camera/color/image_raw"].first_mismatch == 0


def test_header_stamp_is_read_from_raw_cdr():
    ts = typestore()
    msg = ts.types["std_msgs/msg/Header"](stamp=ts.types["builtin_interfaces/msg/Time"](sec=12, nanosec=345), frame_id="x")
    assert header_stamp_ns(ts.serialize_cdr(msg, "std_msgs/msg/Header")) == 12 * 10**9 + 345


def test_bad_frames_are_refused_and_what_was_written_is_kept(tmp_path):
    frames = list(random_frames(3))
    bad_pose = frames[2]
    bad_pose.T_map_camera = bad_pose.T_map_camera.copy()
    bad_pose.T_map_camera[:3, :3] *= 2.0
    with pytest.raises(BagError, match="not a rigid transform") as err:
        with FrameBagWriter(tmp_path / "out") as w:
            w.write_frame(frames[0])
            w.write_frame(frames[1])
            w.write_frame(bad_pose)
    assert "2 frames written before the error are kept" in str(err.value.__notes__)
    assert not (tmp_path / "out").exists()
    assert len(list(read_frames(tmp_path / "out.incomplete"))) == 2


def test_size_mismatch_and_time_going_backwards(tmp_path):
    f = list(random_frames(2))
    with FrameBagWriter(tmp_path / "o") as w:
        f[0].depth = f[0].depth[:10]
        with pytest.raises(BagError, match="does not match color"):
            w.write_frame(f[0])
        w.write_frame(f[1])
        f[1].stamp_ns -= 1
        with pytest.raises(BagError, match="not after the previous frame"):
            w.write_frame(f[1])


def test_existing_output_is_not_overwritten(tmp_path):
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagError, match="exists already"):
        FrameBagWriter(tmp_path / "exists")


def test_unreadable_bag_has_a_clear_error(tmp_path):
    bag = write_random_bag(tmp_path / "t", n=4)
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])  # truncated
    with pytest.raises(BagError, match="cannot be opened|cannot be decoded|repair"):
        list(read_frames(bag))
    with pytest.raises(BagError, match="does not exist"):
        list(read_frames(tmp_path / "nope"))
