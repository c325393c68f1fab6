"""Ray caster and camera model for the synthetic scenes of :mod:`featrecon.data.synthetic.scene`.

One view = one ray per colour sample (``s x s`` per pixel, box-filtered) plus one ray per
pixel centre for the ground-truth depth. Ray directions are ``R @ K^-1 [u, v, 1]`` with
z = 1 in the camera, so the ray parameter of a hit *is* its camera depth z. Primitives:
the ground plane, a far cylinder, vertical wall rectangles and yawed boxes; walls and
boxes are only tested inside the image rectangle their projection covers. Colours come
from :mod:`featrecon.data.synthetic.shading` (anti-aliased with each sample's footprint);
an optional Gaussian lens blur (``psf_sigma`` pixels) is applied last.
"""
from __future__ import annotations

import numpy as np

from featrecon.data.synthetic.scene import BOX, CYL, GROUND, WALL, Scene
from featrecon.data.synthetic.shading import shade_samples

__all__ = ["render_view", "cast_rays", "grid_intrinsics", "gaussian_kernel"]

NEAR = 0.05  # metres: nearest hit accepted (and the clipping plane for culling)


def grid_intrinsics(K: np.ndarray, s: int) -> np.ndarray:
    """K of the s x s sub-sample grid: grid index j = s * u + (s - 1) / 2 (pixel centres)."""
    A = np.array([[s, 0.0, (s - 1) / 2], [0.0, s, (s - 1) / 2], [0.0, 0.0, 1.0]])
    return A @ np.asarray(K, dtype=np.float64)


def _rays(Kg, hs, ws, R):
    x = (np.arange(ws) - Kg[0, 2]) / Kg[0, 0]
    y = (np.arange(hs) - Kg[1, 2]) / Kg[1, 1]
    dc = np.empty((hs, ws, 3))
    dc[..., 0], dc[..., 1], dc[..., 2] = x[None, :], y[:, None], 1.0
    return dc @ R.T


def _rects(corners, o, R, Kg, hs, ws):
    """Image rectangles covered by convex primitives with corners (N, C, 3), nearest first.

    Returns ``(order, rects, zmin)``: primitive indices sorted by their nearest camera z
    (only those that cover pixels), rectangles (N, 4) [r0, r1, c0, c1] and that z (N,).
    """
    if len(corners) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 4), np.int64), np.zeros(0)
    X = (corners - o) @ R
    z = X[..., 2]
    p, q = np.triu_indices(corners.shape[1], 1)
    zp, zq = z[:, p], z[:, q]
    cross = (zp - NEAR) * (zq - NEAR) < 0
    f = (NEAR - zp) / np.where(cross, zq - zp, 1.0)
    Xx = X[:, p] + f[..., None] * (X[:, q] - X[:, p])
    pts = np.concatenate([X, Xx], 1)
    ok = np.concatenate([z > NEAR, cross], 1)
    zz = np.where(ok, pts[..., 2], 1.0)
    u = Kg[0, 0] * pts[..., 0] / zz + Kg[0, 2]
    v = Kg[1, 1] * pts[..., 1] / zz + Kg[1, 2]
    big = 1e9
    u0 = np.where(ok, u, big).min(1).clip(-big, big)
    u1 = np.where(ok, u, -big).max(1).clip(-big, big)
    v0 = np.where(ok, v, big).min(1).clip(-big, big)
    v1 = np.where(ok, v, -big).max(1).clip(-big, big)
    r = np.stack([np.floor(v0) - 1, np.ceil(v1) + 2, np.floor(u0) - 1, np.ceil(u1) + 2], 1)
    r = np.clip(r, 0, [hs, hs, ws, ws]).astype(np.int64)
    zmin = np.where(ok, zz, np.inf).min(1)
    keep = ok.any(1) & (r[:, 1] > r[:, 0]) & (r[:, 3] > r[:, 2])
    order = np.flatnonzero(keep)
    return order[np.argsort(zmin[order], kind="stable")], r, zmin


def _inside_cylinder(sc: Scene) -> np.ndarray:
    """(N,) walls that reach inside the far cylinder (the others can never be seen)."""
    e = sc.w_b - sc.w_a
    f = np.clip(((sc.cyl_c - sc.w_a) * e).sum(1) / np.maximum((e * e).sum(1), 1e-12), 0, 1)
    closest = sc.w_a + f[:, None] * e
    return np.linalg.norm(closest - sc.cyl_c, axis=1) < sc.cyl_r


def _wall_corners(sc: Scene):
    n = len(sc.w_h)
    c = np.zeros((n, 4, 3))
    c[:, 0, [0, 2]], c[:, 1, [0, 2]] = sc.w_a, sc.w_b
    c[:, 2, [0, 2]], c[:, 3, [0, 2]] = sc.w_b, sc.w_a
    c[:, 2:, 1] = -sc.w_h[:, None]
    return c


def _box_corners(sc: Scene):
    ex, ez = sc.box_frames()
    c = np.zeros((len(sc.b_yaw), 8, 3))
    k = 0
    for sx in (-1, 1):
        for sz in (-1, 1):
            for iy in (0, 1):
                c[:, k, [0, 2]] = sc.b_c + sx * sc.b_half[:, :1] * ex + sz * sc.b_half[:, 1:] * ez
                c[:, k, 1] = -sc.b_y[:, iy]
                k += 1
    return c


def _hit_wall(sc: Scene, k: int, o, dx, dy, dz):
    """Depth of the hit of rays (slices) with wall k, inf where they miss."""
    ex, ez = sc.w_b[k] - sc.w_a[k]
    ax, az = sc.w_a[k, 0] - o[0], sc.w_a[k, 1] - o[2]
    den = dx * ez - dz * ex
    tt = (ax * ez - az * ex) / den
    ss = (ax * dz - az * dx) / den
    yy = o[1] + tt * dy
    ok = (ss >= 0) & (ss <= 1) & (tt > NEAR) & (yy <= 0) & (yy >= -sc.w_h[k])
    return np.where(ok, tt, np.inf)


def _hit_box(sc: Scene, k: int, o, dx, dy, dz, ex, ez):
    """Depth of the hit of rays (slices) with box k (slab test in its local frame), inf where they miss."""
    px, pz = o[0] - sc.b_c[k, 0], o[2] - sc.b_c[k, 1]
    ol = (px * ex[k, 0] + pz * ex[k, 1], o[1], px * ez[k, 0] + pz * ez[k, 1])
    dl = (dx * ex[k, 0] + dz * ex[k, 1], dy, dx * ez[k, 0] + dz * ez[k, 1])
    lo = (-sc.b_half[k, 0], -sc.b_y[k, 1], -sc.b_half[k, 1])
    hi = (sc.b_half[k, 0], -sc.b_y[k, 0], sc.b_half[k, 1])
    tn, tf = np.full(dx.shape, -np.inf), np.full(dx.shape, np.inf)
    for a in range(3):
        inv = 1.0 / np.where(np.abs(dl[a]) < 1e-12, 1e-12, dl[a])
        ta, tb = (lo[a] - ol[a]) * inv, (hi[a] - ol[a]) * inv
        tn, tf = np.maximum(tn, np.minimum(ta, tb)), np.minimum(tf, np.maximum(ta, tb))
    return np.where((tn <= tf) & (tn > NEAR), tn, np.inf)


def cast_rays(sc: Scene, o: np.ndarray, R: np.ndarray, Kg: np.ndarray, hs: int, ws: int):
    """First hits of the (hs, ws) ray grid of a camera at ``o`` (3,) with rotation R (cam -> S).

    Returns ``(t, kind, idx, d)``: depth z (hs, ws) (inf = no hit), primitive kind
    (0 none, 1 ground, 2 cylinder, 3 wall, 4 box), primitive index, ray directions (hs, ws, 3).
    Walls and boxes are visited nearest first and skipped when their rectangle is
    already covered by nearer hits.
    """
    d = _rays(Kg, hs, ws, R)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    t = np.full((hs, ws), np.inf)
    kind = np.zeros((hs, ws), np.int8)
    idx = np.zeros((hs, ws), np.int32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        wx, wz = o[0] - sc.cyl_c[0], o[2] - sc.cyl_c[1]
        A = dx * dx + dz * dz
        B = 2 * (wx * dx + wz * dz)
        disc = B * B - 4 * A * (wx * wx + wz * wz - sc.cyl_r ** 2)
        sq = np.sqrt(np.maximum(disc, 0.0))
        t1, t2 = (-B - sq) / (2 * A), (-B + sq) / (2 * A)
        tc = np.where(t1 > NEAR, t1, t2)
        y = o[1] + tc * dy
        hit = (disc >= 0) & (tc > NEAR) & (y <= 0) & (y >= -0.7 * sc.cyl_r)
        t[hit], kind[hit] = tc[hit], CYL
        tg = -o[1] / dy
        hit = (dy > 1e-9) & (tg > NEAR) & (tg < t)
        t[hit], kind[hit] = tg[hit], GROUND
        walls = np.flatnonzero(_inside_cylinder(sc))
        wo, wr, wzmin = _rects(_wall_corners(sc)[walls], o, R, Kg, hs, ws)
        bo, br, bzmin = _rects(_box_corners(sc), o, R, Kg, hs, ws)
        items = [(wzmin[j], WALL, walls[j], wr[j]) for j in wo] + [(bzmin[k], BOX, k, br[k]) for k in bo]
        items.sort(key=lambda it: (it[0], it[1], it[2]))
        ex, ez = sc.box_frames()
        for z0, kd, k, (r0, r1, c0, c1) in items:
            sl = (slice(r0, r1), slice(c0, c1))
            ts = t[sl]
            if ts.max() <= z0:
                continue  # everything in its rectangle is already nearer
            if kd == WALL:
                tt = _hit_wall(sc, k, o, dx[sl], dy[sl], dz[sl])
            else:
                tt = _hit_box(sc, k, o, dx[sl], dy[sl], dz[sl], ex, ez)
            hit = tt < ts
            ts[hit] = tt[hit]
            kind[sl][hit], idx[sl][hit] = kd, k
    return t, kind, idx, d


def gaussian_kernel(sigma: float) -> np.ndarray:
    """Normalised 1-D Gaussian taps (2r+1,), r = ceil(3 sigma); [1.] for sigma <= 0."""
    if sigma <= 0:
        return np.ones(1)
    r = int(np.ceil(3 * sigma))
    k = np.exp(-np.arange(-r, r + 1) ** 2 / (2 * sigma ** 2))
    return k / k.sum()


def _blur_valid(img: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Separable 'valid' convolution of (H, W, C) with taps k: -> (H - 2r, W - 2r, C)."""
    r = len(k) // 2
    if r == 0:
        return img
    rows = sum(k[j] * img[j:img.shape[0] - 2 * r + j] for j in range(len(k)))
    return sum(k[j] * rows[:, j:img.shape[1] - 2 * r + j] for j in range(len(k))).astype(np.float32)


def render_view(sc: Scene, T_scene_cam: np.ndarray, K: np.ndarray, width: int, height: int,
                supersample: int = 2, mip_bias: float = 0.0, psf_sigma: float = 0.0):
    """Render one camera: -> (rgb (H, W, 3) float32 in [0, 1], depth (H, W) float32 metres, 0 = no hit).

    ``T_scene_cam`` (4, 4) maps camera points into the scene frame; ``K`` (3, 3) is at
    (width, height). Depth is the camera z of the surface through the pixel centre.
    Colour: a pixel whose ``supersample^2`` sub-samples all hit the primitive seen at
    its centre is shaded once at the centre with a one-pixel texture footprint; any
    other (edge) pixel is the mean of its sub-samples (box filter). ``psf_sigma`` > 0
    (pixels) then convolves the image with a Gaussian lens/demosaicing blur; the view is
    rendered with a margin of 3 sigma so the border pixels are blurred with what the
    camera would see beyond the border, not with padding.
    """
    k = gaussian_kernel(psf_sigma)
    r = len(k) // 2
    if r:
        Km = np.asarray(K, np.float64).copy()
        Km[0, 2] += r
        Km[1, 2] += r
        rgb, depth = _render_box(sc, T_scene_cam, Km, width + 2 * r, height + 2 * r, supersample, mip_bias)
        return np.clip(_blur_valid(rgb, k), 0.0, 1.0), np.ascontiguousarray(depth[r:-r, r:-r])
    return _render_box(sc, T_scene_cam, K, width, height, supersample, mip_bias)


def _render_box(sc: Scene, T_scene_cam, K, width, height, supersample, mip_bias):
    """:func:`render_view` without the lens blur."""
    s = max(int(supersample), 1)
    T = np.asarray(T_scene_cam, np.float64)
    R, o = T[:3, :3], T[:3, 3]
    K = np.asarray(K, np.float64)
    H, W = height, width
    tc, kc, ic, dc = cast_rays(sc, o, R, K, H, W)
    depth = np.where(kc > 0, tc, 0.0).astype(np.float32)
    if s == 1:
        rgb = shade_samples(sc, o, tc.ravel(), kc.ravel(), ic.ravel(), dc.reshape(-1, 3), np.ones(H * W), mip_bias,
                             R, K)
        return np.clip(rgb.reshape(H, W, 3), 0.0, 1.0), depth
    ts, ks, is_, ds = cast_rays(sc, o, R, grid_intrinsics(K, s), H * s, W * s)
    key_c = kc.astype(np.int64) << 32 | ic
    key_s = (ks.astype(np.int64) << 32 | is_).reshape(H, s, W, s)
    uniform = (key_s == key_c[:, None, :, None]).all((1, 3)).ravel()
    edge_sub = np.repeat(np.repeat(~uniform.reshape(H, W), s, 0), s, 1).ravel()
    nc = int(uniform.sum())
    cat = lambda a, b: np.concatenate([a.reshape(len(uniform), *a.shape[2:])[uniform],  # noqa: E731
                                       b.reshape(len(edge_sub), *b.shape[2:])[edge_sub]])
    scale = np.concatenate([np.ones(nc), np.full(int(edge_sub.sum()), 1.0 / s)])
    col = shade_samples(sc, o, cat(tc, ts), cat(kc, ks), cat(ic, is_), cat(dc, ds), scale, mip_bias, R, K)
    sub = np.zeros((H * s * W * s, 3), np.float32)
    sub[edge_sub] = col[nc:]
    rgb = sub.reshape(H, s, W, s, 3).mean((1, 3)).reshape(-1, 3)
    rgb[uniform] = col[:nc]
    return np.clip(rgb.reshape(H, W, 3), 0.0, 1.0).astype(np.float32), depth
