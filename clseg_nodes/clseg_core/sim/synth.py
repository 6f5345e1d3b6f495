"""Procedural indoor rooms rendered on the CPU: colour, depth, exact NYU40 labels and camera poses.

This is how clseg measures segmentation accuracy with exact ground truth and how it creates a
*domain shift*: a network trained on some :data:`~clseg_core.sim.styles.STYLES` is wrong on others,
while the geometry (and therefore a voxel map fused over many views) is the same kind of room in
every style.

Pipeline
    :func:`~clseg_core.sim.room_builder.make_room` builds a room (walls, floor, ceiling and furniture
    of many NYU40 classes from boxes and cylinders, placed against the walls and on the floor without
    overlapping) as one triangle mesh with a class id and a material per triangle.
    :func:`~clseg_core.sim.trajectory.trajectory` plans a smooth handheld-like camera path through
    the free space of the room. :func:`~clseg_core.sim.render.render` casts one ray per pixel with
    ``open3d.t.geometry.RaycastingScene`` and shades the hits (material colour x a texture evaluated
    at the 3D hit point, so it is view-consistent, x Lambertian light), then applies camera effects;
    depth is the z-depth of the hit with Kinect-like noise and holes. :func:`generate_scene` (this
    module) ties these together into :class:`~clseg_core.common.frames.SensorFrame` s.

Modules (all in ``clseg_core.sim``)
    styles        SynthStyle, Finish, Texture, the named STYLES (listed there), LAYOUTS, get_style.
    room          meshes, RoomObject, MaterialTable and Room.
    builder_base  the room builder's state and random draws; furniture and wall_items: the pieces
                  (beds, tables, shelves, ...; doors, windows, pictures, ...) built on it.
    room_builder  the shell, the placement and the assembly of a room: make_room.
    clearance     the camera's clearance grid (shared by room_builder and trajectory).
    render        make_K and render.
    trajectory    trajectory.
    synth_random  the domain-randomised and held-out styles.

Conventions
    Map frame: z up, floor at z = 0, the room spans [0, W] x [0, D] x [0, H] metres.
    Camera optical frame: z forward, x right, y down; ``p_map = T_map_camera @ p_camera``.
    Depth: float32 metres along the optical axis (not ray length), 0 = invalid.

Everything is deterministic for a given (style, seed). No ROS imports.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from clseg_core.common.frames import SensorFrame
from clseg_core.sim.render import make_K, render
from clseg_core.sim.room_builder import make_room
from clseg_core.sim.styles import SynthStyle, _style_key, get_style
from clseg_core.sim.trajectory import trajectory

__all__ = ["generate_scene"]


def generate_scene(style: str | SynthStyle, seed: int, n_frames: int, width: int = 320, height: int = 240,
                   fps: float = 30.0, start_ns: int = 0) -> Iterator[SensorFrame]:
    """Frames of one room (``make_room(style, seed)``) along ``trajectory(room, n_frames, seed, fps)``.

    Each frame carries colour, z-depth (float32 m, 0 = invalid), K (:func:`make_K`), the camera pose
    and the exact NYU40 labels; stamps are ``start_ns + round(i * 1e9 / fps)``. Deterministic for
    (style, seed, n_frames, size, fps).
    """
    st = get_style(style)
    room = make_room(st, seed)
    poses = trajectory(room, n_frames, seed, fps)
    K = make_K(width, height)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, _style_key(st), 0xC0102])
    for i, T in enumerate(poses):
        color, depth, labels = render(room, st, K, T, width, height, rng)
        yield SensorFrame(stamp_ns=int(start_ns) + int(round(i * 1e9 / fps)), color=color, depth=depth,
                          K=K.copy(), T_map_camera=T, labels=labels)
