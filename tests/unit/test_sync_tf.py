"""Approximate time sync and the tf buffer (ROS-free parts of the pose intake)."""
from __future__ import annotations

import numpy as np
import pytest

from clseg_core.common.geometry import matrix_to_quaternion, pose_to_matrix, quaternion_to_matrix, rigid_error
from clseg_core.sensing.sync import FrameSync
from clseg_core.sensing.tf_buffer import TfBuffer

MS = 1_000_000


def test_nearest_partner_within_tolerance_in_any_arrival_order():
    sync = FrameSync("color", ["depth", "probs"], tolerance_ns=10 * MS)
    assert sync.add("color", 100 * MS, "c1") == []
    assert sync.add("depth", 95 * MS, "d0") == []
    assert sync.add("depth", 103 * MS, "d1") == []  # d1 is closer; probs still missing
    out = sync.add("probs", 100 * MS, "p1")
    assert out == [(100 * MS, {"color": "c1", "depth": "d1", "probs": "p1"})]


def test_unmatched_reference_is_dropped_with_a_reason():
    sync = FrameSync("color", ["depth"], tolerance_ns=5 * MS)
    sync.add("color", 100 * MS, "c1")
    sync.add("color", 133 * MS, "c2")
    out = sync.add("depth", 134 * MS, "d2")  # c1 has no depth within 5 ms: dropped; c2 matched
    assert out == [(133 * MS, {"color": "c2", "depth": "d2"})]
    assert sync.dropped == {"no depth within 5.0 ms": 1}


def test_a_silent_stream_bounds_the_queue():
    sync = FrameSync("color", ["depth"], tolerance_ns=5 * MS, max_pending=4)
    for i in range(10):
        assert sync.add("color", i * 33 * MS, i) == []
    assert len(sync.buffers["color"]) == 4
    assert sync.dropped == {"depth missing or late": 6}


def test_out_of_order_messages_are_counted():
    sync = FrameSync("color", ["depth"], tolerance_ns=5 * MS)
    sync.add("depth", 100 * MS, "d")
    sync.add("depth", 90 * MS, "late")
    assert sync.dropped == {"depth out of order": 1}


def test_quaternion_round_trip_and_rigidity():
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quaternion_to_matrix(q)
        assert rigid_error(pose_to_matrix(np.zeros(3), q)) is None
        np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R, atol=1e-12)
    assert "reflection" in rigid_error(np.diag([1.0, 1, -1, 1]))
    assert "not orthonormal" in rigid_error(np.diag([2.0, 1, 1, 1]))


def test_tf_chain_with_static_and_interpolated_transforms():
    tf = TfBuffer()
    Rz90 = pose_to_matrix(np.zeros(3), np.array([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]))
    tf.add("base", "camera", 0, pose_to_matrix(np.array([0.0, 0, 1]), np.array([0, 0, 0, 1.0])), static=True)
    tf.add("map", "base", 0, np.eye(4))
    tf.add("map", "base", 10 * MS, pose_to_matrix(np.array([1.0, 0, 0]), matrix_to_quaternion(Rz90[:3, :3])))
    T = tf.lookup("map", "camera", 5 * MS)
    np.testing.assert_allclose(T[:3, 3], [0.5, 0, 1], atol=1e-9)  # halfway, camera 1 m above base
    angle = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
    assert angle == pytest.approx(45.0)
    np.testing.assert_allclose(tf.lookup("camera", "map", 5 * MS) @ T, np.eye(4), atol=1e-9)


def test_time_jump_detector_sees_a_loop_not_jitter():
    from clseg_core.sensing.sync import TimeJumpDetector
    d = TimeJumpDetector(tolerance_ns=100_000_000)
    assert [d.check("color", s) for s in (0, 33_000_000, 66_000_000)] == [0, 0, 0]
    assert d.check("color", 50_000_000) == 0          # 16 ms back: reordering, not a jump
    assert d.check("color", -50_000_000) == 116_000_000  # 116 ms back: a jump
    d2 = TimeJumpDetector(tolerance_ns=100_000_000)
    for s in range(0, 2_000_000_000, 33_000_000):
        d2.check("color", s)
    assert d2.check("color", 10_000_000) > 1_900_000_000  # the bag started again
    assert d2.check("depth", 20_000_000) == 0             # every stream starts afresh after a jump


def test_frame_sync_reset_and_tf_clear_keep_static():
    import numpy as np
    from clseg_core.sensing.sync import FrameSync
    from clseg_core.sensing.tf_buffer import TfBuffer
    sync = FrameSync("color", ["depth"], 20_000_000)
    sync.add("color", 5_000_000_000, "c")
    assert sync.add("color", 1_000_000_000, "old") == [] and sync.dropped["color out of order"] == 1
    sync.reset()
    sync.add("color", 1_000_000_000, "c1")
    assert sync.add("depth", 1_000_000_000, "d1")[0][1] == {"color": "c1", "depth": "d1"}
    tf = TfBuffer()
    tf.add("base", "camera", 0, np.eye(4), static=True)
    tf.add("map", "base", 5, np.eye(4))
    tf.clear(keep_static=True)
    assert tf.newest_stamp() == 0
    assert np.allclose(tf.lookup("base", "camera", 123), np.eye(4))


def test_sequence_gaps_count_lost_messages():
    from clseg_core.io.sequence_loss import LossCounter
    c = LossCounter()
    assert [c.add(s, 1) for s in (5, 6, 9, 10)] == [False, False, True, False]
    assert c.lost == 2 and c.first == 5
    c.add(1, 1)                      # a new publisher (restart): counting starts again
    c.add(3, 1)
    assert c.lost == 3
    c.add(4, 2)                      # two publishers: sequence numbers interleave, not counted
    assert c.untracked == 1 and c.lost == 3


def test_label_free_figures():
    import numpy as np
    from clseg_core.mapping.label_quality import agreement, depth_agreement
    cast = np.array([[1.0, 2.0], [0.0, 3.0]], np.float32)
    measured = np.array([[1.01, 2.5], [1.0, np.nan]], np.float32)
    med, inl = depth_agreement(cast, measured)
    assert abs(med - 0.255) < 1e-6 and inl == 0.5  # pixels with both depths: (0,0) 1 cm, (0,1) 50 cm
    assert all(np.isnan(depth_agreement(np.zeros((2, 2)), measured)))
    assert agreement(np.array([1, 2, 3]), np.array([1, 0, 4])) == (1, 2)


def test_tf_buffer_keeps_only_its_cache_time_behind_the_newest_transform():
    from clseg_core.sensing.tf_buffer import TfLookupError
    tf = TfBuffer(cache_ns=10_000 * MS)
    tf.add("base", "camera", 0, np.eye(4), static=True)
    period = 33 * MS                      # 30 Hz for 10 minutes
    for i in range(18_000):
        tf.add("map", "base", i * period, pose_to_matrix(np.array([i * 0.001, 0, 0]), np.array([0, 0, 0, 1.0])))
    newest = 17_999 * period
    assert len(tf) <= 1 + 10_000 // 33 + 2            # one static + 10 s of the 30 Hz edge
    assert tf.lookup("map", "base", newest - 5_000 * MS)[0, 3] == pytest.approx((17_999 - 5_000 / 33) * 0.001)
    assert np.allclose(tf.lookup("base", "camera", 0), np.eye(4))  # static transforms are never dropped
    with pytest.raises(TfLookupError, match="before the first"):
        tf.lookup("map", "base", newest - 11_000 * MS)
    unbounded = TfBuffer()
    for i in range(1000):
        unbounded.add("map", "base", i * period, np.eye(4))
    assert len(unbounded) == 1000
    with pytest.raises(ValueError, match="cache_ns"):
        TfBuffer(cache_ns=0)


def test_after_a_jump_late_messages_of_the_old_timeline_are_stale_not_a_second_jump():
    from clseg_core.sensing.sync import TimeJumpDetector
    d = TimeJumpDetector(tolerance_ns=100 * MS)
    for k in range(400):                                   # a 13.3 s bag at 30 Hz
        for key in ("color", "tf camera", "prediction"):
            assert not d.stale(key, k * 33 * MS)
            d.check(key, k * 33 * MS)
    assert d.check("color", 0) > 13_000 * MS               # the loop starts again
    assert d.stale("prediction", 13_150 * MS)              # the old loop's last prediction, late
    assert d.stale("tf camera", 13_180 * MS)
    assert not d.stale("tf camera", 33 * MS)               # the new loop's transforms are not
    assert d.check("tf camera", 33 * MS) == 0
    assert not d.stale("tf camera", 13_180 * MS)           # once the edge is on the new timeline, a
    assert d.check("tf camera", 66 * MS) == 0              # stamp far back is a jump again, as before
    assert not d.stale("depth", 150 * MS)                  # a stream a little ahead of the new timeline
    for k in range(3, 300):                                # the new loop goes on past the middle ...
        d.check("color", k * 33 * MS)
    assert not d.stale("camera_info", 9_900 * MS)          # ... where a stream silent until now is not shut out
    fresh = TimeJumpDetector(tolerance_ns=100 * MS)
    assert not fresh.stale("color", 5_000 * MS)            # nothing is stale before any jump


def test_high_water_mark_counts_the_most_messages_each_stream_held():
    sync = FrameSync("color", ["depth"], tolerance_ns=5 * MS, max_pending=4)
    for i in range(3):
        sync.add("color", i * 33 * MS, i)          # depth is late: three colour images wait
    sync.add("depth", 66 * MS, "d2")                # matches colour 2; colours 0 and 1 are dropped
    assert len(sync.buffers["color"]) == 0
    assert sync.high_water == {"color": 3, "depth": 1}
    for i in range(3, 10):
        sync.add("color", i * 33 * MS, i)
    assert sync.high_water["color"] == 4            # bounded by max_pending
