"""Camera trajectories through the synthetic rooms (:func:`trajectory`): a smooth handheld-like
walk through the free space of the room's clearance grid, looking at furniture and walls. No ROS
imports.
"""
from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np

from clseg_core.sim.clearance import _CAM_Z, _CLEAR_RES, _CLEARANCE, _HARD_CLEAR, _PLAN_CLEAR, _clearance_grid
from clseg_core.sim.room import L_FLOORMAT, Room

__all__ = ["trajectory"]

def _room_clearance(room: Room) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if room._clearance is None:
        clr = _clearance_grid(room.size[0], room.size[1], room.objects)
        gy, gx = np.gradient(clr)
        room._clearance = (clr, gx, gy)
    return room._clearance


def _sample(grid: np.ndarray, x: float, y: float) -> float:
    """Bilinear sample of a clearance-grid quantity at map (x, y)."""
    fx, fy = x / _CLEAR_RES - 0.5, y / _CLEAR_RES - 0.5
    ny, nx = grid.shape
    fx, fy = min(max(fx, 0.0), nx - 1.001), min(max(fy, 0.0), ny - 1.001)
    j, i = int(fx), int(fy)
    a, b = fx - j, fy - i
    return float((grid[i, j] * (1 - a) + grid[i, j + 1] * a) * (1 - b)
                 + (grid[i + 1, j] * (1 - a) + grid[i + 1, j + 1] * a) * b)


def _look_targets(room: Room, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    W, D, H = room.size
    pts, wts = [], []
    for ob in room.objects:
        if ob.name == "ceiling_light":
            continue
        c = (ob.lo + ob.hi) / 2
        c[2] = min(max(ob.lo[2] + 0.6 * (ob.hi[2] - ob.lo[2]), 0.3), 1.8)
        pts.append(c)
        wts.append(0.6 if ob.on_wall else (0.5 if ob.label == L_FLOORMAT else 1.0))
    for _ in range(8):   # plain wall points
        k = rng.integers(4)
        s = rng.uniform(0.2, 0.8)
        z = rng.uniform(0.8, 1.6)
        pts.append([(s * W, 0.0, z), (W, s * D, z), (s * W, D, z), (0.0, s * D, z)][k])
        wts.append(0.25)
    return np.asarray(pts, dtype=np.float64), np.asarray(wts, dtype=np.float64)


def _los(clr: np.ndarray, a: np.ndarray, b: np.ndarray, c_min: float) -> bool:
    n = max(2, int(np.linalg.norm(b - a) / 0.05))
    for s in np.linspace(0.0, 1.0, n):
        q = a + (b - a) * s
        if _sample(clr, q[0], q[1]) < c_min:
            return False
    return True


def trajectory(room: Room, n_frames: int, seed: int, fps: float = 30.0) -> list[np.ndarray]:
    """A smooth handheld-like camera path through the free space of ``room``.

    The camera walks at 0.3-0.5 m/s between random waypoints of the walkable area (velocity
    low-passed, so the path is smooth), at 1.2-1.7 m height with a slow height drift and gait bob,
    and turns (second-order, about 20-40 deg/s) towards a sequence of look-at targets: furniture,
    wall-mounted items and wall points, re-chosen every 1.5-3.5 s. Pitch follows the target,
    limited to -40..+12 deg; roll and hand shake are small smooth jitters. The camera stays
    at least 0.5 m (horizontally, and by construction vertically) from every surface.
    Returns ``n_frames`` 4 x 4 float64 T_map_camera (optical frame: z forward, x right, y down).
    """
    # separate streams, so that a shorter trajectory is a prefix of a longer one
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x7A3EC7])
    rng, rng_h, rng_look, rng_jit = (np.random.default_rng(s) for s in ss.spawn(4))
    clr, gx, gy = _room_clearance(room)
    W, D, H = room.size
    dt = 1.0 / float(fps)
    plan_c, hard_c = _PLAN_CLEAR, _HARD_CLEAR
    ok = (clr >= plan_c).astype(np.uint8)
    if not ok.any():
        plan_c = hard_c + 0.02
        ok = (clr >= plan_c).astype(np.uint8)
        if not ok.any():
            raise RuntimeError("room has no free space for a camera")
    _, lab, stats, _ = cv2.connectedComponentsWithStats(ok, connectivity=8)
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    cells = np.argwhere(lab == big)
    cell_xy = (cells[:, ::-1].astype(np.float64) + 0.5) * _CLEAR_RES

    def pick_waypoint(p: np.ndarray, history: list[np.ndarray]) -> np.ndarray:
        cand = cell_xy[rng.integers(len(cell_xy), size=min(len(cell_xy), 80))]
        dist = np.linalg.norm(cand - p, axis=1)
        best, best_score = None, -1e9
        for q, dq in zip(cand, dist):
            if dq < 0.8 or dq > 5.0:
                continue
            if not _los(clr, p, q, hard_c + 0.04):
                continue
            nov = min((np.linalg.norm(q - h) for h in history[-4:]), default=2.0)
            score = min(nov, 2.5) + 0.3 * min(dq, 3.0) + rng.uniform(0, 1.0)
            if score > best_score:
                best, best_score = q, score
        if best is not None:
            return best
        for q, dq in zip(cand, dist):   # anything reachable in a straight line
            if dq >= 0.3 and _los(clr, p, q, hard_c + 0.01):
                return q
        return p + rng.normal(0, 0.2, size=2)

    # --- positions: low-passed walker -------------------------------------------------------------
    # stable: the clearance grid has many equal values, and numpy's default sort orders ties by the
    # SIMD kernel it dispatches to (AVX-512, AVX2, none, NEON), so the start differed between machines
    clear = -np.array([_sample(clr, *c) for c in cell_xy[::7]])
    start = cell_xy[np.argsort(clear, kind="stable")[:10] * 7]
    p = start[rng.integers(len(start))].copy()
    history = [p.copy()]
    wp = pick_waypoint(p, history)
    tau = 0.9
    band = 0.15
    alpha = 1.0 - math.exp(-dt / tau)
    ph = rng_h.uniform(0, 2 * np.pi, size=8)
    dirv = wp - p
    v = 0.4 * dirv / (np.linalg.norm(dirv) + 1e-9)
    t_wp = 0.0
    xy = np.zeros((n_frames, 2))
    for i in range(n_frames):
        tt = i * dt
        xy[i] = p
        dv = wp - p
        dl = float(np.linalg.norm(dv))
        t_wp += dt
        if dl < 0.45 or t_wp > 14.0:
            history.append(wp.copy())
            wp = pick_waypoint(p, history)
            t_wp = 0.0
            dv = wp - p
            dl = float(np.linalg.norm(dv))
        speed = 0.4 + 0.065 * math.sin(2 * np.pi * tt / 6.3 + ph[0]) + 0.03 * math.sin(2 * np.pi * tt / 2.3 + ph[1])
        vd = speed * dv / (dl + 1e-9)
        v = v + (vd - v) * alpha
        sp = float(np.linalg.norm(v))
        if sp < 0.3:  # keep walking pace through turns
            v = v * (0.3 / (sp + 1e-9)) if sp > 1e-6 else vd
        c = _sample(clr, p[0], p[1])
        if c < hard_c + band:   # soft: fade out the velocity towards obstacles inside a band
            g = np.array([_sample(gx, p[0], p[1]), _sample(gy, p[0], p[1])])
            gn = float(np.linalg.norm(g))
            if gn > 1e-9:
                g /= gn
                vn = float(v @ g)
                if vn < 0:
                    v = v - g * vn * min(1.0, (hard_c + band - c) / band)
        q = p + v * dt
        if _sample(clr, q[0], q[1]) < hard_c:
            g = np.array([_sample(gx, q[0], q[1]), _sample(gy, q[0], q[1])])
            gn = float(np.linalg.norm(g))
            if gn > 1e-9:
                g /= gn
                vn = float(v @ g)
                if vn < 0:
                    v = v - vn * g
            q = p + v * dt
            if _sample(clr, q[0], q[1]) < hard_c:
                q = p.copy()
                v *= 0.5
                t_wp = 99.0
        p = q

    # --- heights -----------------------------------------------------------------------------------
    ts = np.arange(n_frames) * dt
    h0 = rng_h.uniform(1.33, 1.55)
    zc = (h0 + 0.07 * np.sin(2 * np.pi * ts / 7.1 + ph[2]) + 0.008 * np.sin(2 * np.pi * 1.8 * ts + ph[3]))
    zc = np.clip(zc, _CAM_Z[0] + 0.02, min(_CAM_Z[1] - 0.02, H - _CLEARANCE - 0.08))

    # --- orientation: look-at targets with second-order yaw / pitch following ---------------------
    tp, tw = _look_targets(room, rng_look)

    def choose_target(pos: np.ndarray, yaw: float, prev: int, recent: np.ndarray) -> int:
        """Weighted by interest, distance (not too close), a mild preference for small turns and
        novelty: directions away from where the camera looked during the last seconds."""
        rel = tp[:, :2] - pos[None, :]
        dist = np.linalg.norm(rel, axis=1)
        heading = np.arctan2(rel[:, 1], rel[:, 0])
        ang = (heading - yaw + np.pi) % (2 * np.pi) - np.pi
        novelty = 0.5 * (1.0 - (np.cos(heading) * recent[0] + np.sin(heading) * recent[1]))
        w = (tw * (dist > 0.9) * (dist < 7.0) * np.clip(dist / 2.0, 0.3, 1.0)
             * (0.7 + 0.3 * np.cos(ang / 2) ** 2) * (0.15 + novelty))
        if 0 <= prev < len(w):
            w[prev] = 0.0
        if w.sum() <= 0:
            w = tw.copy()
        return int(rng_look.choice(len(w), p=w / w.sum()))

    p3 = np.array([xy[0, 0], xy[0, 1], zc[0]])
    yaw = rng_look.uniform(-np.pi, np.pi)
    cur = choose_target(p3[:2], yaw, -1, np.zeros(2))
    rel = tp[cur] - p3
    yaw = math.atan2(rel[1], rel[0])
    pitch = 0.0
    yaw_rate = pitch_rate = 0.0
    omega = 2.3
    max_rate = math.radians(55.0)
    dwell = rng_look.uniform(1.5, 3.5)
    tsw = 0.0
    slide = rng_look.normal(0, 0.4, size=3)
    yaws = np.zeros(n_frames)
    pitches = np.zeros(n_frames)
    for i in range(n_frames):
        p3 = np.array([xy[i, 0], xy[i, 1], zc[i]])
        tsw += dt
        if tsw > dwell:
            k0 = max(0, i - int(4.0 * fps))
            recent = np.array([np.cos(yaws[k0:i]).mean(), np.sin(yaws[k0:i]).mean()]) if i > k0 else np.zeros(2)
            cur = choose_target(p3[:2], yaw, cur, recent)
            tsw = 0.0
            dwell = rng_look.uniform(1.5, 3.5)
            slide = rng_look.normal(0, 0.4, size=3)
            slide[2] *= 0.3
        tgt = tp[cur] + slide * (tsw / dwell - 0.5)   # slow sweep across the target
        rel = tgt - p3
        hd = math.hypot(rel[0], rel[1])
        yaw_d = math.atan2(rel[1], rel[0])
        pitch_d = min(max(math.atan2(rel[2], max(hd, 0.3)) - 0.05, math.radians(-40)), math.radians(12))
        e = (yaw_d - yaw + np.pi) % (2 * np.pi) - np.pi
        yaw_rate += (omega * omega * e - 2 * omega * yaw_rate) * dt
        yaw_rate = max(-max_rate, min(max_rate, yaw_rate))
        yaw += yaw_rate * dt
        e = pitch_d - pitch
        pitch_rate += (omega * omega * e - 2 * omega * pitch_rate) * dt
        pitch += pitch_rate * dt
        yaws[i], pitches[i] = yaw, pitch

    # --- hand shake and roll -------------------------------------------------------------------------
    def jitter(amp: float, freqs: Sequence[float]) -> np.ndarray:
        out = np.zeros(n_frames)
        for f in freqs:
            out += amp * np.sin(2 * np.pi * f * ts + rng_jit.uniform(0, 2 * np.pi)) / len(freqs) ** 0.5
        return out

    roll = np.radians(jitter(2.5, [0.13, 0.31, 0.7]) + jitter(0.3, [2.1, 3.7]))
    pitches = pitches + np.radians(jitter(1.5, [0.21, 0.47]) + jitter(0.3, [1.9, 3.3]))
    yaws = yaws + np.radians(jitter(0.3, [2.3, 4.1]))
    pos = np.column_stack([xy, zc])
    pos[:, :2] += np.column_stack([jitter(0.004, [1.1, 2.3]), jitter(0.004, [1.4, 2.7])])

    poses = []
    up = np.array([0.0, 0.0, 1.0])
    for i in range(n_frames):
        cy, sy, cp, sp_ = math.cos(yaws[i]), math.sin(yaws[i]), math.cos(pitches[i]), math.sin(pitches[i])
        f = np.array([cp * cy, cp * sy, sp_])
        r = np.cross(f, up)
        r /= np.linalg.norm(r)
        dn = np.cross(f, r)
        cr, sr = math.cos(roll[i]), math.sin(roll[i])
        r2 = cr * r + sr * dn
        d2 = -sr * r + cr * dn
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = r2, d2, f, pos[i]
        poses.append(T)
    return poses
