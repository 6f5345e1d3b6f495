"""SemanticMap: GT labels through map + ray cast (thesis 4.4.2 pipeline check), persistence,
block replication, frame rejection, hash-map growth, many-block ray casts and the two measurement
models. Scenes come from clseg_core.sim.synth (exact labels) or, when it is not importable, from a box
room rendered here with Open3D's RaycastingScene."""
from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clseg_core.common.frames import SensorFrame
from clseg_core.mapping import classes as classes_module
from clseg_core.mapping.admission import FrameRejected
from clseg_core.mapping.classes import ClassTable
from clseg_core.mapping.semantic_map import SemanticMap

W, H = 320, 240


# --- scenes ---------------------------------------------------------------------------------

def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera optical frame (z forward, y down) at eye looking at target, map z up."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = eye
    return T


def box_room_frames(n: int, width: int = W, height: int = H) -> list[SensorFrame]:
    """A 4 x 4 x 2.5 m room (wall 1, floor 2, ceiling 22) with three labelled boxes, seen from a
    camera circling its centre; exact z-depth and labels from Open3D's RaycastingScene."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    tri_labels: list[np.ndarray] = []

    def add_box(lo, hi, label, inward=False):
        m = o3d.t.geometry.TriangleMesh.from_legacy(o3d.geometry.TriangleMesh.create_box(*(np.subtract(hi, lo))))
        m = m.translate(np.asarray(lo, float))
        scene.add_triangles(m)
        labels = np.full(len(m.triangle.indices), label, np.uint8)
        if inward:  # room shell: floor / ceiling / walls from the face normals
            nz = m.compute_triangle_normals().triangle.normals.numpy()[:, 2]
            labels[nz < -0.5], labels[nz > 0.5] = 2, 22
        tri_labels.append(labels)

    add_box([0, 0, 0], [4, 4, 2.5], 1, inward=True)
    add_box([0.3, 0.3, 0], [1.1, 1.3, 0.8], 3)         # cabinet
    add_box([2.6, 0.4, 0], [3.6, 1.0, 0.75], 7)        # table
    add_box([1.5, 2.9, 0], [2.3, 3.7, 1.0], 5)         # chair-ish block
    lut = np.concatenate(tri_labels)
    offsets = np.cumsum([0] + [len(t) for t in tri_labels])
    f = 0.9 * width
    K = np.array([[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1.0]])
    frames = []
    for i in range(n):
        a = 2 * np.pi * i / max(n, 1) * 0.5
        eye = np.array([2 + 1.2 * np.cos(a), 2 + 1.2 * np.sin(a), 1.4])
        T = _look_at(eye, np.array([2 - 1.5 * np.cos(a), 2 - 1.5 * np.sin(a), 0.6]))
        v, u = np.mgrid[0:height, 0:width]
        d_cam = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u, float)], -1)
        d_map = d_cam @ T[:3, :3].T
        rays = np.concatenate([np.broadcast_to(eye, d_map.shape), d_map], -1).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t = hit["t_hit"].numpy()
        depth = np.where(np.isfinite(t), t, 0).astype(np.float32)     # t is z-depth: d_cam has z = 1
        gid, prim = hit["geometry_ids"].numpy(), hit["primitive_ids"].numpy()
        ok = np.isfinite(t)
        labels = np.zeros((height, width), np.uint8)
        labels[ok] = lut[offsets[gid[ok]] + prim[ok]]
        frames.append(SensorFrame(stamp_ns=i, color=np.zeros((height, width, 3), np.uint8), depth=depth,
                                  K=K, T_map_camera=T, labels=labels))
    return frames


def scene_frames(n: int, width: int = W, height: int = H) -> list[SensorFrame]:
    try:
        from clseg_core.sim.synth import generate_scene
    except ImportError:
        return box_room_frames(n, width, height)
    return list(generate_scene("source_a", 0, n, width, height))


@pytest.fixture(scope="module")
def frames() -> list[SensorFrame]:
    return scene_frames(30)


def accuracy(m: SemanticMap, frames: list[SensorFrame]) -> tuple[float, float]:
    """(label accuracy over ray-cast hits with a GT label, fraction of GT pixels hit)."""
    correct = total = gt_px = 0
    for f in frames:
        assert f.labels is not None
        r = m.raycast(f.K, f.T_map_camera, f.width, f.height)
        ok = r.hit_mask & (f.labels > 0)
        correct += int((r.labels[ok] == f.labels[ok]).sum())
        total += int(ok.sum())
        gt_px += int((f.labels > 0).sum())
    return correct / max(total, 1), total / max(gt_px, 1)


def same_raycast(a: SemanticMap, b: SemanticMap, frames: list[SensorFrame]) -> None:
    for f in frames:
        ra = a.raycast(f.K, f.T_map_camera, f.width, f.height)
        rb = b.raycast(f.K, f.T_map_camera, f.width, f.height)
        np.testing.assert_array_equal(ra.labels, rb.labels)
        np.testing.assert_array_equal(ra.top_k_ids, rb.top_k_ids)
        np.testing.assert_allclose(ra.top_k_probs, rb.top_k_probs, atol=1e-5)
        np.testing.assert_array_equal(ra.depth, rb.depth)


# --- (a) ground truth through the map ---------------------------------------------------------

@pytest.mark.parametrize("voxel", [0.05, 0.03])
def test_gt_labels_survive_map_and_raycast(frames, voxel):
    m = SemanticMap(voxel_size=voxel)
    for f in frames:
        m.integrate(f, labels=f.labels)
    acc, hit = accuracy(m, frames)
    print(f"GT pipeline check at {voxel * 100:.0f} cm: accuracy {acc:.3f} over hits, {hit:.3f} of GT pixels hit, "
          f"{m.block_count} blocks, {m.labeled_voxel_count} labelled voxels")
    assert m.version == len(frames)
    assert acc >= 0.85, f"accuracy {acc:.3f} at {voxel} m"   # thesis: 94 % at 5 cm
    assert hit >= 0.85


def _measured_points(f: SensorFrame) -> np.ndarray:
    d = f.depth_m()
    v, u = np.mgrid[0:f.height, 0:f.width]
    cam = np.stack([(u - f.K[0, 2]) / f.K[0, 0] * d, (v - f.K[1, 2]) / f.K[1, 1] * d, d, np.ones_like(d)], -1)
    return (cam.reshape(-1, 4) @ f.T_map_camera.T)[:, :3]


def test_labels_are_read_at_the_measured_points_where_they_have_a_label(frames):
    m = SemanticMap(voxel_size=0.05)
    for f in frames:
        m.integrate(f, labels=f.labels)
    correct = {"raycast": 0, "measured": 0}
    changed = total = 0
    for f in frames[::5]:
        cast = m.raycast(f.K, f.T_map_camera, f.width, f.height)
        depth = f.depth_m()
        depth[:, :40] = np.nan                                # no measurement here: the ray cast stays
        at = m.raycast(f.K, f.T_map_camera, f.width, f.height, measured_depth=depth)
        lab, _ = m.class_probabilities_at(_measured_points(f))
        lab = lab.reshape(f.height, f.width)
        measured = (depth > 0) & (lab > 0)
        np.testing.assert_array_equal(at.labels[measured], lab[measured])
        np.testing.assert_array_equal(at.labels[:, :40], cast.labels[:, :40])
        np.testing.assert_array_equal(at.depth, cast.depth)  # the depth stays the ray cast's
        only = m.raycast(f.K, f.T_map_camera, f.width, f.height, measured_depth=depth, cast=False)
        np.testing.assert_array_equal(only.labels[measured], lab[measured])   # without the ray cast
        assert not only.labels[~measured].any() and not only.depth.any() and not only.hit_mask.any()
        gt = f.labels > 0
        correct["raycast"] += int((cast.labels == f.labels)[gt].sum())
        correct["measured"] += int((at.labels == f.labels)[gt].sum())
        changed += int((at.labels != cast.labels).sum())
        total += int(gt.sum())
    print(f"GT through the map, 5 cm: {correct['raycast'] / total:.4f} read at the ray hits, "
          f"{correct['measured'] / total:.4f} at the measured points ({changed} pixels differ)")
    assert changed > 0
    assert correct["measured"] >= correct["raycast"]
    with pytest.raises(ValueError, match="needs the view's measured depth"):
        m.raycast(frames[0].K, frames[0].T_map_camera, W, H, cast=False)
    with pytest.raises(ValueError, match="measured depth is 10x10"):
        m.raycast(frames[0].K, frames[0].T_map_camera, W, H, measured_depth=np.ones((10, 10), np.float32))
    small = m.raycast(frames[0].K, frames[0].T_map_camera, W, H, stride=2, measured_depth=frames[0].depth_m())
    assert small.labels.shape == (H, W)


# --- (b) save / load, (c) replica -------------------------------------------------------------

def test_an_empty_map_saves_and_loads(tmp_path):
    # The mapper's autosave timer can fire before the first frame (it crashed the mapper in a loop).
    m2 = SemanticMap.load(SemanticMap().save(tmp_path / "empty.npz"))
    assert (m2.block_count, m2.labeled_voxel_count, m2.version) == (0, 0, 0)


def test_save_load_raycasts_identically(frames, tmp_path):
    m = SemanticMap(integrate_color=True)
    for f in frames[:12]:
        m.integrate(f, labels=f.labels)
    path = m.save(tmp_path / "map.npz")
    m2 = SemanticMap.load(path)
    assert m2.params == m.params and m2.version == m.version
    assert (m2.block_count, m2.labeled_voxel_count) == (m.block_count, m.labeled_voxel_count)
    same_raycast(m, m2, frames[:12:3])

    import open3d as o3d
    from clseg_core.common.nyu40 import PALETTE
    n_vertices, n_triangles = m2.export_mesh(tmp_path / "map.ply")
    mesh = o3d.t.io.read_triangle_mesh(str(tmp_path / "map.ply"))
    colors = np.unique(np.round(mesh.vertex.colors.numpy() * 255).astype(np.uint8), axis=0)
    assert n_vertices > 1000 and n_triangles > 1000 and len(mesh.vertex.positions) == n_vertices
    assert {tuple(c) for c in colors} <= {tuple(c) for c in PALETTE} and len(colors) > 3

    m2.reset()
    assert (m2.version, m2.block_count, m2.labeled_voxel_count) == (0, 0, 0)
    assert not m2.raycast(frames[0].K, frames[0].T_map_camera, W, H).hit_mask.any()


# --- the labelled mesh (the PLY of save_map, the mapper's semantic_map/mesh) -----------------------

def _visible_label_accuracy(mesh, frames: list[SensorFrame], voxel: float) -> float:
    """Share of mesh vertices, over the frames, whose label is the ground truth of the pixel they
    project to, among those that lie on that pixel's measured surface (within two voxels)."""
    correct = total = 0
    for f in frames:
        assert f.depth is not None and f.labels is not None
        T_cam_map = np.linalg.inv(f.T_map_camera)
        p = mesh.vertices.astype(np.float64) @ T_cam_map[:3, :3].T + T_cam_map[:3, 3]
        z = p[:, 2]
        front = z > 0.1
        uv = (p[front] @ np.asarray(f.K).T)
        u, v = np.rint(uv[:, 0] / uv[:, 2]).astype(int), np.rint(uv[:, 1] / uv[:, 2]).astype(int)
        inside = (u >= 0) & (u < f.width) & (v >= 0) & (v < f.height)
        idx = np.flatnonzero(front)[inside]
        u, v = u[inside], v[inside]
        seen = (np.abs(f.depth[v, u] - z[idx]) < 2 * voxel) & (f.labels[v, u] > 0) & (mesh.labels[idx] > 0)
        correct += int((mesh.labels[idx][seen] == f.labels[v, u][seen]).sum())
        total += int(seen.sum())
    assert total > 1000, total
    return correct / total


def _area(mesh) -> float:
    t = mesh.vertices[mesh.triangles].astype(np.float64)
    return 0.5 * float(np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


@pytest.fixture(scope="module")
def mesh_map(frames) -> SemanticMap:
    m = SemanticMap()
    for f in frames[:12]:
        m.integrate(f, labels=f.labels)
    return m


def test_the_labelled_mesh_is_the_map_surface_labelled_with_the_ground_truth(mesh_map, frames, tmp_path):
    from clseg_core.common.nyu40 import PALETTE
    mesh = mesh_map.labelled_mesh()
    assert mesh.vertices.dtype == np.float32 and mesh.vertices.shape[1] == 3 and len(mesh.vertices) > 1000
    assert mesh.triangles.dtype == np.int32 and mesh.triangles.shape == (mesh.source_triangles, 3)
    assert mesh.labels.dtype == np.uint8 and mesh.labels.shape == (len(mesh.vertices),) and not mesh.decimated
    assert mesh.triangles.min() == 0 and mesh.triangles.max() == len(mesh.vertices) - 1
    np.testing.assert_array_equal(mesh.colors, PALETTE[mesh.labels])
    np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-3)
    # unlabelled: surface the TSDF extends beyond the labelled band; how much depends on the 12 views
    # (generator 2's path of this room: 89.5 % labelled of 2,350 vertices; seeds 1-5 of the style: 92-99 %)
    assert (mesh.labels > 0).mean() > 0.85
    acc = _visible_label_accuracy(mesh, frames[:12:3], mesh_map.voxel_size)
    print(f"labelled mesh: {len(mesh)} triangles, {len(mesh.vertices)} vertices, label accuracy {acc:.3f}")
    assert acc > 0.85
    # export_mesh writes this mesh (Open3D's parallel marching cubes orders vertices differently each call).
    import open3d as o3d
    assert mesh_map.export_mesh(tmp_path / "map.ply") == (len(mesh.vertices), len(mesh))
    ply = o3d.t.io.read_triangle_mesh(str(tmp_path / "map.ply"))

    def corners(v: np.ndarray, t: np.ndarray, c: np.ndarray) -> np.ndarray:
        rows = np.concatenate([v[t].reshape(-1, 9), c[t].reshape(-1, 9).astype(np.float32)], 1)
        return rows[np.lexsort(rows.T[::-1])]
    ply_colours = np.round(ply.vertex.colors.numpy() * 255).astype(np.uint8)
    np.testing.assert_allclose(corners(ply.vertex.positions.numpy(), ply.triangle.indices.numpy(), ply_colours),
                               corners(mesh.vertices, mesh.triangles, mesh.colors), atol=1e-6)


def test_the_labelled_mesh_is_decimated_to_its_triangle_budget(mesh_map, frames):
    full = mesh_map.labelled_mesh()
    assert mesh_map.labelled_mesh(len(full)).triangles.shape == full.triangles.shape      # within budget: as is
    budget = len(full) // 4
    small = mesh_map.labelled_mesh(budget)
    print(f"decimated {len(full)} -> {len(small)} triangles (budget {budget}), area {_area(full):.1f} -> "
          f"{_area(small):.1f} m^2")
    assert budget // 3 < len(small) <= budget and small.decimated and small.source_triangles == len(full)
    assert small.triangles.max() == len(small.vertices) - 1          # no unused vertex left
    t = small.triangles
    assert ((t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])).all()
    assert len(np.unique(np.sort(t, axis=1), axis=0)) == len(t)
    assert abs(_area(small) - _area(full)) < 0.2 * _area(full)        # the same surface, coarser
    assert set(np.unique(small.labels)) <= set(np.unique(full.labels))
    assert _visible_label_accuracy(small, frames[:12:3], 2 * mesh_map.voxel_size) > 0.8
    assert 0 < len(mesh_map.labelled_mesh(50)) <= 50                  # a tiny budget still holds


def test_a_map_without_a_surface_has_an_empty_mesh(mesh_map):
    import dataclasses
    assert len(SemanticMap().labelled_mesh()) == 0
    unobserved = SemanticMap()
    export = mesh_map.export_blocks()
    unobserved.apply_blocks(dataclasses.replace(export, weight=np.zeros_like(export.weight)))
    assert unobserved.block_count == mesh_map.block_count and len(unobserved.labelled_mesh()) == 0
    with pytest.raises(ValueError, match="observed often enough"):
        unobserved.export_mesh("never.ply")


def test_replica_fed_by_block_updates(frames):
    src, replica = SemanticMap(), SemanticMap()
    seen = 0
    for chunk in (frames[0:5], frames[5:6], frames[6:14]):
        for f in chunk:
            src.integrate(f, labels=f.labels)
        keys = src.blocks_touched_since(seen)
        assert 0 < len(keys) <= src.block_count
        update = src.export_blocks(keys)
        # the export's class rows are normalised log-probabilities (MapBlockUpdate.class_log_probs), in
        # float32 as close as a float64 log-sum-exp gets
        lp = update.label_logp
        assert lp.dtype == np.float32 and len(lp) > 0
        np.testing.assert_allclose(np.exp(lp.astype(np.float64)).sum(1), 1.0, rtol=0, atol=1e-5)
        stored = src.export_blocks(keys, as_stored=True).label_logp.astype(np.float64)
        m = stored.max(1, keepdims=True)
        exact = stored - (m + np.log(np.exp(stored - m).sum(1, keepdims=True)))
        finite = np.isfinite(exact)
        assert np.array_equal(finite, np.isfinite(lp))
        np.testing.assert_allclose(lp[finite], exact[finite], rtol=1e-6, atol=1e-5)   # a few float32 steps
        buf = io.BytesIO()                       # plain arrays: what would cross a process boundary
        np.savez(buf, **update)
        buf.seek(0)
        with np.load(buf) as z:
            replica.apply_blocks({k: z[k] for k in z.files})
        seen = src.version
    assert replica.version == src.version == 14
    assert len(src.blocks_touched_since(src.version)) == 0
    same_raycast(src, replica, frames[0:14:4])


class _EagerClassTable(ClassTable):
    """The reference: the top-k cache recomputed at every change (the table before the lazy cache)."""

    rebased = 0

    def mark_changed(self, rows: np.ndarray) -> None:
        if rows.size:
            self._seen[rows] = True
            touched = np.flatnonzero(self._seen[:self.n_rows])
            self._seen[touched] = False
            self.rebased += int((self.logp[touched].max(1) > classes_module.REBASE_ABOVE).sum())
            self.refresh_rows(touched)


def _cache(m: SemanticMap) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = m.classes.n_rows
    return m.classes.logp[:n].copy(), m.classes.top_ids[:, :n].copy(), m.classes.top_probs[:, :n].copy()


def _stored_table(m: SemanticMap) -> np.ndarray:
    """The class table as stored, in voxel order (row order follows Open3D's hash map, which differs
    from map to map)."""
    e = m.export_blocks(as_stored=True)
    lv = np.asarray(e.label_voxels, np.int64)
    keys = np.asarray(e.block_keys, np.int64).reshape(-1, 3)[lv // m.grid.R3]
    order = np.lexsort((lv % m.grid.R3, keys[:, 2], keys[:, 1], keys[:, 0]))
    return np.asarray(e.label_logp)[order]


def test_the_lazy_top_k_cache_reads_as_an_eager_refresh_bit_for_bit(frames, monkeypatch):
    """The cache of changed rows is recomputed when read; table and cache read the same as when every
    change was refreshed at once, also for rows re-based on the way (made frequent here)."""
    monkeypatch.setattr(classes_module, "REBASE_ABOVE", 20.0)
    lazy, eager = SemanticMap(), SemanticMap()
    eager.classes = reference = _EagerClassTable(eager.classes.capacity)
    for i, f in enumerate(frames[:14]):
        for m in (lazy, eager):
            m.integrate(f, labels=f.labels)
        if i in (0, 5, 13):          # reads now and then, many changes between them
            np.testing.assert_array_equal(_stored_table(lazy), _stored_table(eager))
            for g in frames[0:14:3]:
                ra = lazy.raycast(g.K, g.T_map_camera, g.width, g.height)
                rb = eager.raycast(g.K, g.T_map_camera, g.width, g.height)
                np.testing.assert_array_equal(ra.top_k_ids, rb.top_k_ids)
                np.testing.assert_array_equal(ra.top_k_probs, rb.top_k_probs)
    assert reference.rebased > 0


def test_a_replica_recomputes_only_changed_rows_and_reads_the_same(frames, monkeypatch):
    """apply_blocks skips the rows an update carries unchanged; its cache is what a refresh of every
    row of the replica's table gives."""
    src, replica = SemanticMap(), SemanticMap()
    refreshed: list[int] = []
    original = ClassTable.refresh_rows

    def counting(self: ClassTable, rows: np.ndarray) -> None:
        if self is replica.classes:
            refreshed.append(int(rows.size))
        original(self, rows)
    monkeypatch.setattr(ClassTable, "refresh_rows", counting)
    carried = 0
    for f in frames[:10]:
        seen = src.version
        src.integrate(f, labels=f.labels)
        update = src.export_blocks(src.blocks_touched_since(seen))
        carried += len(update.label_logp)
        replica.apply_blocks(update)
        n = replica.classes.n_rows
        logp, ids, probs = _cache(replica)
        ref = ClassTable(n)
        ref.logp[:n], ref.n_rows = logp, n
        original(ref, np.arange(n))
        np.testing.assert_array_equal(ids, ref.top_ids[:, :n])
        np.testing.assert_array_equal(probs, ref.top_probs[:, :n])
    assert 0 < sum(refreshed) < carried          # fewer rows than the updates carried
    same_raycast(src, replica, frames[0:10:3])


# --- (d) bad frames ---------------------------------------------------------------------------

def test_bad_frames_are_rejected_and_leave_the_map_unchanged(frames):
    m = SemanticMap()
    for f in frames[:4]:
        m.integrate(f, labels=f.labels)
    good = frames[4]
    before = m.raycast(good.K, good.T_map_camera, W, H)
    state = (m.version, m.block_count, m.labeled_voxel_count)

    def variant(**kw) -> SensorFrame:
        d = dict(stamp_ns=good.stamp_ns, color=good.color, depth=good.depth, K=good.K,
                 T_map_camera=good.T_map_camera, labels=good.labels)
        d.update(kw)
        return SensorFrame(**d)

    sheared = good.T_map_camera.copy()
    sheared[:3, :3] *= 1.1
    jumped = good.T_map_camera.copy()
    jumped[:3, 3] += [2.0, 0, 0]
    turned = good.T_map_camera.copy()
    c, s = np.cos(np.radians(45)), np.sin(np.radians(45))
    turned[:3, :3] = turned[:3, :3] @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    cases = {
        "depth": [variant(depth=np.full((H, W), np.nan, np.float32)),
                  variant(depth=np.full((H, W), np.inf, np.float32)),
                  variant(depth=np.zeros((H, W), np.uint16))],
        "size": [variant(color=good.color[:-2]), variant(depth=good.depth[:, :-4])],
        "pose": [variant(T_map_camera=sheared)],
        "pose_jump": [variant(T_map_camera=jumped), variant(T_map_camera=turned)],
    }
    for kind, bad_frames in cases.items():
        for bad in bad_frames:
            with pytest.raises(FrameRejected) as exc:
                m.integrate(bad, labels=bad.labels)
            assert exc.value.kind == kind, exc.value.reason
    with pytest.raises(FrameRejected):
        m.integrate(good, labels=good.labels[:-1])           # label size mismatch
    assert (m.version, m.block_count, m.labeled_voxel_count) == state
    after = m.raycast(good.K, good.T_map_camera, W, H)
    np.testing.assert_array_equal(before.labels, after.labels)
    np.testing.assert_array_equal(before.depth, after.depth)

    holes = good.depth.astype(np.float32).copy()
    holes[::3] = np.nan                                    # partial NaN: invalid pixels, not a rejection
    m.integrate(variant(depth=holes), labels=good.labels)
    assert m.version == state[0] + 1


# --- (e) growth / rehash ----------------------------------------------------------------------

def test_hash_map_growth_keeps_class_probabilities(frames):
    small = SemanticMap(block_count=16)
    big = SemanticMap(block_count=20000)
    cap0 = small.stats().block_capacity
    for f in frames:
        small.integrate(f, labels=f.labels)
        big.integrate(f, labels=f.labels)
    assert small.stats().block_capacity > cap0 and small.block_count > cap0, "capacity never exceeded"
    assert big.stats().block_capacity == 20000
    same_raycast(small, big, frames[::5])


# --- (f) many visible blocks: no hang / crash (BRIEF trap 2) ----------------------------------

def many_blocks_child() -> None:
    """Run in a subprocess: fine voxels, small blocks -> thousands of blocks in view."""
    m = SemanticMap(voxel_size=0.02, block_resolution=4, block_count=1024)
    fr = scene_frames(16)
    for f in fr:
        m.integrate(f, labels=f.labels)
    for f in fr:
        for w, h in ((W, H), (640, 480)):
            K = f.K.copy()
            K[:2] *= w / W
            r = m.raycast(K, f.T_map_camera, w, h)
            assert r.hit_mask.mean() > 0.5
    print("BLOCKS", m.block_count)


def run_child(name: str) -> tuple[str, str]:
    """Run this module's function `name` in a subprocess (an Open3D hang fails the test after 150 s
    instead of stopping the suite): (its stdout, stdout + stderr); asserts it exited with 0."""
    here = Path(__file__).resolve().parent
    code = f"import test_semantic_map as t; t.{name}()"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(here), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", code], cwd=here, env=env, capture_output=True, text=True,
                          timeout=150)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    return proc.stdout, out


def test_raycast_with_thousands_of_blocks_does_not_hang():
    stdout, out = run_child("many_blocks_child")
    assert "Could not generate full range map" not in out, out[-3000:]   # the fragment overflow
    blocks = int(stdout.split("BLOCKS")[-1])
    assert blocks >= 2000, blocks


def odd_size_child() -> None:
    """Run in a subprocess: ray casts at 80x60, which the range map's factor 8 does not divide
    (Open3D 0.20's cast hung in about one such run of two before the cast was padded)."""
    w, h = 80, 60
    fr = box_room_frames(24, w, h)
    m = SemanticMap()
    for f in fr:
        m.integrate(f, labels=f.labels)
    near = []
    for f in fr:
        r = m.raycast(f.K, f.T_map_camera, w, h)
        assert r.depth.shape == (h, w)
        d, z = f.depth_m(), r.depth
        ok = (d > 0) & (z > 0)
        near.append(np.abs(z - d)[ok][-w * 4:] < 0.1)   # the last rows, where the padding is
    print("NEAR", float(np.concatenate(near).mean()))


def test_ray_casts_at_a_size_the_range_map_factor_does_not_divide_finish_and_hit_the_surface():
    stdout, out = run_child("odd_size_child")
    assert float(stdout.split("NEAR")[-1]) > 0.9, out[-3000:]


# --- (g) measurement models -------------------------------------------------------------------

def top1(labels: np.ndarray, p: float) -> tuple[np.ndarray, np.ndarray]:
    return labels[None], np.full((1,) + labels.shape, p, np.float32)


def test_measurement_models_agree_when_confident(frames):
    kim = SemanticMap(measurement_model="kimera")
    conf = SemanticMap(measurement_model="confidence")
    for f in frames[:15]:
        kim.integrate(f, labels=f.labels)
        ids, probs = top1(f.labels, 0.95)
        conf.integrate(f, top_k_ids=ids, top_k_probs=probs)
    agree = total = 0
    for f in frames[:15:3]:
        a = kim.raycast(f.K, f.T_map_camera, W, H)
        b = conf.raycast(f.K, f.T_map_camera, W, H)
        agree += int((a.labels == b.labels).sum())
        total += a.labels.size
    assert agree / total > 0.99


def test_low_confidence_wrong_labels_corrupt_the_confidence_model_less(frames):
    """One pass of correct labels at confidence 0.9, then two passes of wrong ones at 0.2: kimera
    counts votes (1 : 2, flips), the confidence model weighs them (log 351 vs 2 x log 9.75, holds)."""
    clip = frames[:8]
    passes = [(clip, False), (clip[::-1], True), (clip, True)]    # back and forth: no pose jumps
    results = {}
    for model in ("kimera", "confidence"):
        m = SemanticMap(measurement_model=model)
        for seq, wrong in passes:
            for f in seq:
                lab = np.where(f.labels > 0, f.labels % 40 + 1, 0).astype(np.uint8) if wrong else f.labels
                if model == "kimera":
                    m.integrate(f, labels=lab)
                else:
                    ids, probs = top1(lab, 0.2 if wrong else 0.9)
                    m.integrate(f, top_k_ids=ids, top_k_probs=probs)
        results[model] = accuracy(m, clip)[0]
    print(f"accuracy after low-confidence corruption: {results}")
    assert results["kimera"] < 0.3
    assert results["confidence"] > 0.85


def test_th_net_keeps_unconfident_pixels_out_of_the_class_update(frames):
    f = frames[0]
    m = SemanticMap(th_net=0.5)
    ids, probs = top1(f.labels, 0.4)
    st = m.integrate(f, top_k_ids=ids, top_k_probs=probs)
    assert st.label_points == 0 and m.labeled_voxel_count == 0 and m.block_count > 0
    ids, probs = top1(f.labels, 0.6)
    st = m.integrate(f, top_k_ids=ids, top_k_probs=probs)
    assert st.label_points > 0 and m.labeled_voxel_count > 0


@pytest.mark.parametrize("model", ["kimera", "confidence"])
def test_coarse_top_k_grid_fuses_like_its_nearest_upsampling(frames, model):
    """The segmentation node publishes the top-k at its own (coarser) grid; the map samples it
    nearest, exactly as if it had been upsampled to the depth size first. A grid larger than the
    depth image is refused."""
    import cv2
    coarse, full = SemanticMap(measurement_model=model), SemanticMap(measurement_model=model)
    rng = np.random.default_rng(3)
    for f in frames[:8]:
        small = f.labels[::4, ::4]                                  # 60 x 80 over 240 x 320
        ids = np.stack([small, (small % 40) + 1]).astype(np.uint8)
        probs = np.stack([rng.uniform(0.5, 0.9, small.shape), rng.uniform(0.0, 0.1, small.shape)]).astype(np.float32)
        up = lambda a: np.stack([cv2.resize(c, (W, H), interpolation=cv2.INTER_NEAREST) for c in a])  # noqa: E731
        coarse.integrate(f, top_k_ids=ids, top_k_probs=probs)
        full.integrate(f, top_k_ids=up(ids), top_k_probs=up(probs))
    same_raycast(coarse, full, frames[:8:2])
    f = frames[8]
    big = np.ones((2, H + 1, W), np.uint8)
    with pytest.raises(FrameRejected, match="do not fit depth"):
        coarse.integrate(f, top_k_ids=big, top_k_probs=big.astype(np.float32) * 0.5)


def test_a_confirmed_pose_jump_is_accepted_as_a_relocalisation(frames):
    """A localiser that re-localises moves the whole trajectory: after relocalise_after consecutive
    frames that jumped the same way the map follows; a lone outlier in between is never fused, and
    relocalise_after=0 rejects jumps for good."""
    shift = np.eye(4)
    shift[:3, 3] = [1.0, 0.0, 0.0]

    def moved(f: SensorFrame) -> SensorFrame:
        return SensorFrame(f.stamp_ns, f.color, f.depth, f.K, shift @ f.T_map_camera, f.labels)

    m, never = SemanticMap(relocalise_after=3), SemanticMap(relocalise_after=0)
    for f in frames[:5]:
        m.integrate(f, labels=f.labels)
        never.integrate(f, labels=f.labels)
    outlier = moved(frames[5])
    with pytest.raises(FrameRejected, match="2 more consistent"):
        m.integrate(outlier, labels=outlier.labels)
    m.integrate(frames[6], labels=frames[6].labels)       # back on track: the outlier is forgotten
    version = m.version
    results = []
    for f in frames[7:11]:
        try:
            results.append(m.integrate(moved(f), labels=f.labels).relocalised)
        except FrameRejected as exc:
            assert exc.kind == "pose_jump"
            results.append(None)
    assert results == [None, None, True, False]           # the third jumped frame is accepted
    assert m.version == version + 2
    np.testing.assert_allclose(m.last_pose, moved(frames[10]).T_map_camera)
    for f in frames[7:11]:
        with pytest.raises(FrameRejected, match="pose jump") as raised:
            never.integrate(moved(f), labels=f.labels)
        assert "relocalisation" not in raised.value.reason
