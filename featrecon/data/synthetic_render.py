"""Ray caster and shader for the synthetic scenes of :mod:`featrecon.data.synthetic_scene`.

One view = one ray per colour sample (``s x s`` per pixel, box-filtered) plus one ray per
pixel centre for the ground-truth depth. Ray directions are ``R @ K^-1 [u, v, 1]`` with
z = 1 in the camera, so the ray parameter of a hit *is* its camera depth z. Primitives:
the ground plane, a far cylinder, vertical wall rectangles and yawed boxes; walls and
boxes are only tested inside the image rectangle their projection covers.

Anti-aliasing: each colour sample's footprint on the surface comes from ray differentials
(the hits of the rays one sample to the right and one below, on the tangent plane); textures
are looked up with it anisotropically (mip-mapped, several taps along its major axis) and
painted edges (lane markings, windows, skyline) are box-filtered with its extent along their
coordinate. An optional Gaussian lens blur (``psf_sigma`` pixels) is applied last.
"""
from __future__ import annotations

import numpy as np

from featrecon.data.synthetic_scene import Scene
from featrecon.data.synthetic_textures import box_coverage, hash01

__all__ = ["render_view", "cast_rays", "grid_intrinsics", "gaussian_kernel"]

_EDGE_WIDTH = 1.5  # painted-edge filter width in sample footprints (see _cov)
_MAX_STRETCH = 30.0  # footprint axes are capped at this many times the frontal footprint (grazing rays)
NEAR = 0.05  # metres: nearest hit accepted (and the clipping plane for culling)
_AMBIENT, _DIFFUSE = 0.55, 0.45
_NONE, _GROUND, _CYL, _WALL, _BOX = 0, 1, 2, 3, 4


def _cov(x, lo, hi, width):
    """Anti-aliased indicator of [lo, hi] for painted features (markings, windows, skyline).

    ``width``: the sample footprint's extent along x (see ``_width``); the box filter is
    ``_EDGE_WIDTH`` times that, about as soft as the texture filter, so painted edges are
    no sharper than the textures.
    """
    return box_coverage(x, lo, hi, _EDGE_WIDTH * width)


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


def _box_frames(sc: Scene):
    """Local axes of the boxes in the xz-plane: ex (right) and ez (forward), each (M, 2)."""
    cy, sy = np.cos(sc.b_yaw), np.sin(sc.b_yaw)
    return np.stack([cy, -sy], -1), np.stack([sy, cy], -1)


def _box_corners(sc: Scene):
    ex, ez = _box_frames(sc)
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
        t[hit], kind[hit] = tc[hit], _CYL
        tg = -o[1] / dy
        hit = (dy > 1e-9) & (tg > NEAR) & (tg < t)
        t[hit], kind[hit] = tg[hit], _GROUND
        walls = np.flatnonzero(_inside_cylinder(sc))
        wo, wr, wzmin = _rects(_wall_corners(sc)[walls], o, R, Kg, hs, ws)
        bo, br, bzmin = _rects(_box_corners(sc), o, R, Kg, hs, ws)
        items = [(wzmin[j], _WALL, walls[j], wr[j]) for j in wo] + [(bzmin[k], _BOX, k, br[k]) for k in bo]
        items.sort(key=lambda it: (it[0], it[1], it[2]))
        ex, ez = _box_frames(sc)
        for z0, kd, k, (r0, r1, c0, c1) in items:
            sl = (slice(r0, r1), slice(c0, c1))
            ts = t[sl]
            if ts.max() <= z0:
                continue  # everything in its rectangle is already nearer
            if kd == _WALL:
                tt = _hit_wall(sc, k, o, dx[sl], dy[sl], dz[sl])
            else:
                tt = _hit_box(sc, k, o, dx[sl], dy[sl], dz[sl], ex, ez)
            hit = tt < ts
            ts[hit] = tt[hit]
            kind[sl][hit], idx[sl][hit] = kd, k
    return t, kind, idx, d


def _shade(n: np.ndarray, sun: np.ndarray) -> np.ndarray:
    """Lambert factor for outward normals (N, 3) -> (N, 1)."""
    return (_AMBIENT + _DIFFUSE * np.maximum(n @ sun, 0.0))[:, None].astype(np.float32)


def _by_material(tex, names, mats, u, v, uv, bias):
    """Albedo factor (N, 3): texture ``mats[i]`` sampled at (u, v) with footprint steps uv, 1 where plain ("")."""
    out = np.ones((len(u), 3), np.float32)
    for name in set(names):
        if not name:
            continue
        sel = mats == names.index(name)
        if sel.any():
            out[sel] = tex[name].sample(u[sel], v[sel], uv[0][sel], uv[1][sel], bias)
    return out


def _surface_steps(o, P, n, d, step_u, step_v):
    """Ray differentials: (ju, jv) (N, 3), the move of the hit point P on its tangent plane
    (normal n (N, 3)) when the ray d (N, 3) moves by one sample in u (``step_u`` (N, 3)) or v.

    A sample's footprint on the surface is the parallelogram spanned by ju and jv; every
    texture lookup and painted edge below is filtered with it, so a surface is filtered in
    image space the same way from every viewpoint (what makes views of it warpable).
    """
    num = ((P - o) * n).sum(1)
    out = []
    for step in (step_u, step_v):
        d2 = d + step
        den = (d2 * n).sum(1)
        den = np.where(np.abs(den) < 1e-9, 1e-9, den)
        j = o + (num / den)[:, None] * d2 - P
        cap = _MAX_STRETCH * np.linalg.norm(step, axis=1) * np.abs(num) / np.maximum(np.abs((d * n).sum(1)), 1e-9)
        norm = np.linalg.norm(j, axis=1)
        out.append(j * np.minimum(1.0, cap / np.maximum(norm, 1e-12))[:, None])
    return out


def _width(cu, cv):
    """Box-filter width of a coordinate whose change per sample step is cu (along u) and cv (along v)."""
    return np.abs(cu) + np.abs(cv)


def _ground(sc, P, d, t, J, bias):
    ju, jv = J
    x, z = P[:, 0], P[:, 2]
    tex = sc.textures
    asph = tex["asphalt"].sample(x, z, ju[:, [0, 2]], jv[:, [0, 2]], bias)
    a, lat = sc.path.to_path_coords(x, z)
    steps = []
    for j in (ju, jv):
        a2, l2 = sc.path.to_path_coords(x + j[:, 0], z + j[:, 2])
        lim = 2 * np.linalg.norm(j, axis=1)  # a path-piece switch between the two points is not a gradient
        steps.append((np.clip(a2 - a, -lim, lim), np.clip(l2 - lat, -lim, lim)))
    (au, lu), (av, lv) = steps
    wa, wl = _width(au, av), _width(lu, lv)
    w, hw = sc.lane, 0.06
    am = np.mod(a, 9.0)
    dash = _cov(am, 0, 3, wa) + _cov(am, 9, 12, wa) + _cov(am, -9, -6, wa)
    mark = _cov(lat, -w / 2 - hw, -w / 2 + hw, wl) * dash
    mark += _cov(lat, w / 2 - hw, w / 2 + hw, wl) + _cov(lat, -1.5 * w - hw, -1.5 * w + hw, wl)
    mark = np.clip(mark, 0, 1)[:, None].astype(np.float32)
    park = 1 - 0.08 * (1 - _cov(lat, -1.5 * w, w / 2, wl))[:, None].astype(np.float32)
    road = asph * park * (1 - mark) + mark * np.float32(0.82) * (asph / 0.3) ** 0.25
    w_road = _cov(lat, sc.curb_l, sc.curb_r, wl)[:, None]
    w_curb = (_cov(lat, sc.curb_r, sc.curb_r + 0.2, wl)
              + _cov(lat, sc.curb_l - 0.2, sc.curb_l, wl))[:, None]
    w_side = np.clip(1 - w_road - w_curb, 0, 1)
    sel = w_side[:, 0] > 0
    side = np.zeros_like(asph)
    side[sel] = tex["pavers"].sample(a[sel], lat[sel], np.stack([au, lu], -1)[sel], np.stack([av, lv], -1)[sel],
                                     bias)
    col = w_road * road + w_curb * np.float32(0.62) + w_side * side
    return col * _shade(np.array([[0.0, -1.0, 0.0]]), sc.sun)


def _walls(sc, P, d, t, k, J, bias):
    a, e = sc.w_a[k], sc.w_b[k] - sc.w_a[k]
    e = e / np.linalg.norm(e, axis=1, keepdims=True)
    u = sc.w_u0[k] + (P[:, 0] - a[:, 0]) * e[:, 0] + (P[:, 2] - a[:, 1]) * e[:, 1]
    v = -P[:, 1]
    uv = [np.stack([j[:, 0] * e[:, 0] + j[:, 2] * e[:, 1], -j[:, 1]], -1) for j in J]  # (u, v) per step
    wu, wv = _width(uv[0][:, 0], uv[1][:, 0]), _width(uv[0][:, 1], uv[1][:, 1])
    n = sc.w_n[k]
    names = sorted(set(sc.w_mat))
    mats = np.array([names.index(m) for m in sc.w_mat])[k]
    col = sc.w_tint[k].astype(np.float32) * _by_material(sc.textures, names, mats, u, v, uv, bias)
    per, flo, ww, wh = sc.w_win[k].T
    has = per > 0
    if has.any():
        pe, fl = np.where(has, per, 1.0), np.where(has, flo, 1.0)
        cu, cv = np.mod(u, pe), np.mod(v, fl)
        y0 = 0.3 * fl
        top = _cov(v, 0.0, sc.w_h[k] - 0.6, wv) * has
        glass = _cov(cu, (pe - ww) / 2, (pe + ww) / 2, wu) * _cov(cv, y0, y0 + wh, wv) * top
        frame = _cov(cu, (pe - ww) / 2 - 0.08, (pe + ww) / 2 + 0.08, wu) \
            * _cov(cv, y0 - 0.08, y0 + wh + 0.08, wv) * top - glass
        hsh = hash01(sc.w_id[k], np.floor(u / pe), np.floor(v / fl))
        gcol = np.stack([0.10 + 0.15 * hsh, 0.13 + 0.15 * hsh, 0.18 + 0.15 * hsh], -1)
        lit = hsh > 0.93
        gcol[lit] = [0.9, 0.8, 0.5]
        g, f = glass[:, None].astype(np.float32), np.clip(frame, 0, 1)[:, None].astype(np.float32)
        col = col * (1 - g - f) + g * gcol.astype(np.float32) + f * np.float32(0.85)
    n3 = np.stack([n[:, 0], np.zeros(len(k)), n[:, 1]], -1)
    return col * _shade(n3, sc.sun)


def _box_geometry(sc, P, k):
    """Box hits: face (0 side x, 1 side z, 2 top), outward normal (N, 3), local coords (xl, zl, height v)
    and the local axes (ex, ez) (N, 2) each."""
    ex, ez = _box_frames(sc)
    ex, ez = ex[k], ez[k]
    px, pz = P[:, 0] - sc.b_c[k, 0], P[:, 2] - sc.b_c[k, 1]
    xl, zl = px * ex[:, 0] + pz * ex[:, 1], px * ez[:, 0] + pz * ez[:, 1]
    v = -P[:, 1]
    y1 = sc.b_y[k, 1]
    face = np.argmax(np.stack([np.abs(xl) - sc.b_half[k, 0], np.abs(zl) - sc.b_half[k, 1], v - y1], -1), -1)
    n = np.zeros((len(k), 3))
    n[:, [0, 2]] = np.where((face == 0)[:, None], np.sign(xl)[:, None] * ex, np.sign(zl)[:, None] * ez)
    n[face == 2] = [0.0, -1.0, 0.0]
    return face, n, (xl, zl, v), (ex, ez)


def _boxes(sc, P, d, t, k, J, bias):
    face, n, (xl, zl, v), (ex, ez) = _box_geometry(sc, P, k)
    fu = np.where(face == 0, zl, xl)
    fv = np.where(face == 2, zl, v)
    uv = []
    for j in J:
        jx, jz = j[:, 0] * ex[:, 0] + j[:, 2] * ex[:, 1], j[:, 0] * ez[:, 0] + j[:, 2] * ez[:, 1]
        uv.append(np.stack([np.where(face == 0, jz, jx), np.where(face == 2, jz, -j[:, 1])], -1))
    wu, wv = _width(uv[0][:, 0], uv[1][:, 0]), _width(J[0][:, 1], J[1][:, 1])  # v = -y
    names = sorted(set(sc.b_mat))
    mats = np.array([names.index(m) for m in sc.b_mat])[k]
    col = sc.b_tint[k].astype(np.float32) * _by_material(sc.textures, names, mats, fu, fv, uv, bias)
    glass = sc.b_glass[k] & (face != 2)
    if glass.any():
        y0, y1 = sc.b_y[k, 0], sc.b_y[k, 1]
        half = np.where(face == 0, sc.b_half[k, 1], sc.b_half[k, 0])
        g = _cov(fu, -half + 0.12, half - 0.12, wu) * _cov(v, y0 + 0.04, y1 - 0.06, wv) * glass
        g = g[:, None].astype(np.float32)
        col = col * (1 - g) + g * np.array([0.09, 0.11, 0.14], np.float32)
    return col * _shade(n, sc.sun)


def _cylinder(sc, P, d, t, J, bias):
    rx, rz = P[:, 0] - sc.cyl_c[0], P[:, 2] - sc.cyl_c[1]
    phi = np.arctan2(rx, rz)
    u, v = phi * sc.cyl_r, -P[:, 1]
    r2 = np.maximum(rx * rx + rz * rz, 1e-12)
    uv = [np.stack([sc.cyl_r * (rz * j[:, 0] - rx * j[:, 2]) / r2, -j[:, 1]], -1) for j in J]
    wv = _width(uv[0][:, 1], uv[1][:, 1])
    q = len(sc.skyline)
    sky_h = sc.skyline[((phi + np.pi) / (2 * np.pi) * q).astype(np.int64) % q]
    w = _cov(v, sky_h, 1e9, wv)[:, None].astype(np.float32)
    city = np.array([0.42, 0.47, 0.55], np.float32) * sc.textures["haze"].sample(u, v, *uv, bias)
    el = np.clip(v / (0.35 * sc.cyl_r), 0, 1)[:, None].astype(np.float32)
    sky = (1 - el) * np.array([0.78, 0.84, 0.93], np.float32) + el * np.array([0.36, 0.55, 0.86], np.float32)
    cloud = sc.textures["clouds"].sample(u, v, *uv, bias)[:, :1]
    sky = sky * (1 - cloud) + cloud * np.float32(0.96)
    return w * sky + (1 - w) * city


def _normals(sc: Scene, kind: int, P, idx):
    """Surface normals (N, 3) of hits of one primitive kind (any sign: only the tangent plane is used)."""
    if kind == _GROUND:
        return np.broadcast_to(np.array([0.0, 1.0, 0.0]), P.shape)
    if kind == _CYL:
        return np.stack([P[:, 0] - sc.cyl_c[0], np.zeros(len(P)), P[:, 2] - sc.cyl_c[1]], -1)
    if kind == _WALL:
        n = sc.w_n[idx]
        return np.stack([n[:, 0], np.zeros(len(P)), n[:, 1]], -1)
    return _box_geometry(sc, P, idx)[1]


def _shade_samples(sc: Scene, o, t, kind, idx, d, scale, bias, R, K):
    """Colours (N, 3) of N samples with hits (t, kind, idx), directions d (N, 3); each sample covers
    ``scale`` (N,) pixels of the camera (R cam -> scene, K) along u and v."""
    rgb = np.zeros((t.size, 3), np.float32)
    rgb[kind == _NONE] = [0.36, 0.55, 0.86]
    for k, fn in ((_GROUND, _ground), (_CYL, _cylinder), (_WALL, _walls), (_BOX, _boxes)):
        m = np.flatnonzero(kind == k)
        if m.size == 0:
            continue
        P = o + t[m, None] * d[m]
        steps = [scale[m, None] * (R[:, c] / K[c, c])[None] for c in (0, 1)]
        J = _surface_steps(o, P, _normals(sc, k, P, idx[m]), d[m], *steps)
        if k in (_WALL, _BOX):
            rgb[m] = fn(sc, P, d[m], t[m], idx[m], J, bias)
        else:
            rgb[m] = fn(sc, P, d[m], t[m], J, bias)
    return rgb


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
        rgb = _shade_samples(sc, o, tc.ravel(), kc.ravel(), ic.ravel(), dc.reshape(-1, 3), np.ones(H * W), mip_bias,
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
    col = _shade_samples(sc, o, cat(tc, ts), cat(kc, ks), cat(ic, is_), cat(dc, ds), scale, mip_bias, R, K)
    sub = np.zeros((H * s * W * s, 3), np.float32)
    sub[edge_sub] = col[nc:]
    rgb = sub.reshape(H, s, W, s, 3).mean((1, 3)).reshape(-1, 3)
    rgb[uniform] = col[:nc]
    return np.clip(rgb.reshape(H, W, 3), 0.0, 1.0).astype(np.float32), depth
