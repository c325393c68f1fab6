"""Surface shading of the synthetic scenes: albedo, painted features, Lambert light.

Called by :func:`featrecon.data.synthetic.render.render_view` with the hits of the colour
samples. Anti-aliasing: each sample's footprint on the surface comes from ray differentials
(the hits of the rays one sample to the right and one below, on the tangent plane,
:func:`_surface_steps`); textures are looked up with it anisotropically (mip-mapped,
several taps along its major axis) and painted edges (lane markings, windows, skyline) are
box-filtered with its extent along their coordinate.
"""
from __future__ import annotations

import numpy as np

from featrecon.data.synthetic.scene import BOX, CYL, GROUND, NONE, WALL, Scene
from featrecon.data.synthetic.textures import box_coverage, hash01

__all__ = ["shade_samples"]

_EDGE_WIDTH = 1.5  # painted-edge filter width in sample footprints (see _cov)
_MAX_STRETCH = 30.0  # footprint axes are capped at this many times the frontal footprint (grazing rays)
_AMBIENT, _DIFFUSE = 0.55, 0.45


def _cov(x, lo, hi, width):
    """Anti-aliased indicator of [lo, hi] for painted features (markings, windows, skyline).

    ``width``: the sample footprint's extent along x (see ``_width``); the box filter is
    ``_EDGE_WIDTH`` times that, about as soft as the texture filter, so painted edges are
    no sharper than the textures.
    """
    return box_coverage(x, lo, hi, _EDGE_WIDTH * width)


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
    ex, ez = sc.box_frames()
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
    if kind == GROUND:
        return np.broadcast_to(np.array([0.0, 1.0, 0.0]), P.shape)
    if kind == CYL:
        return np.stack([P[:, 0] - sc.cyl_c[0], np.zeros(len(P)), P[:, 2] - sc.cyl_c[1]], -1)
    if kind == WALL:
        n = sc.w_n[idx]
        return np.stack([n[:, 0], np.zeros(len(P)), n[:, 1]], -1)
    return _box_geometry(sc, P, idx)[1]


def shade_samples(sc: Scene, o, t, kind, idx, d, scale, bias, R, K):
    """Colours (N, 3) of N samples with hits (t, kind, idx), directions d (N, 3); each sample covers
    ``scale`` (N,) pixels of the camera (R cam -> scene, K) along u and v."""
    rgb = np.zeros((t.size, 3), np.float32)
    rgb[kind == NONE] = [0.36, 0.55, 0.86]
    for k, fn in ((GROUND, _ground), (CYL, _cylinder), (WALL, _walls), (BOX, _boxes)):
        m = np.flatnonzero(kind == k)
        if m.size == 0:
            continue
        P = o + t[m, None] * d[m]
        steps = [scale[m, None] * (R[:, c] / K[c, c])[None] for c in (0, 1)]
        J = _surface_steps(o, P, _normals(sc, k, P, idx[m]), d[m], *steps)
        if k in (WALL, BOX):
            rgb[m] = fn(sc, P, d[m], t[m], idx[m], J, bias)
        else:
            rgb[m] = fn(sc, P, d[m], t[m], J, bias)
    return rgb
