"""Procedural, tileable surface textures for the synthetic scenes, and small shading helpers.

Textures are albedo images in surface coordinates (metres x texels_per_m), mip-mapped
and sampled with the (anisotropic) footprint of one image sample, so a surface looks the
same from every view up to resolution. Noise is FFT-filtered white noise (tileable).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Texture", "make_textures", "hash01", "box_coverage"]

MAX_TAPS = 2  # anisotropic filtering: most trilinear taps along a footprint's major axis (4 or 8 warp
# no better in the renderer/warper agreement test and render about 1.7x slower)


def hash01(*keys) -> np.ndarray:
    """Deterministic hash of integer arrays (broadcast) -> float32 in [0, 1)."""
    h = np.full(np.broadcast(*keys).shape, 2166136261, dtype=np.uint32)
    for k in keys:
        h = (h ^ np.asarray(k).astype(np.int64).astype(np.uint32)) * np.uint32(16777619)
        h ^= h >> np.uint32(13)
    h = (h ^ (h >> np.uint32(16))) * np.uint32(0x45D9F3B)
    h ^= h >> np.uint32(16)
    return (h >> np.uint32(8)).astype(np.float32) / np.float32(1 << 24)


def box_coverage(x, lo, hi, fw):
    """Fraction of the footprint ``[x - fw/2, x + fw/2]`` inside ``[lo, hi]`` (box-filtered step)."""
    fw = np.maximum(fw, 1e-6)
    return np.clip((np.minimum(x + fw / 2, hi) - np.maximum(x - fw / 2, lo)) / fw, 0.0, 1.0)


def _noise_tile(rng, n: int, beta: float) -> np.ndarray:
    """Tileable 1/f^beta noise (n, n) float32, zero mean, unit std (FFT-filtered white noise)."""
    f = np.fft.fftfreq(n)
    fr = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    amp = np.maximum(fr, 1.0 / n) ** (-beta / 2)
    amp[0, 0] = 0.0
    img = np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal((n, n))) * amp))
    return ((img - img.mean()) / (img.std() + 1e-12)).astype(np.float32)


@dataclass
class Texture:
    """A tileable albedo texture with its mip pyramid packed into one flat (sum n_L^2, 3) array."""

    size: int  # n (power of two): level L is (n >> L) square
    texels_per_m: float
    flat: np.ndarray  # (sum_L (n>>L)^2, 3) float32
    offsets: np.ndarray  # (levels,) int64 start of each level in ``flat``

    @classmethod
    def from_image(cls, img: np.ndarray, texels_per_m: float) -> "Texture":
        n = img.shape[0]
        levels, cur = [], img.astype(np.float32)
        while True:
            levels.append(cur)
            if cur.shape[0] == 1:
                break
            cur = cur.reshape(cur.shape[0] // 2, 2, cur.shape[1] // 2, 2, 3).mean((1, 3))
        offs = np.cumsum([0] + [lv.shape[0] ** 2 for lv in levels[:-1]]).astype(np.int64)
        return cls(n, float(texels_per_m), np.concatenate([lv.reshape(-1, 3) for lv in levels]), offs)

    def sample(self, u: np.ndarray, v: np.ndarray, ju: np.ndarray, jv: np.ndarray, bias: float = 0.0) -> np.ndarray:
        """Anisotropic trilinear sample at surface coords (u, v) (N,) metres -> (N, 3).

        The footprint is the parallelogram spanned by ju and jv (N, 2), metres in (u, v)
        (a sample's step along image u and v, see ``_surface_steps``). As GPUs do it:
        up to ``MAX_TAPS`` trilinear taps spread along the major axis, each at the mip level
        of the minor width (area / major length), so the texture is neither aliased along
        the view direction nor blurred across it at grazing angles.
        """
        a, b = ju * self.texels_per_m, jv * self.texels_per_m
        la, lb = np.hypot(a[:, 0], a[:, 1]), np.hypot(b[:, 0], b[:, 1])
        major = np.where((la >= lb)[:, None], a, b)
        lmaj = np.maximum(la, lb)
        minor = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) / np.maximum(lmaj, 1e-12)
        minor = np.maximum(minor, lmaj / MAX_TAPS)
        taps = np.clip(np.ceil(lmaj / np.maximum(minor, 1e-12) - 1e-6), 1, MAX_TAPS).astype(np.int64)
        top = len(self.offsets) - 1
        lev = np.clip(np.log2(np.maximum(minor, 1e-6)) + bias, 0.0, top)
        x, y = u * self.texels_per_m, v * self.texels_per_m
        out = np.zeros((len(u), 3), np.float32)
        for k in range(int(taps.max(initial=1))):
            sel = np.flatnonzero(taps > k)
            off = ((k + 0.5) / taps[sel] - 0.5)[:, None] * major[sel]
            out[sel] += self._trilinear(x[sel] + off[:, 0], y[sel] + off[:, 1], lev[sel])
        return out / taps[:, None].astype(np.float32)

    def _trilinear(self, x, y, lev):
        top = len(self.offsets) - 1
        l0 = np.minimum(lev.astype(np.int64), top)
        w = (lev - l0).astype(np.float32)
        c = self._bilinear(x, y, l0)
        mix = np.flatnonzero((w > 0) & (l0 < top))  # magnified (level 0) and coarsest samples need one level
        if mix.size:
            c1 = self._bilinear(x[mix], y[mix], l0[mix] + 1)
            c[mix] += w[mix, None] * (c1 - c[mix])
        return c

    def _bilinear(self, x, y, lev):
        n = self.size >> lev
        sc = 1.0 / (1 << lev)
        xs, ys = x * sc - 0.5, y * sc - 0.5
        x0, y0 = np.floor(xs), np.floor(ys)
        fx = (xs - x0).astype(np.float32)[:, None]
        fy = (ys - y0).astype(np.float32)[:, None]
        m = n - 1
        i0, j0 = x0.astype(np.int64) & m, y0.astype(np.int64) & m
        i1, j1 = (i0 + 1) & m, (j0 + 1) & m
        base = self.offsets[lev]
        f = self.flat
        a, b = f[base + j0 * n + i0], f[base + j0 * n + i1]
        c, d = f[base + j1 * n + i0], f[base + j1 * n + i1]
        top = a + fx * (b - a)
        return top + fy * (c + fx * (d - c) - top)


def make_textures(rng) -> dict:
    """Material name -> Texture; colours are albedo, multiplied by a per-object tint.

    Noise layers have the 1/f^2 power spectrum of natural images and little white noise:
    texel-scale energy is exactly what a warp from a farther view cannot reproduce.
    """
    t = {}
    n = 256
    g = 0.30 + 0.045 * _noise_tile(rng, n, 2.0) + 0.008 * rng.standard_normal((n, n))
    g -= 0.04 * (_noise_tile(rng, n, 3.0) > 1.2)  # patches
    t["asphalt"] = Texture.from_image(np.clip(g, 0, 1)[..., None] * np.array([1.0, 1.0, 1.04]), 32.0)
    yy, xx = np.mgrid[0:n, 0:n]
    tile = hash01(xx // 32, yy // 32, 7)
    grout = ((xx % 32) < 2) | ((yy % 32) < 2)
    p = 0.52 + 0.08 * (tile - 0.5) + 0.03 * _noise_tile(rng, n, 2.0)
    p = np.where(grout, 0.32, p)
    t["pavers"] = Texture.from_image(np.clip(p, 0, 1)[..., None] * np.array([1.0, 0.97, 0.92]), 64.0)
    row = yy // 8
    col = (xx + 16 * (row % 2)) // 32
    brick = hash01(col, row, 11)
    mortar = ((yy % 8) < 1) | (((xx + 16 * (row % 2)) % 32) < 2)
    base = np.stack([0.55 + 0.15 * brick, 0.28 + 0.08 * brick, 0.20 + 0.05 * brick], -1)
    base *= (1 + 0.05 * _noise_tile(rng, n, 2.0))[..., None]
    t["brick"] = Texture.from_image(np.where(mortar[..., None], 0.70, base), 128.0)
    pl = 0.85 + 0.055 * _noise_tile(rng, n, 2.2) + 0.006 * rng.standard_normal((n, n))
    t["plaster"] = Texture.from_image(np.repeat(np.clip(pl, 0, 1)[..., None], 3, -1), 32.0)
    seam = ((xx % 64) < 1) | ((yy % 64) < 1)
    panel = hash01(xx // 64, yy // 64, 3)
    c = 0.75 + 0.06 * (panel - 0.5) + 0.05 * _noise_tile(rng, n, 2.0)
    t["concrete"] = Texture.from_image(np.repeat(np.where(seam, 0.45, c)[..., None], 3, -1), 32.0)
    paint = 0.92 + 0.04 * _noise_tile(rng, n, 2.5)
    t["paint"] = Texture.from_image(np.repeat(paint[..., None], 3, -1), 64.0)
    plank = hash01(yy // 16, 5)
    wood = (0.8 + 0.15 * (plank - 0.5) + 0.06 * np.sin(xx * 0.35 + 3 * plank) + 0.04 * _noise_tile(rng, n, 2.0))
    wood = np.where((yy % 16) < 1, 0.4, wood)
    t["wood"] = Texture.from_image(np.clip(wood, 0, 1)[..., None] * np.array([1.0, 0.8, 0.55]), 64.0)
    cl = _noise_tile(rng, n, 2.6)
    t["clouds"] = Texture.from_image(np.repeat(np.clip(cl - 0.3, 0, 1.5)[..., None] / 1.5, 3, -1), 0.5)
    t["haze"] = Texture.from_image(np.repeat((1 + 0.12 * _noise_tile(rng, n, 1.4))[..., None], 3, -1), 2.0)
    return t
