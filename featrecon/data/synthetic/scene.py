"""Procedural driving scene for the synthetic stereo renderer (:mod:`featrecon.data.synthetic`).

Scene frame S (metres): x right, y DOWN, z forward at the start of the road; the ground
is the plane ``y = 0`` and the camera drives at ``y = -camera_height``. The road is a
path of straight pieces and circular arcs (heading continuous); every structure is
placed in path coordinates ``(a, l)`` = (arc length, lateral offset, + = right of the
driving direction). Everything is static and every texture is a function of surface
coordinates, so all views of a sequence agree (view synthesis is exact up to sampling).

Road cross-section (l): our lane ``[-w/2, w/2]`` (camera at l = 0), the opposite lane
``[-3w/2, -w/2]`` (dashed centre line at ``-w/2``, solid edge lines), parking strips,
a 0.2 m curb band, sidewalks, then building facades, and a back row of buildings
behind gaps. A far cylinder (skyline + sky, radius <= ~245 m for ~100-frame sequences)
closes the view, so every pixel has a finite, storable depth.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from featrecon.data.synthetic.textures import make_textures

__all__ = ["SynthConfig", "RoadPath", "Scene", "build_scene", "NONE", "GROUND", "CYL", "WALL", "BOX"]

NONE, GROUND, CYL, WALL, BOX = 0, 1, 2, 3, 4  # primitive kinds of a ray hit (see render.cast_rays)


@dataclass(frozen=True)
class SynthConfig:
    """Renderer knobs. Photometric nuisances are ON by default; ``clean=True`` turns them all off."""

    clean: bool = False  # master switch: no exposure change, no sensor noise, no vignetting
    exposure: bool = True  # per-image gain, independent for left and right of the same frame
    exposure_sigma: float = 0.08  # std of the per-image log gain
    exposure_drift: float = 0.15  # amplitude of a slow log-gain drift along a sequence
    noise: bool = True  # sensor noise (read + shot noise), added before 8-bit quantisation
    noise_sigma: float = 0.006  # read-noise std (intensity units, image in [0, 1])
    shot_noise: float = 0.012  # shot-noise std at intensity 1 (std = shot_noise * sqrt(I))
    vignetting: bool = True  # radial fall-off 1 - s * r^2 (r = 1 at the image corner)
    vignetting_strength: float = 0.3  # s above
    textureless_fraction: float = 0.25  # share of walls and boxes painted in one plain colour
    car_density: float = 0.55  # probability of a parked car per 6.5 m parking slot
    camera_height: float = 1.65  # metres above the road
    baseline: float = 0.54  # right camera sits at +baseline along the left camera's x
    speed_min: float = 0.5  # metres per frame (10 Hz), lower clip of the speed profile
    speed_max: float = 1.5  # metres per frame, upper clip
    max_heading_deg: float = 60.0  # road heading stays within +-this of the start heading
    turn_radius_min: float = 40.0  # metres; each curve's radius is uniform in [min, max]
    turn_radius_max: float = 90.0
    straight_min: float = 40.0  # metres; length of a straight piece between curves, uniform in [min, max]
    straight_max: float = 120.0
    camera_shake: float = 1.0  # scale of pitch/roll/heave oscillations (0 = perfectly level)
    frame_rate: float = 10.0  # Hz; times.txt steps by 1 / frame_rate
    supersample: int = 2  # s x s colour samples per pixel (box filter); depth at pixel centres
    mip_bias: float = 0.0  # texture mip-level bias (+1 = twice as blurry)
    psf_sigma: float = 0.8  # lens/demosaicing blur: Gaussian std in pixels (0 = box-filtered pixels only)

    @property
    def use_exposure(self) -> bool:
        return self.exposure and not self.clean

    @property
    def use_noise(self) -> bool:
        return self.noise and not self.clean

    @property
    def use_vignetting(self) -> bool:
        return self.vignetting and not self.clean


# ----------------------------------------------------------------------------- road path

@dataclass
class RoadPath:
    """Piecewise straight/arc path in the xz-plane; heading psi: forward = (sin psi, cos psi)."""

    s0: np.ndarray  # (P,) start arc length of each piece
    length: np.ndarray  # (P,)
    kappa: np.ndarray  # (P,) curvature (0 = straight, > 0 turns right)
    p0: np.ndarray  # (P, 2) start position (x, z)
    psi0: np.ndarray  # (P,) start heading

    @classmethod
    def generate(cls, rng, total: float, start: float, max_heading: float,
                 radius=(SynthConfig.turn_radius_min, SynthConfig.turn_radius_max),
                 straight_len=(SynthConfig.straight_min, SynthConfig.straight_max)) -> "RoadPath":
        s0, ln, ka, p0, psi0 = [], [], [], [], []
        s, p, psi, straight = start, np.zeros(2), 0.0, True
        p = np.array([0.0, start])  # the first piece is straight along +z through the origin
        while s < total:
            if straight:
                L, k = (rng.uniform(*straight_len) if s0 else -start + rng.uniform(15, 70)), 0.0
            else:
                for _ in range(20):
                    target = rng.uniform(-max_heading, max_heading)
                    if abs(target - psi) > np.radians(15):
                        break
                R = rng.uniform(*radius)
                k, L = np.sign(target - psi) / R, abs(target - psi) * R
            s0.append(s), ln.append(L), ka.append(k), p0.append(p.copy()), psi0.append(psi)
            p, psi = cls._advance(p, psi, k, L)
            s, straight = s + L, not straight
        ln[-1] = np.inf if ka[-1] == 0 else ln[-1]
        if ka[-1] != 0:  # always end with an infinite straight
            s0.append(s), ln.append(np.inf), ka.append(0.0), p0.append(p.copy()), psi0.append(psi)
        return cls(np.array(s0), np.array(ln), np.array(ka), np.array(p0), np.array(psi0))

    @staticmethod
    def _advance(p, psi, k, L):
        if k == 0:
            return p + L * np.array([np.sin(psi), np.cos(psi)]), psi
        psi1 = psi + k * L
        return p + np.array([np.cos(psi) - np.cos(psi1), np.sin(psi1) - np.sin(psi)]) / k, psi1

    def pose_at(self, s):
        """Arc length (N,) -> positions (N, 2) (x, z) and headings (N,)."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        i = np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, len(self.s0) - 1)
        ds, k, psi0, p0 = s - self.s0[i], self.kappa[i], self.psi0[i], self.p0[i]
        psi = psi0 + k * ds
        safe = np.where(k == 0, 1.0, k)
        x = np.where(k == 0, p0[:, 0] + ds * np.sin(psi0), p0[:, 0] + (np.cos(psi0) - np.cos(psi)) / safe)
        z = np.where(k == 0, p0[:, 1] + ds * np.cos(psi0), p0[:, 1] + (np.sin(psi) - np.sin(psi0)) / safe)
        return np.stack([x, z], -1), psi

    def offset_point(self, s, lateral):
        """Points at arc length s (N,) and lateral offset (N,) or scalar -> (N, 2)."""
        p, psi = self.pose_at(s)
        return p + np.asarray(lateral)[..., None] * np.stack([np.cos(psi), -np.sin(psi)], -1)

    def on_arc(self, a: float, b: float) -> bool:
        """True when the arc-length interval [a, b] touches a curved piece."""
        end = self.s0 + np.where(np.isfinite(self.length), self.length, 1e12)
        return bool(np.any((self.kappa != 0) & (self.s0 < b) & (end > a)))

    def to_path_coords(self, x: np.ndarray, z: np.ndarray):
        """Ground points (N,) -> (arc length a, lateral l): the nearest piece whose range covers them."""
        best_score = np.full(x.shape, np.inf)
        a_out, l_out = np.zeros_like(x), np.zeros_like(x)
        for i in range(len(self.s0)):
            k, s0, L, psi0 = self.kappa[i], self.s0[i], self.length[i], self.psi0[i]
            wx, wz = x - self.p0[i, 0], z - self.p0[i, 1]
            if k == 0:
                a = wx * np.sin(psi0) + wz * np.cos(psi0)
                lat = wx * np.cos(psi0) - wz * np.sin(psi0)
            else:
                cx, cz = np.cos(psi0) / k, -np.sin(psi0) / k  # centre - p0 = n0 / k
                ux, uz = wx - cx, wz - cz
                sg = np.sign(k)
                lat = 1.0 / k - sg * np.hypot(ux, uz)
                psi_mid = psi0 + 0.5 * k * L
                psi = np.arctan2(sg * uz, -sg * ux)
                a = (psi_mid - psi0 + (psi - psi_mid + np.pi) % (2 * np.pi) - np.pi) / k
            lo = -np.inf if i == 0 else 0.0
            out = np.maximum(lo - a, 0.0) + np.maximum(a - L, 0.0)
            score = np.abs(lat) + 1000.0 * out
            take = score < best_score
            best_score = np.where(take, score, best_score)
            a_out, l_out = np.where(take, a + s0, a_out), np.where(take, lat, l_out)
        return a_out, l_out


# ----------------------------------------------------------------------------- the scene

def _zeros(*shape, dtype=float):
    return field(default_factory=lambda: np.zeros(shape, dtype))


@dataclass
class Scene:
    """Static geometry + materials of one sequence (scene frame S). Array shapes in comments."""

    path: RoadPath
    lane: float  # lane width w
    curb_r: float  # lateral position of the right curb (> 0)
    curb_l: float  # lateral position of the left curb (< 0)
    textures: dict
    sun: np.ndarray  # (3,) unit vector towards the sun, S frame (y < 0 = above)
    # walls: vertical rectangles over segment a->b (xz), from the ground to height ``w_h``
    w_a: np.ndarray = _zeros(0, 2)  # (N, 2)
    w_b: np.ndarray = _zeros(0, 2)  # (N, 2)
    w_h: np.ndarray = _zeros(0)  # (N,) height, m
    w_u0: np.ndarray = _zeros(0)  # (N,) texture u at a, m
    w_n: np.ndarray = _zeros(0, 2)  # (N, 2) outward normal (xz)
    w_mat: list = field(default_factory=list)  # (N,) material name or "" (plain)
    w_tint: np.ndarray = _zeros(0, 3)  # (N, 3)
    w_win: np.ndarray = _zeros(0, 4)  # (N, 4) period, floor, w, h; 0 = none
    w_id: np.ndarray = _zeros(0, dtype=np.int64)  # (N,) building id (hash key)
    # boxes: yawed boxes, local x = right, z = forward; heights above ground y0 < y1
    b_c: np.ndarray = _zeros(0, 2)  # (M, 2) centre (x, z)
    b_yaw: np.ndarray = _zeros(0)  # (M,)
    b_half: np.ndarray = _zeros(0, 2)  # (M, 2) half sizes (x, z)
    b_y: np.ndarray = _zeros(0, 2)  # (M, 2) bottom, top height
    b_mat: list = field(default_factory=list)  # (M,)
    b_tint: np.ndarray = _zeros(0, 3)  # (M, 3)
    b_glass: np.ndarray = _zeros(0, dtype=bool)  # (M,) car cabin
    # far background cylinder
    cyl_c: np.ndarray = _zeros(2)
    cyl_r: float = 200.0
    skyline: np.ndarray = _zeros(1)  # (Q,) skyline heights per azimuth bin

    def add_wall(self, a, b, h, u0, n, mat, tint, win, bid):
        self.w_a = np.vstack([self.w_a, a]); self.w_b = np.vstack([self.w_b, b])  # noqa: E702
        self.w_h = np.append(self.w_h, h); self.w_u0 = np.append(self.w_u0, u0)  # noqa: E702
        self.w_n = np.vstack([self.w_n, n]); self.w_mat.append(mat)  # noqa: E702
        self.w_tint = np.vstack([self.w_tint, tint]); self.w_win = np.vstack([self.w_win, win])  # noqa: E702
        self.w_id = np.append(self.w_id, bid)

    def add_box(self, c, yaw, half, y, mat, tint, glass=False):
        self.b_c = np.vstack([self.b_c, c]); self.b_yaw = np.append(self.b_yaw, yaw)  # noqa: E702
        self.b_half = np.vstack([self.b_half, half]); self.b_y = np.vstack([self.b_y, y])  # noqa: E702
        self.b_mat.append(mat); self.b_tint = np.vstack([self.b_tint, tint])  # noqa: E702
        self.b_glass = np.append(self.b_glass, glass)

    def box_frames(self):
        """Local axes of the boxes in the xz-plane: ex (right) and ez (forward), each (M, 2)."""
        cy, sy = np.cos(self.b_yaw), np.sin(self.b_yaw)
        return np.stack([cy, -sy], -1), np.stack([sy, cy], -1)


_WALL_MATS = ("brick", "plaster", "plaster", "concrete")
_BOX_MATS = ("wood", "concrete", "paint")


def _facade(scene: Scene, rng, cfg: SynthConfig, side: int, sa: float, sb: float, lat: float, depth: float,
            height: float, bid: int, windows: bool) -> None:
    """One building block: facade polyline at |l| = lat between sa and sb, plus two side walls."""
    plain = rng.random() < cfg.textureless_fraction
    mat = "" if plain else _WALL_MATS[rng.integers(len(_WALL_MATS))]
    if mat == "brick":
        tint = rng.uniform(0.85, 1.1, 3)  # the brick texture carries its own colour
    else:
        tint = rng.uniform(0.3, 0.95, 3) * (0.6 + 0.4 * rng.random()) if plain else rng.uniform(0.55, 1.0, 3)
    per = rng.uniform(2.4, 4.0)
    floor = rng.uniform(2.8, 3.5)
    win = np.array([per, floor, per * rng.uniform(0.35, 0.6), floor * rng.uniform(0.4, 0.6)]) \
        if windows and not plain else np.zeros(4)
    n_pts = int(np.ceil((sb - sa) / 4.0)) + 1 if scene.path.on_arc(sa, sb) else 2
    s = np.linspace(sa, sb, n_pts)
    front = scene.path.offset_point(s, side * lat)
    u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(front, axis=0), axis=1))])
    for i in range(n_pts - 1):
        e = front[i + 1] - front[i]
        nrm = -side * np.array([e[1], -e[0]]) / (np.linalg.norm(e) + 1e-12)
        scene.add_wall(front[i], front[i + 1], height, u[i], nrm, mat, tint, win, bid)
    for s_end, sign in ((sa, -1.0), (sb, 1.0)):
        pa = scene.path.offset_point([s_end], side * lat)[0]
        pb = scene.path.offset_point([s_end], side * (lat + depth))[0]
        _, psi = scene.path.pose_at([s_end])
        nrm = sign * np.array([np.sin(psi[0]), np.cos(psi[0])])
        scene.add_wall(pa, pb, height, 0.0, nrm, mat, tint, np.zeros(4), bid)


def _car(scene: Scene, rng, cfg: SynthConfig, s: float, lat: float, yaw_extra: float) -> None:
    c = scene.path.offset_point([s], lat)[0]
    _, psi = scene.path.pose_at([s])
    yaw = psi[0] + yaw_extra + np.radians(rng.normal(0, 3))
    L, W = rng.uniform(3.8, 4.8), rng.uniform(1.65, 1.9)
    plain = rng.random() < cfg.textureless_fraction
    paint = rng.uniform(0.05, 0.9, 3) if rng.random() < 0.7 else np.full(3, rng.uniform(0.1, 0.9))
    mat = "" if plain else "paint"
    scene.add_box(c, yaw, (W / 2, L / 2), (0.25, 0.95), mat, paint)
    off = np.array([np.sin(yaw), np.cos(yaw)]) * (-0.08 * L)
    scene.add_box(c + off, yaw, (0.45 * W, 0.27 * L), (0.95, 1.45), mat, paint, glass=True)


def build_scene(rng, frames_length: float, cfg: SynthConfig) -> Scene:
    """Generate one sequence's scene; ``frames_length`` = arc length the camera drives (m)."""
    total = frames_length + 350.0
    path = RoadPath.generate(rng, total, -120.0, np.radians(cfg.max_heading_deg),
                             (cfg.turn_radius_min, cfg.turn_radius_max), (cfg.straight_min, cfg.straight_max))
    lane = rng.uniform(3.2, 3.8)
    park = rng.uniform(2.0, 2.5)
    curb_r, curb_l = lane / 2 + park, -1.5 * lane - park
    az, el = rng.uniform(0, 2 * np.pi), rng.uniform(np.radians(25), np.radians(60))
    sun = np.array([np.cos(el) * np.sin(az), -np.sin(el), np.cos(el) * np.cos(az)])
    scene = Scene(path, lane, curb_r, curb_l, make_textures(rng), sun)
    bid = 0
    for side, curb in ((1, curb_r), (-1, -curb_l)):
        walk = rng.uniform(1.8, 4.5)
        s = -110.0
        while s < total:
            if rng.random() < 0.45:
                s += rng.uniform(2.5, 9.0)
            length = rng.uniform(8.0, 30.0)
            bid += 1
            _facade(scene, rng, cfg, side, s, s + length, curb + walk + rng.uniform(0, 1.5), rng.uniform(8, 14),
                    rng.uniform(5.0, 20.0), bid, rng.random() < 0.85)
            s += length
        s = -110.0
        while s < total:  # back row: closes the gaps between buildings
            length = rng.uniform(20.0, 60.0)
            bid += 1
            _facade(scene, rng, cfg, side, s, s + length, curb + walk + rng.uniform(17, 22), 6.0,
                    rng.uniform(10.0, 28.0), bid, True)
            s += length
        for s_car in np.arange(-60.0, total, 6.5):  # parked cars, poles, street furniture
            if rng.random() < cfg.car_density:
                lat = side * (curb - park / 2 + rng.normal(0, 0.1))
                _car(scene, rng, cfg, s_car + rng.uniform(-0.8, 0.8), lat, 0.0)
        s = -60.0 + rng.uniform(0, 20)
        while s < total:
            c = path.offset_point([s], side * (curb + 0.45))[0]
            _, psi = path.pose_at([s])
            scene.add_box(c, psi[0], (0.09, 0.09), (0.0, rng.uniform(4.0, 7.0)), "", np.full(3, rng.uniform(0.2, 0.6)))
            if rng.random() < 0.5:
                c = path.offset_point([s + rng.uniform(3, 8)], side * (curb + walk - 0.7))[0]
                size = rng.uniform(0.4, 1.2, 2)
                plain = rng.random() < cfg.textureless_fraction
                mat = "" if plain else _BOX_MATS[rng.integers(len(_BOX_MATS))]
                scene.add_box(c, psi[0] + rng.uniform(-0.5, 0.5), size, (0.0, rng.uniform(0.6, 2.2)), mat,
                              rng.uniform(0.3, 1.0, 3))
            s += rng.uniform(15.0, 30.0)
    for s_car in np.arange(20.0, total, 20.0):  # a few cars waiting in the opposite lane
        if rng.random() < 0.2:
            _car(scene, rng, cfg, s_car, -lane + rng.normal(0, 0.15), np.pi)
    pts, _ = path.pose_at(np.linspace(0.0, frames_length, 64))
    lo, hi = pts.min(0), pts.max(0)
    scene.cyl_c = (lo + hi) / 2
    scene.cyl_r = float(np.max(np.linalg.norm(pts - scene.cyl_c, axis=1)) + 120.0)
    q = 720
    blocks = np.repeat(rng.uniform(0.02, 0.16, q // 6), 6) * rng.uniform(0.6, 1.0, q)
    scene.skyline = (blocks * scene.cyl_r * 0.6).astype(np.float64)
    return scene
