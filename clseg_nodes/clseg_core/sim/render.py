"""The renderer of the synthetic rooms: pinhole intrinsics (:func:`make_K`) and one RGB-D frame with
exact labels (:func:`render`): a ray per pixel cast with ``open3d.t.geometry.RaycastingScene``, the
hits shaded (procedural textures at the 3D hit point, Lambertian and Blinn-Phong light, ray-cast
shadows, emitters), then camera effects and a Kinect-like depth noise model. No ROS imports.
"""
from __future__ import annotations

from typing import cast

import cv2
import numpy as np
import open3d as o3d

from clseg_core.sim.room import (
    _P_AXIS, _P_CONTRAST, _P_EMIT, _P_GLOSS, _P_INVS, _P_KIND, _P_OFFU, _P_OFFV, _P_ROT, Room,
)
from clseg_core.sim.styles import TEXTURE_KINDS, SynthStyle, get_style

__all__ = ["make_K", "render"]

def make_K(width: int, height: int) -> np.ndarray:
    """Pinhole intrinsics with the Kinect / ScanNet field of view (fx = fy = 0.9 * width, about
    58 deg horizontal), principal point at the image centre (pixel centres at integers)."""
    f = 0.9 * float(width)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


_VIEW_CACHE: dict[tuple, dict[str, np.ndarray]] = {}


def _view(K: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
    """Per-(K, size) constants: camera-frame ray directions through the pixel centres with z = 1
    (``dcam``, (H*W) x 3 float32), their lengths, the squared normalised radius for vignetting and
    the representative pixel (even row and column) of each pixel for the half-resolution shadows."""
    key = (width, height, np.asarray(K, dtype=np.float64).tobytes())
    v = _VIEW_CACHE.get(key)
    if v is None:
        u, w = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        Kinv = np.linalg.inv(np.asarray(K, dtype=np.float64))
        pix = np.stack([u.ravel(), w.ravel(), np.ones(u.size)], axis=1)
        d = pix @ Kinv.T
        d = d / d[:, 2:3]
        cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
        r2 = ((u - cx) ** 2 + (w - cy) ** 2) / (cx * cx + cy * cy + 1e-9)
        ys, xs = np.arange(0, height, 2), np.arange(0, width, 2)
        rep = (ys[:, None] * width + xs[None, :]).ravel()
        rep_of = ((np.arange(height)[:, None] // 2) * len(xs) + (np.arange(width)[None, :] // 2)).ravel()
        v = {"dcam": d.astype(np.float32), "dlen": np.linalg.norm(d, axis=1).astype(np.float32),
             "r2": r2.astype(np.float32), "rep": rep, "rep_of": rep_of}
        if len(_VIEW_CACHE) > 16:
            _VIEW_CACHE.clear()
        _VIEW_CACHE[key] = v
    return v


_NOISE: dict[str, np.ndarray] = {}
_NOISE_LEN = 1 << 21


def _noise(rng: np.random.Generator, kind: str, n: int) -> np.ndarray:
    """n standard-normal ("normal") or uniform [0, 1) ("uniform") float32 samples: a slice at an
    offset drawn from ``rng`` of a fixed pre-drawn bank (10x cheaper than fresh draws, and still
    deterministic for the rng). Sizes beyond the bank are drawn fresh."""
    if n > _NOISE_LEN // 2:
        return (rng.standard_normal(n, dtype=np.float32) if kind == "normal"
                else rng.random(n, dtype=np.float32))
    bank = _NOISE.get(kind)
    if bank is None:
        g = np.random.default_rng(0x5A17)
        bank = g.standard_normal(_NOISE_LEN, dtype=np.float32) if kind == "normal" else g.random(_NOISE_LEN, dtype=np.float32)
        _NOISE[kind] = bank
    off = int(rng.integers(0, _NOISE_LEN - n))
    return bank[off:off + n]


_LATTICE = np.random.default_rng(0x1A77).random((256, 256), dtype=np.float64).astype(np.float32)
_LATTICE_PAD = np.pad(_LATTICE, ((0, 1), (0, 1)), mode="wrap").ravel()   # 257 x 257, wrapped


def _hash2(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """A float in [0, 1) per integer lattice point (tiles, boards); ix, iy integral floats."""
    i = ix.astype(np.int32)
    j = iy.astype(np.int32)
    return _LATTICE_PAD[(((j * 5 - i) & 255) * 257) + ((i * 7 + j * 3) & 255)]


def _vnoise(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Smooth value noise in [0, 1] (period 256 lattice cells)."""
    fu, fv = np.floor(u), np.floor(v)
    idx = (fv.astype(np.int32) & 255) * 257 + (fu.astype(np.int32) & 255)
    tu, tv = u - fu, v - fv
    tu = tu * tu * (3 - 2 * tu)
    tv = tv * tv * (3 - 2 * tv)
    lat = _LATTICE_PAD
    a = lat.take(idx)
    b = lat.take(idx + 1)
    c = lat.take(idx + 257)
    d = lat.take(idx + 258)
    b -= a
    b *= tu
    a += b
    d -= c
    d *= tu
    c += d
    c -= a
    c *= tv
    a += c
    return a


def _make_fbm_tile() -> np.ndarray:
    """Two-octave value noise, contrast-stretched to [0, 1], periodic over 64 x 64 lattice cells,
    sampled 16 x 16 per cell: a 1024 x 1024 uint8 tile (looked up instead of evaluated per pixel)."""
    lat = _LATTICE[:64, :64]
    c = np.arange(1024, dtype=np.float64) / 16.0

    def vn(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        fx, fy = np.floor(x), np.floor(y)
        ix, iy = fx.astype(np.int64), fy.astype(np.int64)
        tx, ty = x - fx, y - fy
        tx, ty = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
        g = lambda i, j: lat[j & 63, i & 63]  # noqa: E731
        return ((g(ix, iy) * (1 - tx) + g(ix + 1, iy) * tx) * (1 - ty)
                + (g(ix, iy + 1) * (1 - tx) + g(ix + 1, iy + 1) * tx) * ty)

    x, y = np.meshgrid(c, c)
    f = 0.65 * vn(x, y) + 0.35 * vn(2 * x + 17, 2 * y + 5)
    return np.round(255 * np.clip(1.6 * (f - 0.5) + 0.5, 0, 1)).astype(np.uint8).ravel()


_FBM: list[np.ndarray] = []          # the tile, made on first use
_FBM_LUT = (np.arange(256, dtype=np.float32) / 255.0)


def _fbm(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Contrast-stretched two-octave value noise in [0, 1] at lattice coordinates (u, v)."""
    iu = (u * 16.0).astype(np.int32)
    iu &= 1023
    iv = (v * 16.0).astype(np.int32)
    iv &= 1023
    iv <<= 10
    iv |= iu
    if not _FBM:
        _FBM.append(_make_fbm_tile())
    return _FBM_LUT.take(_FBM[0].take(iv))


def _albedo(A: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Textured reflectance (linear RGB) at hit points ``p`` from the packed per-pixel material
    rows ``A`` (see :meth:`Room.packed_materials`). The texture coordinates are the two map
    coordinates spanning the plane closest to the triangle (view-consistent)."""
    base = A[:, 0:3]
    kind = A[:, _P_KIND].astype(np.int8)
    present = np.bincount(kind, minlength=len(TEXTURE_KINDS))
    if present[0] == len(kind):
        return np.ascontiguousarray(base)
    ax = A[:, _P_AXIS]
    u = np.where(ax == 0, p[:, 1], p[:, 0])
    v = np.where(ax == 2, p[:, 1], p[:, 2])
    u += A[:, _P_OFFU]
    v += A[:, _P_OFFV]
    rot = A[:, _P_ROT] > 0
    if rot.any():
        u, v = np.where(rot, v, u), np.where(rot, u, v)
    inv = A[:, _P_INVS]
    u *= inv
    v *= inv
    f = np.zeros(len(kind), dtype=np.float32)
    gain = None
    for kk in np.flatnonzero(present[1:]) + 1:
        s = np.flatnonzero(kind == kk)
        us, vs = u[s], v[s]
        if kk == 1:      # stripes
            f[s] = (us - np.floor(us)) < 0.5
        elif kk == 2:    # checker
            f[s] = (np.floor(us) + np.floor(vs)) % 2
        elif kk == 3:    # noise
            f[s] = _fbm(us, vs)
        elif kk == 4:    # wood: grain bands along u, warped by low-frequency noise
            w = 0.5 + 0.5 * np.sin(2 * np.pi * (vs + 1.8 * _vnoise(us * 0.08, vs * 0.25)))
            f[s] = w * w
        elif kk == 5:    # planks: boards 12 grains wide and 100 grains long, staggered
            pv = np.floor(vs * (1 / 12.0))
            us2 = (us + _hash2(pv, pv * 0 + 3) * 120.0) * 0.01
            pu = np.floor(us2)
            if gain is None:
                gain = np.ones(len(kind), dtype=np.float32)
            gain[s] = 0.82 + 0.36 * _hash2(pv, pu)
            w = 0.5 + 0.5 * np.sin(2 * np.pi * (vs + 1.5 * _vnoise(us * 0.06, vs * 0.3)))
            seam = ((vs * (1 / 12.0) - pv) < 0.04) | ((us2 - pu) < 0.004)
            f[s] = np.where(seam, 1.0, 0.6 * w * w)
        elif kk == 6:    # tiles with grout
            iu, iv = np.floor(us), np.floor(vs)
            if gain is None:
                gain = np.ones(len(kind), dtype=np.float32)
            gain[s] = 0.92 + 0.16 * _hash2(iu, iv)
            f[s] = ((us - iu) < 0.035) | ((vs - iv) < 0.035)
    f *= A[:, _P_CONTRAST]
    alb = A[:, 3:6] * f[:, None]
    alb += base
    if gain is not None:
        alb *= gain[:, None]
    return alb


def _extra_light(style: SynthStyle, size: tuple[float, float, float], p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Linear RGB irradiance (N x 3) of ``style.extra_lights`` at hit points ``p`` with normals
    ``n``: Lambert with the same inverse-square-like fall-off as the main point light, no shadows."""
    out = np.zeros((len(p), 3), dtype=np.float32)
    for fx, fy, fz, intensity, falloff, r, g, b in style.extra_lights:
        lv = np.array([fx * size[0], fy * size[1], fz * size[2]], dtype=np.float32) - p
        ld = np.sqrt(np.einsum("ij,ij->i", lv, lv)) + 1e-6
        lam = np.clip(np.einsum("ij,ij->i", n, lv) / ld, 0.0, None)
        lam *= intensity / (1.0 + (ld * (1.0 / falloff)) ** 2)
        out += lam[:, None] * np.array([r, g, b], dtype=np.float32)
    return out


def _specular(gloss: np.ndarray, n: np.ndarray, rays: np.ndarray, to_light: np.ndarray, point: np.ndarray,
              to_sun: np.ndarray, sun: float) -> np.ndarray:
    """Blinn-Phong highlights (N) of the point light (unit direction ``to_light``, irradiance factor
    ``point`` with fall-off and shadow) and the directional light (``to_sun``, intensity ``sun``) at
    unit normals ``n`` seen along unit ``rays``; strength ``gloss``, exponent 10 + 90 gloss."""
    v = -rays
    expo = 10.0 + 90.0 * gloss
    out = np.zeros(len(gloss), dtype=np.float32)
    for ldir, scale in ((to_light, point), (np.broadcast_to(to_sun, n.shape), np.float32(sun))):
        h = ldir + v
        h /= np.linalg.norm(h, axis=1, keepdims=True) + 1e-6
        nh = np.clip(np.einsum("ij,ij->i", n, h), 0.0, 1.0)
        lit = np.einsum("ij,ij->i", n, ldir) > 0
        out += np.where(lit, nh ** expo, 0.0).astype(np.float32) * scale
    return out * gloss


def render(room: Room, style: SynthStyle | str, K: np.ndarray, T_map_camera: np.ndarray, width: int, height: int,
           rng: np.random.Generator, *, nthreads: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Renders one RGB-D frame with exact labels.

    Returns (color H x W x 3 uint8 RGB, depth H x W float32 z-depth in metres with Kinect-like noise
    and 0 = invalid, labels H x W uint8 NYU40 ids of the surface each pixel's ray hits, 0 where
    nothing is hit). Geometry and materials come from ``room``; light, camera and depth-sensor
    effects from ``style``. ``rng`` draws the sensor noise. ``nthreads`` (0 = automatic) is passed
    to the ray caster.

    Colour = (texture(material, 3D hit point) x (ambient + Lambert(directional light) + Lambert(point
    light under the ceiling light, with half-resolution ray-cast shadows)) + Blinn-Phong highlights of
    glossy finishes) x light tint, or the material's emission; then vignetting, exposure, gamma, optical blur and Gaussian noise.
    Depth = z of the hit + N(0, (0.0012 + 0.0019 (z - 0.4)^2) * depth_noise_scale); holes at the
    far side of depth discontinuities, at grazing angles (> ~80 deg), random dropouts and outside
    0.3 .. 8 m.
    """
    style = get_style(style)
    W, H = int(width), int(height)
    N = W * H
    view = _view(K, W, H)
    T = np.asarray(T_map_camera, dtype=np.float64)
    R = T[:3, :3].astype(np.float32)
    t = T[:3, 3].astype(np.float32)
    dmap = cv2.transform(view["dcam"].reshape(N, 1, 3), R).reshape(N, 3)
    rays = np.empty((N, 6), dtype=np.float32)
    rays[:, :3] = t
    rays[:, 3:] = dmap
    scene = room.scene()
    ans = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=nthreads)
    zhit = ans["t_hit"].numpy()          # ray parameter = z-depth, as the camera-frame z of dcam is 1
    hitm = np.isfinite(zhit)
    full = bool(hitm.all())              # a closed room: every ray hits something
    hi = slice(None) if full else np.flatnonzero(hitm)
    tri = ans["primitive_ids"].numpy()[hi].astype(np.intp)
    z = zhit[hi]
    d = dmap[hi]
    n = ans["primitive_normals"].numpy()[hi]
    p = d * z[:, None]
    p += t
    dn = np.einsum("ij,ij->i", n, d)
    n *= np.where(dn > 0, np.float32(-1), np.float32(1))[:, None]   # face the camera
    cos_view = np.abs(dn) / view["dlen"][hi]

    labels = np.zeros(N, dtype=np.uint8)
    labels[hi] = room.triangle_labels.take(tri)
    A = room.packed_materials().take(tri, axis=0)

    # -- colour --------------------------------------------------------------------------------
    alb = _albedo(A, p)
    ldir = -np.asarray(style.light_direction, dtype=np.float32)
    ldir /= np.linalg.norm(ldir)
    shade = n[:, 0] * ldir[0] + n[:, 1] * ldir[1] + n[:, 2] * ldir[2]
    np.clip(shade, 0.0, None, out=shade)
    shade *= style.light_intensity
    shade += style.ambient
    lv = room.light_position.astype(np.float32) - p
    ld = np.sqrt(np.einsum("ij,ij->i", lv, lv)) + 1e-6
    lam = np.einsum("ij,ij->i", n, lv) / ld
    np.clip(lam, 0.0, None, out=lam)
    fall = style.point_light_intensity / (1.0 + (ld * (1.0 / style.point_light_falloff_m)) ** 2)
    pl = lam * fall
    vis = None
    if style.shadows > 0 and len(z):
        # shadow rays from one pixel of each 2 x 2 block, shared by the block
        rep = view["rep"]
        if full:
            rs = rep
        else:
            slot = np.full(N, -1, dtype=np.intp)
            slot[hi] = np.arange(len(z))
            rs = slot[rep]
        ok = rs >= 0
        ok[ok] = lam[rs[ok]] > 0
        sel = np.flatnonzero(ok)
        j = rs[sel]
        srays = np.empty((len(j), 6), dtype=np.float32)
        srays[:, :3] = p[j] + n[j] * np.float32(3e-3)
        srays[:, 3:] = lv[j]
        occ = scene.test_occlusions(o3d.core.Tensor.from_numpy(srays), tnear=0.0, tfar=0.97,
                                    nthreads=nthreads).numpy()
        vis_rep = np.ones(len(rep), dtype=np.float32)
        vis_rep[sel[occ]] = 1.0 - style.shadows
        vis = vis_rep[view["rep_of"][hi]]
        pl *= vis
    shade += pl
    em = A[:, _P_EMIT]
    emm = np.flatnonzero(em > 0)
    shade[emm] = em[emm]                  # emitters (window views, lamp shades, screens): no shading
    gloss = A[:, _P_GLOSS]
    spec = None
    if len(gloss) and gloss.max() > 0:    # only glossy finishes pay for the highlight
        spec = _specular(gloss, n, d / view["dlen"][hi][:, None], lv / ld[:, None],
                         fall if vis is None else fall * vis, ldir, style.light_intensity)
        spec[emm] = 0.0
    extra = _extra_light(style, room.size, p, n) if style.extra_lights else None
    if extra is not None:
        extra[emm] = 0.0
        extra *= alb                      # before `rad` (an alias of alb) is shaded in place
    rad = alb
    rad *= shade[:, None]
    if spec is not None:
        rad += spec[:, None]              # the highlight has the light's colour, not the surface's
    rad *= np.asarray(style.light_tint, dtype=np.float32)
    if extra is not None:
        rad += extra
    rad *= np.float32(style.exposure)
    if full:
        img = rad.reshape(H, W, 3)
    else:
        img = np.zeros((N, 3), dtype=np.float32)
        img[hi] = rad
        img = img.reshape(H, W, 3)
    if style.vignetting > 0:
        img *= (1.0 - style.vignetting * view["r2"])[:, :, None]
    np.clip(img, 0.0, 1.0, out=img)
    # float32 in, float32 out (cv2's MatLike result type carries no dtype)
    img = cast(np.ndarray, cv2.pow(img, 1.0 / style.gamma))
    if style.blur_sigma > 0:
        img = cast(np.ndarray, cv2.GaussianBlur(img, (0, 0), style.blur_sigma))
    img *= 255.0
    if style.color_noise_sigma > 0:
        img += _noise(rng, "normal", 3 * N).reshape(H, W, 3) * np.float32(style.color_noise_sigma)
    img += 0.5
    np.clip(img, 0, 255, out=img)
    color = img.astype(np.uint8)
    if style.jpeg_quality > 0:
        _, buf = cv2.imencode(".jpg", color[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(style.jpeg_quality)])
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        assert decoded is not None              # a JPEG cv2 has just encoded
        color = np.ascontiguousarray(decoded[:, :, ::-1])

    # -- depth ---------------------------------------------------------------------------------
    if full:
        zc = z.reshape(H, W)
        cosv = cos_view.reshape(H, W)
    else:
        zc = np.zeros(N, dtype=np.float32)
        zc[hi] = z
        zc = zc.reshape(H, W)
        cosv = np.ones(N, dtype=np.float32)
        cosv[hi] = cos_view
        cosv = cosv.reshape(H, W)
    hit2 = hitm.reshape(H, W)
    u1 = _noise(rng, "uniform", N).reshape(H, W)
    u2 = _noise(rng, "uniform", N).reshape(H, W)
    big = zc if full else np.where(hit2, zc, np.float32(100.0))
    zmin = cv2.erode(big, np.ones((3, 3), np.uint8))
    edge = (big - zmin) > (0.03 + 0.04 * big)               # far side of a depth discontinuity
    holes = edge & (u1 < 0.85)
    holes |= u2 < np.clip((0.2 - cosv) * (1 / 0.12), 0.0, 1.0)  # grazing angles (> ~80 deg)
    rate = style.depth_dropout
    seeds = (u1 > 1.0 - rate / 20.0).astype(np.uint8)          # small blobs ...
    holes |= cv2.dilate(seeds, np.ones((3, 3), np.uint8)).astype(bool)
    holes |= (u2 > 1.0 - rate * 0.2) & ~edge                   # ... and single pixels
    sigma = (0.0012 + 0.0019 * (zc - 0.4) ** 2) * np.float32(style.depth_noise_scale)
    depth = zc + sigma * _noise(rng, "normal", N).reshape(H, W)
    invalid = holes | (zc < 0.3) | (zc > 8.0)
    if not full:
        invalid |= ~hit2
    depth[invalid] = 0.0
    return color, depth, labels.reshape(H, W)
