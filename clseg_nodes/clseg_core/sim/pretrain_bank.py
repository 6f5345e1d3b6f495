"""The pre-training bank: many domain-randomised rooms (clseg_core.sim.synth_random), generated on demand
from a recipe (nothing large is kept in git), with a per-room split, and the held-out report sets.

    <root>/train_<i>   bags of whole training rooms (every frame split 0), one bag per worker
    <root>/val         bag of whole validation rooms (every frame split 1): the rooms on which the
                       recipe's settings were chosen
    <root>/BANK        stamp: recipe version and the bags, one per line

Room k of the bank is style ``random_<k>`` (family ``random``, the shipped checkpoint's; family
``random2``: ``random2_<k>``, the same appearance plus floor plans and gloss) with room seed
``ROOM_SEED0 + k``; its frames are every
``STRIDE``-th pose of a 30 Hz handheld trajectory (ScanNet-like spacing: the thesis subsamples
ScanNet to every 10th frame), at 320x240. The last ``val_rooms`` rooms are validation rooms.

The report sets (:data:`REPORT_SETS`) are for reporting only, never for choosing a setting:
``holdout`` (three hand-made styles of :data:`clseg_core.sim.synth_random.HOLDOUT_STYLES`, in rooms of
seeds the bank never uses), ``layouts`` (the same styles in the L-shaped, two-room and sloped floor
plans) and ``full_shift`` (target_warm, target_dark). All of a report room's frames are test frames.
No ROS imports.
"""
from __future__ import annotations

import multiprocessing as mp
import shutil
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable, Iterator

from clseg_core.common.files import atomic_write
from clseg_core.io.converters import Scene, write_scenes
from clseg_core.common.frames import SensorFrame
from clseg_core.sim.version import GENERATOR_VERSION

BANK_VERSION = 1      # bump when the recipe changes, so that an old generated bank is rebuilt
ROOM_SEED0 = 1000     # bank room k: style random_<k>, room seed ROOM_SEED0 + k
STRIDE = 10           # every 10th pose of a 30 Hz trajectory
FPS = 30.0
SIZE = (320, 240)     # width, height


@dataclass(frozen=True)
class RoomSpec:
    style: str
    seed: int
    frames: int
    stride: int = STRIDE     # every stride-th pose of the 30 Hz trajectory

    @property
    def name(self) -> str:
        return f"{self.style}_{self.seed}"


FAMILIES = ("random", "random2")


def bank_rooms(rooms: int, frames: int, family: str = "random") -> list[RoomSpec]:
    """The recipe's rooms in order (training rooms first, validation rooms last)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown bank family {family!r}; known: {list(FAMILIES)}")
    return [RoomSpec(f"{family}_{k}", ROOM_SEED0 + k, frames) for k in range(rooms)]


#: Evaluation rooms outside the bank (room seeds outside its range). ``tune``: unseen rooms of the
#: randomised family, on which the map's parameters are chosen, and ``tune_night`` (rooms of their own
#: with those styles' finishes at night, :func:`clseg_core.sim.synth_random.night_style`), for the steps
#: that read the colour image; the
#: others are report-only (never used to choose a setting).
REPORT_SETS: dict[str, list[RoomSpec]] = {
    "tune": [RoomSpec(f"random_{100000 + i}", 9001 + i, 60) for i in range(4)],
    "tune_night": [RoomSpec(f"night_{100000 + i}", 9001 + i, 60) for i in range(4)],
    "holdout": [RoomSpec("holdout_office", 7001, 60), RoomSpec("holdout_loft", 7002, 60),
                RoomSpec("holdout_nursery", 7003, 60)],
    "full_shift": [RoomSpec("target_warm", 7011, 60), RoomSpec("target_dark", 7012, 60)],
    "layouts": [RoomSpec("holdout_office@two_rooms", 7021, 60), RoomSpec("holdout_loft@sloped", 7022, 60),
                RoomSpec("holdout_nursery@l_shape", 7023, 60), RoomSpec("holdout_office@sloped", 7024, 60),
                RoomSpec("holdout_loft@l_shape", 7025, 60), RoomSpec("holdout_nursery@two_rooms", 7026, 60)],
}

#: Rooms for the adaptation loop, recorded like the bundled sample's targets (200 consecutive 30 Hz
#: frames, the first 80 % trained on, the last 20 % test frames). ``tune`` (unseen randomised rooms) and
#: ``tune_night`` (randomised rooms at night: a partial shift, like the sample's ``target_night``, where
#: the network starts lower and there is more to gain) are where the trainer's recipe is chosen
#: (`./clseg bench adapt`); ``holdout`` (the
#: report-only styles) and ``full_shift`` (rooms where the network starts badly wrong) are for
#: reporting only.
ADAPT_SETS: dict[str, list[RoomSpec]] = {
    "tune": [RoomSpec(f"random_{100100 + i}", 9101 + i, 200, 1) for i in range(4)],
    "tune_night": [RoomSpec(f"night_{100200 + i}", 9201 + i, 200, 1) for i in range(4)],
    "holdout": [RoomSpec("holdout_office", 7101, 200, 1), RoomSpec("holdout_loft", 7102, 200, 1),
                RoomSpec("holdout_nursery", 7103, 200, 1)],
    "full_shift": [RoomSpec("target_warm", 7111, 200, 1), RoomSpec("target_dark", 7112, 200, 1)],
}
ADAPT_TRAIN_FRACTION = 0.8


def strided_frames(spec: RoomSpec, width: int, height: int, stride: int | None = None) -> Iterator[SensorFrame]:
    """Frames of room ``spec`` at every ``stride``-th pose (default: the spec's) of its 30 Hz
    trajectory (stamps at 30 / stride Hz); deterministic for (spec, size, stride)."""
    import numpy as np

    from clseg_core.sim.render import make_K, render
    from clseg_core.sim.room_builder import make_room
    from clseg_core.sim.styles import _style_key, get_style
    from clseg_core.sim.trajectory import trajectory
    st = get_style(spec.style)
    room = make_room(st, spec.seed)
    stride = spec.stride if stride is None else stride
    poses = trajectory(room, spec.frames * stride, spec.seed, FPS)[::stride]
    K = make_K(width, height)
    rng = np.random.default_rng([int(spec.seed) & 0xFFFFFFFF, _style_key(st), 0xBA4C])
    for i, T in enumerate(poses):
        color, depth, labels = render(room, st, K, T, width, height, rng, nthreads=1)
        yield SensorFrame(stamp_ns=int(round(i * stride * 1e9 / FPS)), color=color, depth=depth, K=K.copy(),
                          T_map_camera=T, labels=labels)


def _scenes(specs: list[RoomSpec], width: int, height: int, first_task: int | None) -> list[Scene]:
    return [Scene(name=s.name, task_id=0 if first_task is None else first_task + i, count=s.frames,
                  frames=partial(strided_frames, s, width, height)) for i, s in enumerate(specs)]


def write_rooms(out: Path, specs: list[RoomSpec], train: bool | float, log: Callable[[str], None] = print,
                first_task: int | None = None) -> Path:
    """One bag of whole rooms: every frame a training frame (train True) or a test frame (False), or
    the first ``train`` share of each room's frames (a float). Every room is task 0 (pre-training), or
    with ``first_task`` room i is task first_task + i (per-room reports)."""
    fraction = float(train) if not isinstance(train, bool) else (1.0 if train else 0.0)
    return write_scenes(Path(out), _scenes(specs, *SIZE, first_task), train_fraction=fraction, log=log)


def _job(args: tuple[str, list[RoomSpec], bool]) -> str:
    out, specs, train = args
    write_rooms(Path(out), specs, train, log=lambda m: print(f"[bank] {Path(out).name}: {m}", flush=True))
    return out


def _stamp_text(rooms: int, frames: int, val_rooms: int, bags: list[str], family: str = "random") -> str:
    fam = "" if family == "random" else f" family {family}"    # banks made before families stay valid
    return "\n".join([f"version {BANK_VERSION} rooms {rooms} frames {frames} val_rooms {val_rooms}{fam} "
                      f"generator {GENERATOR_VERSION}", *bags]) + "\n"


def bank_bags(root: Path) -> list[Path]:
    """The bags of a generated bank (from its stamp), or an error saying how to make it."""
    stamp = Path(root) / "BANK"
    if not stamp.is_file():
        raise FileNotFoundError(f"{root} holds no pre-training bank (no BANK stamp); make one with "
                                f"`./clseg synth --pretrain-bank {root}`")
    return [Path(root) / name for name in stamp.read_text().split("\n")[1:] if name]


def ensure_bank(root: Path, rooms: int = 60, frames: int = 60, val_rooms: int = 6, workers: int = 2,
                log: Callable[[str], None] = print, family: str = "random") -> list[Path]:
    """Generate the bank under ``root`` (once per recipe: a stamp records it) and return its bags.
    ``workers`` processes render in parallel, each into its own training bag; ``family`` picks the
    styles (:data:`FAMILIES`)."""
    if not 1 <= val_rooms < rooms:
        raise ValueError(f"val_rooms must be in 1..rooms-1 (got {val_rooms} of {rooms})")
    root = Path(root)
    specs = bank_rooms(rooms, frames, family)
    train_specs, val_specs = specs[:rooms - val_rooms], specs[rooms - val_rooms:]
    workers = max(1, min(int(workers), len(train_specs)))
    names = [f"train_{i}" for i in range(workers)] + ["val"]
    stamp = root / "BANK"
    want = _stamp_text(rooms, frames, val_rooms, names, family)
    if stamp.is_file() and stamp.read_text() == want and all((root / n).is_dir() for n in names):
        return [root / n for n in names]
    root.mkdir(parents=True, exist_ok=True)
    stamp.unlink(missing_ok=True)
    for n in names:
        shutil.rmtree(root / n, ignore_errors=True)
    jobs = [(str(root / f"train_{i}"), train_specs[i::workers], True) for i in range(workers)]
    jobs.append((str(root / "val"), val_specs, False))
    log(f"generating the pre-training bank in {root}: {len(train_specs)} training and {len(val_specs)} "
        f"validation rooms ({family}_<k>) x {frames} frames, {workers} worker(s)")
    if workers == 1:
        for j in jobs:
            _job(j)
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            pool.map(_job, jobs, chunksize=1)
    stamp.write_text(want)
    return [root / n for n in names]


def ensure_report_sets(root: Path, log: Callable[[str], None] = print) -> dict[str, Path]:
    """The report-only bags (:data:`REPORT_SETS`) under ``root``, generated once."""
    return _ensure_sets(root, REPORT_SETS, False, log)


def ensure_adapt_sets(root: Path, log: Callable[[str], None] = print) -> dict[str, Path]:
    """The adaptation rooms (:data:`ADAPT_SETS`) under ``root``, generated once."""
    return _ensure_sets(root, ADAPT_SETS, ADAPT_TRAIN_FRACTION, log)


def _ensure_sets(root: Path, sets: dict[str, list[RoomSpec]], train: bool | float,
                 log: Callable[[str], None]) -> dict[str, Path]:
    """Each set's bag under ``root``, generated when missing, or when ``root``'s GENERATOR stamp does not
    list it as made by this generator (an older generator's bags render other frames)."""
    root = Path(root)
    stamp = root / "GENERATOR"
    made = set(stamp.read_text().split("\n")) if stamp.is_file() else set()
    out = {}
    for name, specs in sets.items():
        path, line = root / name, f"{name} generator {GENERATOR_VERSION}"
        if path.is_dir() and line not in made:
            log(f"{path} was made by an older room generator (not '{line}' in {stamp}): generating it again")
            shutil.rmtree(path)
        if not path.is_dir():
            log(f"generating {name}: {', '.join(s.name for s in specs)}")
            write_rooms(path, specs, train=train, log=log, first_task=1)
            made.add(line)
            atomic_write(stamp, "\n".join(sorted(x for x in made if x)) + "\n")
        out[name] = path
    return out
