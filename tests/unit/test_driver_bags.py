"""Bags recorded from real camera drivers (Azure Kinect, RealSense topic names and encodings) with
poses from a SLAM's tf convert into the standard layout through the profiles in params/drivers/."""
from __future__ import annotations

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from clseg_core.io import converters as cv
from clseg_core.io.bag_io import SENSOR_QOS, LATCHED_QOS, camera_info_msg, image_msg, typestore, _header, _pose_fields
from clseg_core.common.geometry import pose_to_matrix
from clseg_core.sensing.tf_buffer import TfBuffer, TfLookupError
from bag_fixtures import ROOT


def _tf(parent, child, stamp, T):
    t = typestore().types
    vec, _, quat = _pose_fields(T)
    return t["geometry_msgs/msg/TransformStamped"](header=_header(stamp, parent), child_frame_id=child,
                                                   transform=t["geometry_msgs/msg/Transform"](translation=vec, rotation=quat))


def write_azure_like_bag(path, n=10):
    """bgra8 color on /rgb/image_raw, depth_to_rgb 16UC1, SLAM tf map->odom->camera_base at 10 Hz,
    static camera_base->rgb_camera_link, depth stamps 5 ms after color."""
    ts = typestore()
    t = ts.types
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = {name: w.add_connection(name, typ, typestore=ts, offered_qos_profiles=[qos]) for name, typ, qos in [
        ("/rgb/image_raw", "sensor_msgs/msg/Image", SENSOR_QOS), ("/depth_to_rgb/image_raw", "sensor_msgs/msg/Image", SENSOR_QOS),
        ("/rgb/camera_info", "sensor_msgs/msg/CameraInfo", SENSOR_QOS), ("/tf", "tf2_msgs/msg/TFMessage", SENSOR_QOS),
        ("/tf_static", "tf2_msgs/msg/TFMessage", LATCHED_QOS)]}
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    static = pose_to_matrix(np.array([0.0, 0.03, 0.0]), np.array([-0.5, 0.5, -0.5, 0.5]))
    w.write(conns["/tf_static"], 1, ts.serialize_cdr(t["tf2_msgs/msg/TFMessage"](
        transforms=[_tf("camera_base", "rgb_camera_link", 0, static)]), "tf2_msgs/msg/TFMessage"))
    t0 = 10**9
    for k in range(0, n * 33_333_333 + 200_000_000, 100_000_000):  # SLAM at 10 Hz, x = 1 m/s
        T = np.eye(4)
        T[0, 3] = k / 1e9
        msg = t["tf2_msgs/msg/TFMessage"](transforms=[_tf("map", "odom", t0 + k, np.eye(4)), _tf("odom", "camera_base", t0 + k, T)])
        w.write(conns["/tf"], t0 + k, ts.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
    for i in range(n):
        s = t0 + i * 33_333_333 + 50_000_000
        bgra = np.zeros((48, 64, 4), np.uint8)
        bgra[..., 0], bgra[..., 2], bgra[..., 3] = 200, 10 * i, 255  # blue high, red = 10 i
        w.write(conns["/rgb/image_raw"], s, ts.serialize_cdr(image_msg(bgra, "bgra8", s, "rgb_camera_link"), "sensor_msgs/msg/Image"))
        d = np.full((48, 64), 1000 + i, np.uint16)
        w.write(conns["/depth_to_rgb/image_raw"], s + 5_000_000,
                ts.serialize_cdr(image_msg(d, "16UC1", s + 5_000_000, "rgb_camera_link"), "sensor_msgs/msg/Image"))
        w.write(conns["/rgb/camera_info"], s, ts.serialize_cdr(camera_info_msg(K, 64, 48, s), "sensor_msgs/msg/CameraInfo"))
    w.close()
    return path, static


def test_azure_kinect_profile(tmp_path):
    bag, static = write_azure_like_bag(tmp_path / "azure")
    prof = cv.load_driver_profile(ROOT / "params" / "drivers" / "azure_kinect.yaml")
    frames = list(cv.driver_bag(bag, prof))
    assert len(frames) == 10
    f3 = frames[3]
    assert f3.color[0, 0].tolist() == [30, 0, 200]  # bgra8 -> rgb8
    assert f3.depth[0, 0] == 1003
    x = (50_000_000 + 3 * 33_333_333) / 1e9  # interpolated between the 10 Hz SLAM poses
    expected = np.eye(4)
    expected[0, 3] = x
    np.testing.assert_allclose(f3.T_map_camera, expected @ static, atol=1e-6)


def test_realsense_profile_reports_missing_topics(tmp_path):
    bag, _ = write_azure_like_bag(tmp_path / "azure", n=2)
    prof = cv.load_driver_profile(ROOT / "params" / "drivers" / "realsense.yaml")
    with pytest.raises(cv.ConversionError, match="no color topic /camera/camera/color/image_raw"):
        list(cv.driver_bag(bag, prof))


def test_tf_lookup_errors_are_explicit():
    tf = TfBuffer()
    tf.add("map", "cam", 10**9, np.eye(4))
    with pytest.raises(TfLookupError, match="no tf path from 'other' to 'map'"):
        tf.lookup("map", "other", 10**9)
    with pytest.raises(TfLookupError, match="after the last transform"):
        tf.lookup("map", "cam", 2 * 10**9, tolerance_ns=10**6)
