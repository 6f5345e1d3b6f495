"""The RGB-D odometry fallback (clseg_core/sensing/odometry.py): tracks real frames with large motion, where
the depth alignment alone is lost, and refuses bad options."""
from __future__ import annotations

import numpy as np
import pytest

from clseg_core.sensing.odometry import RgbdOdometry
from clseg_core.sim.synth import generate_scene
from benchmarks.bench_odometry import SEVEN_SCENES, resized


def _run(frames, **options) -> tuple[RgbdOdometry, list[float]]:
    odo = RgbdOdometry(voxel_size=0.02, **options)
    gt0 = np.linalg.inv(frames[0].T_map_camera)
    errors = []
    for f in frames:
        r = odo.track(f.depth_m(), f.K, f.color)
        errors.append(float(np.linalg.norm(r.T_map_camera[:3, 3] - (gt0 @ f.T_map_camera)[:3, 3])))
    return odo, errors


def test_synthetic_room_with_four_times_the_motion_is_tracked():
    frames = resized(list(generate_scene("source_a", 0, 60, 640, 480))[::4], 320, 240)
    odo, errors = _run(frames)
    assert odo.lost == 0
    assert np.median(errors) < 0.04, errors


@pytest.mark.skipif(not (SEVEN_SCENES / "seq-b").is_dir(), reason="needs ../shared/data/7scenes-kinect")
def test_real_close_up_with_large_motion_is_tracked_with_colour_features():
    from clseg_core.io.converters import seven_scenes
    frames = resized(list(seven_scenes(SEVEN_SCENES / "seq-b"))[:40:2], 320, 240)  # 5 cm between frames
    _, before_errors = _run(frames, features=False, predict_motion=False)
    odo, errors = _run(frames)
    # Each frame starts from the colour features or, once two frames are tracked, from the last step.
    assert odo.lost <= 1 and odo.feature_inits + odo.predicted >= len(frames) - 2
    assert np.median(errors) < 0.05 < np.median(before_errors), (np.median(errors), np.median(before_errors))


def test_large_motion_starts_from_the_last_step_and_needs_fewer_features():
    frames = resized(list(generate_scene("source_a", 0, 60, 640, 480))[::4], 320, 240)
    without, _ = _run(frames, predict_motion=False)
    odo, errors = _run(frames)
    assert odo.lost == 0 and odo.predicted >= len(frames) // 2
    assert odo.feature_inits < without.feature_inits, (odo.feature_inits, without.feature_inits)
    assert np.median(errors) < 0.04, errors


def test_bad_track_scale_is_refused():
    with pytest.raises(ValueError, match="track_scale"):
        RgbdOdometry(track_scale=0.3)
