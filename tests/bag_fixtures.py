"""Small bags the tests make themselves."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from clseg_core.io.bag_io import FrameBagWriter, SPLIT_TEST, SPLIT_TRAIN, EVENT_END, EVENT_START
from clseg_core.common.frames import SensorFrame

ROOT = Path(__file__).resolve().parents[1]
SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes-kinect"


def random_frames(n: int, h: int = 48, w: int = 64, seed: int = 0, labels: bool = True, start_ns: int = 10**9):
    rng = np.random.default_rng(seed)
    K = np.array([[0.9 * w, 0, w / 2], [0, 0.9 * w, h / 2], [0, 0, 1.0]])
    for i in range(n):
        T = np.eye(4)
        T[:3, 3] = [0.01 * i, 0.0, 1.5]
        yield SensorFrame(stamp_ns=start_ns + i * 33_333_333, color=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                          depth=rng.integers(0, 5000, (h, w), dtype=np.uint16), K=K, T_map_camera=T,
                          labels=rng.integers(0, 41, (h, w), dtype=np.uint8) if labels else None)


def write_random_bag(path: Path, n: int = 20, **kw) -> Path:
    with FrameBagWriter(path, **{k: v for k, v in kw.items() if k in ("storage", "color_format")}) as w:
        frames = list(random_frames(n, **{k: v for k, v in kw.items() if k not in ("storage", "color_format")}))
        w.task_event(1, "random", EVENT_START, frames[0].stamp_ns)
        for i, f in enumerate(frames):
            w.write_frame(f, task_id=1, split=SPLIT_TRAIN if i < 0.8 * n else SPLIT_TEST)
        w.task_event(1, "random", EVENT_END, frames[-1].stamp_ns + 1)
    return path
