"""Approximate time sync and the tf buffer (ROS-free parts of the pose intake)."""
from __future__ import annotations

import numpy as np
import pytest

from clseg_core.geometry import matrix_to_quaternion, pose_to_matrix, quaternion_to_matrix, rigid_error
from clseg_core.sync import FrameSync
from clseg_core.tf_buffer import TfBuffer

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
