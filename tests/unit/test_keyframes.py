"""Keyframe selection (clseg_core.sensing.keyframes): the time schedule, motion, resets."""
from __future__ import annotations

import numpy as np

from clseg_core.sensing.keyframes import KeyframeSelector

FRAME_NS = 33_333_333   # a 30 Hz camera's stamps, as a bag of it stores them


def keyframes(selector: KeyframeSelector, frames: list[int], poses: list[np.ndarray] | None = None) -> list[int]:
    poses = poses or [np.eye(4)] * len(frames)
    return [i for i, T in zip(frames, poses) if selector(i * FRAME_NS, T)]


def test_a_period_of_a_tenth_of_a_second_is_every_third_frame_at_30_hz():
    assert keyframes(KeyframeSelector(interval_s=0.1), list(range(30))) == list(range(0, 30, 3))


def test_a_missing_frame_delays_one_keyframe_not_the_ones_after_it():
    frames = [i for i in range(30) if i not in (3, 13, 14)]   # skipped by the segmentation node
    # 4 instead of 3, and 6 on time again; 13 and 14 missing do not matter (15 is due)
    assert keyframes(KeyframeSelector(interval_s=0.1), frames) == [0, 4, 6, 9, 12, 15, 18, 21, 24, 27]
    # measuring from the last keyframe would have given 0, 4, 7, 10, ...: a third of a keyframe lost per gap


def test_a_long_gap_restarts_the_schedule_without_a_burst():
    frames = list(range(7)) + list(range(20, 30))
    assert keyframes(KeyframeSelector(interval_s=0.1), frames) == [0, 3, 6, 20, 23, 26, 29]


def test_a_slower_camera_keeps_the_average_rate():
    frames = list(range(0, 60, 2))   # 15 Hz
    keys = keyframes(KeyframeSelector(interval_s=0.1), frames)
    assert len(keys) == 20            # 10 a second over the 2 s, not 7.5 (every second frame)


def test_no_thresholds_make_every_frame_a_keyframe():
    assert keyframes(KeyframeSelector(), list(range(5))) == list(range(5))


def test_motion_makes_a_keyframe_and_restarts_the_schedule():
    poses = []
    for i in range(12):
        T = np.eye(4)
        T[0, 3] = 0.5 if i >= 4 else 0.0   # the camera jumps 0.5 m at frame 4
        poses.append(T)
    sel = KeyframeSelector(min_translation_m=0.3, interval_s=0.1)
    assert keyframes(sel, list(range(12)), poses) == [0, 3, 4, 7, 10]


def test_reset_makes_the_next_frame_a_keyframe():
    sel = KeyframeSelector(interval_s=0.1)
    assert sel(0, np.eye(4)) and not sel(FRAME_NS, np.eye(4))
    sel.reset()
    assert sel(2 * FRAME_NS, np.eye(4))
