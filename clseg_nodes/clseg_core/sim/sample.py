"""The bundled sample: synthetic recordings with exact NYU40 ground truth, generated reproducibly
(nothing large is kept in git). A source domain for pre-training and target scenes with a domain
shift (other palettes, textures, lighting, furniture styles) for adaptation.

    bags/sample/source   task 0 (pre-training): styles source_a and source_b, 4 rooms
    bags/sample/target   tasks 1 and 2: target_refurnished and target_night, one new room each
                         (partial shifts, styles the pre-training bank never holds)

The target rooms are chosen so that the demo has something to adapt to: the shipped network's accuracy
varies more from room to room (58-89 % over rooms 20-31 of each target style, every 4th frame) than
from style to style (77.9 % / 71.8 % over those twelve rooms), and the sample takes seed 21 of both
styles, the first seed from 20 on where it is below 70 % on each (67.4 % and 62.7 %). Recipe version 3
used rooms 19 and 15, where it is 78.8 % and 79.1 %: little left to adapt.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable

from clseg_core.io.converters import Scene, write_scenes
from clseg_core.sim.version import GENERATOR_VERSION

SAMPLE_VERSION = 4  # bump when the recipe changes, so that an old generated sample is rebuilt
FPS = 30.0


@dataclass(frozen=True)
class SceneSpec:
    style: str
    seed: int
    frames: int
    task_id: int

    @property
    def name(self) -> str:
        return f"{self.style}_{self.seed}"


SOURCE = [SceneSpec("source_a", 1, 150, 0), SceneSpec("source_a", 2, 150, 0),
          SceneSpec("source_b", 3, 150, 0), SceneSpec("source_b", 4, 150, 0)]
TARGET = [SceneSpec("target_refurnished", 21, 200, 1), SceneSpec("target_night", 21, 200, 2)]
SIZE = (320, 240)


def synth_scenes(specs: list[SceneSpec], width: int, height: int) -> list[Scene]:
    from clseg_core.sim.synth import generate_scene
    return [Scene(name=s.name, task_id=s.task_id, count=s.frames,
                  frames=partial(generate_scene, s.style, s.seed, s.frames, width, height, fps=FPS))
            for s in specs]


def ensure_sample(root: Path, log: Callable[[str], None] = print) -> dict[str, Path]:
    """Generate the sample under root (once; a stamp file records the recipe version)."""
    root = Path(root)
    stamp = root / "VERSION"
    want = f"{SAMPLE_VERSION} generator {GENERATOR_VERSION}"
    bags = {"source": root / "source", "target": root / "target"}
    if stamp.is_file() and stamp.read_text().strip() == want and all(p.is_dir() for p in bags.values()):
        return bags
    root.mkdir(parents=True, exist_ok=True)
    for name, specs in (("source", SOURCE), ("target", TARGET)):
        shutil.rmtree(bags[name], ignore_errors=True)
        log(f"generating the bundled sample: {name} ({sum(s.frames for s in specs)} frames, "
            f"{', '.join(s.name for s in specs)})")
        write_scenes(bags[name], synth_scenes(specs, *SIZE), log=log)
    stamp.write_text(want + "\n")
    return bags
