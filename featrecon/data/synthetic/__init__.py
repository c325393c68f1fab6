"""Built-in synthetic stereo driving dataset: the default data of every featrecon command.

Each sequence is a procedural street (:mod:`featrecon.data.synthetic.scene`) ray cast in
numpy (:mod:`featrecon.data.synthetic.render`): textured road with lane markings,
sidewalks, facades with windows, parked cars, poles, a far skyline. A stereo rig
(KITTI intrinsics scaled to the output size, right camera at ``+baseline`` along the
left camera's x) drives at 0.5-1.5 m per frame (10 Hz) with smooth turns and small
pitch/roll. Photometric nuisances (exposure changes, also between left and right of a
frame, sensor noise, vignetting) are on by default; ``SynthConfig(clean=True)`` removes
them. Output is bit-identical for a given seed.

On-disk layout (``format="kitti_odometry"``, what :mod:`featrecon.data.kitti.odometry`
reads)::

    DIR/sequences/NN/image_2/%06d.png   left RGB          image_3/  right RGB
    DIR/sequences/NN/depth_2/%06d.png   left depth z      depth_3/  right depth z
                                        (uint16 metres*256, 0 = invalid)
    DIR/sequences/NN/calib.txt          P0..P3 (3x4), Tr; P0 = P2 = K [I | 0],
                                        P1 = P3 = K [I | (-b, 0, 0)] (P3[0,3] = -fx b)
    DIR/sequences/NN/times.txt          0.0, 0.1, ... seconds
    DIR/poses/NN.txt                    T_world<-left_i (KITTI 12 numbers), frame 0 = I
    DIR/synth.json                      generator, seed, sizes, SynthConfig

``format="posed_rgbd"`` writes each sequence as a scene ``DIR/NN`` of
:mod:`featrecon.data.posed_rgbd` (left and right views with depth; pairs left_t <-> right_t
and left_t <-> left_t+1, both directions).
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import multiprocessing
import shutil
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from featrecon.data import posed_rgbd
from featrecon.data.image_io import write_depth_png, write_rgb
from featrecon.data.kitti.files import write_calib, write_poses, write_times
from featrecon.data.synthetic.render import render_view
from featrecon.data.synthetic.scene import Scene, SynthConfig, build_scene
from featrecon.errors import ConfigError, DataError
from featrecon.io import atomic_write_text

__all__ = [
    "SynthConfig", "SynthSequence", "kitti_intrinsics", "build_sequence", "render_frame", "apply_nuisances",
    "render_dataset", "ensure_synthetic_dataset", "FORMATS", "RENDER_VERSION",
]

RENDER_VERSION = 2  # bump when the rendered pixels change: invalidates ensure_synthetic_dataset caches
FORMATS = ("kitti_odometry", "posed_rgbd")
_KITTI = dict(fx=721.5377, fy=721.5377, cx=609.5593, cy=172.854, w=1242.0, h=375.0)


def kitti_intrinsics(width: int, height: int) -> np.ndarray:
    """KITTI colour-camera K (3, 3) scaled to (width, height): fx, cx by W/1242; fy, cy by H/375."""
    sx, sy = width / _KITTI["w"], height / _KITTI["h"]
    return np.array([[_KITTI["fx"] * sx, 0.0, _KITTI["cx"] * sx], [0.0, _KITTI["fy"] * sy, _KITTI["cy"] * sy],
                     [0.0, 0.0, 1.0]])


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


@dataclass
class SynthSequence:
    """One sequence: scene, camera trajectory and per-image exposure, ready to render any frame."""

    seed: int
    index: int
    width: int
    height: int
    config: SynthConfig
    scene: Scene
    K: np.ndarray  # (3, 3) both cameras, at (width, height)
    T_scene_left: np.ndarray  # (N, 4, 4) left camera -> scene frame
    log_gain: np.ndarray  # (N, 2) per-image log exposure gain (left, right); zeros when off

    @property
    def frames(self) -> int:
        return len(self.T_scene_left)

    @property
    def T_left_to_right(self) -> np.ndarray:
        """(4, 4) maps left-camera points into the right camera: translation (-b, 0, 0)."""
        T = np.eye(4)
        T[0, 3] = -self.config.baseline
        return T

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) T_world<-left_i with world = left camera of frame 0 (KITTI pose-file content)."""
        P = np.linalg.inv(self.T_scene_left[0]) @ self.T_scene_left
        P[0] = np.eye(4)
        return P

    def calib(self) -> dict:
        """calib.txt entries: P0 = P2 = K [I|0], P1 = P3 = K [I|(-b,0,0)], Tr (velodyne -> cam0)."""
        P2 = np.hstack([self.K, np.zeros((3, 1))])
        P3 = self.K @ self.T_left_to_right[:3]
        Tr = np.array([[0.0, -1, 0, 0], [0, 0, -1, -0.08], [1, 0, 0, -0.27]])
        return {"P0": P2, "P1": P3, "P2": P2, "P3": P3, "Tr": Tr}


def build_sequence(seed: int = 0, index: int = 0, frames: int = 100, width: int = 256, height: int = 80,
                   config: SynthConfig = SynthConfig()) -> SynthSequence:
    """Scene, trajectory and exposures of sequence ``index`` of ``seed`` (nothing rendered yet)."""
    if frames < 1 or width < 8 or height < 8:
        raise ConfigError(f"synthetic: need frames >= 1 and width, height >= 8, got {frames}, {width}x{height}")
    cfg = config
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, 1]))
    lo, hi = cfg.speed_min, cfg.speed_max
    span = hi - lo
    i = np.arange(frames)
    v = rng.uniform(lo + 0.3 * span, hi - 0.3 * span) + rng.uniform(0, 0.3 * span) * np.sin(
        2 * np.pi * i / rng.uniform(40, 120) + rng.uniform(0, 2 * np.pi))
    s = np.concatenate([[0.0], np.cumsum(np.clip(v, lo, hi))[:-1]])
    ph = rng.uniform(0, 2 * np.pi, 4)
    shake = cfg.camera_shake
    pitch = shake * np.radians(0.35 * np.sin(s / 7.0 + ph[0]) + 0.15 * np.sin(s / 2.3 + ph[1]))
    roll = shake * np.radians(0.3 * np.sin(s / 9.0 + ph[2]))
    heave = shake * 0.015 * np.sin(s / 3.1 + ph[3])
    scene = build_scene(np.random.default_rng(np.random.SeedSequence([seed, index, 0])), float(s[-1]), cfg)
    pos, psi = scene.path.pose_at(s)
    T = np.tile(np.eye(4), (frames, 1, 1))
    for f in range(frames):
        T[f, :3, :3] = _rot(1, psi[f]) @ _rot(0, pitch[f]) @ _rot(2, roll[f])
        T[f, :3, 3] = [pos[f, 0], -cfg.camera_height + heave[f], pos[f, 1]]
    g = np.zeros((frames, 2))
    if cfg.use_exposure:
        erng = np.random.default_rng(np.random.SeedSequence([seed, index, 2]))
        drift = cfg.exposure_drift * np.sin(2 * np.pi * i / erng.uniform(30, 90) + erng.uniform(0, 2 * np.pi))
        g = drift[:, None] + cfg.exposure_sigma * erng.standard_normal((frames, 2))
    return SynthSequence(seed, index, width, height, cfg, scene, kitti_intrinsics(width, height), T, g)


def apply_nuisances(img: np.ndarray, log_gain: float, rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """Vignetting, exposure gain and sensor noise on (H, W, 3) radiance -> float32 in [0, 1]."""
    out = img.astype(np.float32)
    H, W = img.shape[:2]
    if cfg.use_vignetting:
        yy, xx = np.mgrid[0:H, 0:W]
        r2 = ((xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2) / (((W - 1) / 2) ** 2 + ((H - 1) / 2) ** 2)
        out = out * (1 - cfg.vignetting_strength * r2)[..., None].astype(np.float32)
    if cfg.use_exposure:
        out = out * np.float32(np.exp(log_gain))
    if cfg.use_noise:
        std = np.sqrt(cfg.noise_sigma ** 2 + cfg.shot_noise ** 2 * np.clip(out, 0, 1))
        out = out + (rng.standard_normal(out.shape) * std).astype(np.float32)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def render_frame(seq: SynthSequence, i: int) -> dict:
    """Render frame ``i``: {"left", "right": (H, W, 3) float32 [0,1]; "depth_left", "depth_right":
    (H, W) float32 metres (0 = invalid); "K" (3,3); "T_world_left" (4,4); "T_left_to_right" (4,4)}."""
    if not 0 <= i < seq.frames:
        raise IndexError(f"frame {i} outside 0..{seq.frames - 1}")
    cfg = seq.config
    out = {"K": seq.K.copy(), "T_world_left": seq.poses[i], "T_left_to_right": seq.T_left_to_right}
    T_left = seq.T_scene_left[i]
    for cam, T in (("left", T_left), ("right", T_left @ np.linalg.inv(seq.T_left_to_right))):
        rgb, depth = render_view(seq.scene, T, seq.K, seq.width, seq.height, cfg.supersample, cfg.mip_bias,
                                 cfg.psf_sigma)
        rng = np.random.default_rng(np.random.SeedSequence([seq.seed, seq.index, 3, i, cam == "right"]))
        out[cam] = apply_nuisances(rgb, seq.log_gain[i, int(cam == "right")], rng, cfg)
        out[f"depth_{cam}"] = depth
    return out


def _meta(seed, sequences, frames, width, height, config, fmt) -> dict:
    return {"generator": "featrecon.data.synthetic", "version": RENDER_VERSION, "format": fmt, "seed": int(seed),
            "sequences": int(sequences), "frames": int(frames), "width": int(width), "height": int(height),
            "config": dataclasses.asdict(config)}


def _frame_paths(out: Path, fmt: str, name: str, i: int) -> dict:
    if fmt == "kitti_odometry":
        d = out / "sequences" / name
        return {k: d / f"{sub}/{i:06d}.png" for k, sub in
                (("left", "image_2"), ("right", "image_3"), ("depth_left", "depth_2"), ("depth_right", "depth_3"))}
    return {}


@functools.lru_cache(maxsize=8)
def _sequence(seed: int, k: int, frames: int, width: int, height: int, config: SynthConfig) -> SynthSequence:
    """:func:`build_sequence`, kept for the chunks and the sequence files of one render (about 10 MB
    each; rendering only reads it): building a scene's textures costs 0.2-0.3 s a time."""
    return build_sequence(seed, k, frames, width, height, config)


def _render_chunk(out: Path, fmt: str, seed: int, k: int, frames: int, width: int, height: int,
                  config: SynthConfig, lo: int, hi: int, bar=None) -> list:
    """Render and write frames lo..hi-1 of sequence k; returns posed-RGB-D records (empty for KITTI)."""
    seq = _sequence(seed, k, frames, width, height, config)
    name, records = f"{k:02d}", []
    for i in range(lo, hi):
        fr = render_frame(seq, i)
        if fmt == "kitti_odometry":
            p = _frame_paths(out, fmt, name, i)
            write_rgb(p["left"], fr["left"])
            write_rgb(p["right"], fr["right"])
            write_depth_png(p["depth_left"], fr["depth_left"])
            write_depth_png(p["depth_right"], fr["depth_right"])
        else:
            for cam in ("left", "right"):
                T = fr["T_world_left"] if cam == "left" else fr["T_world_left"] @ np.linalg.inv(fr["T_left_to_right"])
                view = posed_rgbd.View(f"{cam}_{i:06d}", fr[cam], fr[f"depth_{cam}"], seq.K, T)
                records.append(posed_rgbd.write_view_files(out / name, view))
        if bar is not None:
            bar.update(1)
    return records


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:  # another file system, or links not allowed: copy the bytes
        shutil.copyfile(src, dst)


def _twin_from_kitti(out: Path, source: Path, seq: SynthSequence) -> list:
    """Posed-RGB-D records of sequence ``seq`` made from the image and depth files of ``source``, a
    complete KITTI-layout render of the same parameters (linked or copied, not ray cast again): the
    files are the ones a render would write, byte for byte, and the poses are ``seq``'s trajectory."""
    name, records = f"{seq.index:02d}", []
    for i in range(seq.frames):
        src = _frame_paths(source, "kitti_odometry", name, i)
        for cam in ("left", "right"):
            T = seq.poses[i] if cam == "left" else seq.poses[i] @ np.linalg.inv(seq.T_left_to_right)
            view = f"{cam}_{i:06d}"
            rgb, depth = out / name / "rgb" / f"{view}.png", out / name / "depth" / f"{view}.png"
            _link_or_copy(src[cam], rgb)
            _link_or_copy(src[f"depth_{cam}"], depth)
            records.append(posed_rgbd.ViewRecord(view, rgb, depth, seq.K.astype(np.float64), T))
    return records


def _holds_frames_of(folder: Path, meta: dict) -> bool:
    """True when ``folder`` is a complete KITTI-layout render whose parameters are ``meta``'s
    (format aside, and at least ``meta``'s number of sequences)."""
    try:
        m = json.loads((folder / "synth.json").read_text())
    except (OSError, ValueError):
        return False
    drop = ("format", "sequences")
    want = json.loads(json.dumps(meta))  # the form read back from synth.json (tuples -> lists)
    return (isinstance(m, dict) and m.get("format") == "kitti_odometry"
            and isinstance(m.get("sequences"), int) and m["sequences"] >= want["sequences"]
            and {k: v for k, v in m.items() if k not in drop} == {k: v for k, v in want.items() if k not in drop})


def _kitti_render_in(cache: Path, meta: dict) -> Path | None:
    """The first folder of ``cache`` for which :func:`_holds_frames_of` holds, or None."""
    return next((m.parent for m in sorted(cache.glob("synth_*/synth.json")) if _holds_frames_of(m.parent, meta)),
                None)


def _write_sequence_files(out: Path, fmt: str, seq: SynthSequence, name: str, records: list) -> None:
    """Per-sequence text files: calib/times/poses (KITTI) or views.txt + pairs.txt (posed RGB-D)."""
    if fmt == "kitti_odometry":
        d = out / "sequences" / name
        write_calib(d / "calib.txt", seq.calib())
        write_times(d / "times.txt", np.arange(seq.frames) / seq.config.frame_rate)
        write_poses(out / "poses" / f"{name}.txt", seq.poses)
        return
    pairs = []
    for i in range(seq.frames):
        pairs += [(f"left_{i:06d}", f"right_{i:06d}"), (f"right_{i:06d}", f"left_{i:06d}")]
        if i + 1 < seq.frames:
            pairs += [(f"left_{i:06d}", f"left_{i + 1:06d}"), (f"left_{i + 1:06d}", f"left_{i:06d}")]
    posed_rgbd.write_index(out / name, records, pairs)


def render_dataset(out_dir, sequences: int = 2, frames: int = 100, width: int = 256, height: int = 80,
                   seed: int = 0, config: SynthConfig = SynthConfig(), format: str = "kitti_odometry",
                   workers: int = 0, source: Path | None = None) -> Path:
    """Render ``sequences`` x ``frames`` stereo frames into ``out_dir`` (layout: module docstring).

    Sequence names are ``00``, ``01``, ...; ``synth.json`` is written last. ``workers``:
    processes (0 = auto: up to the CPU count for renders of 64+ frames, else 1); the
    files are identical for any number of workers. ``source`` (posed RGB-D only): a complete
    KITTI-layout render of the same seed, frames, size and config with at least ``sequences``
    sequences, whose files are linked instead of ray casting again (the same output).
    Returns ``out_dir``.
    """
    if format not in FORMATS:
        raise ConfigError(f"synthetic format must be one of {', '.join(FORMATS)}, got {format!r}")
    if sequences < 1 or frames < 2:
        raise ConfigError(f"synthetic: need sequences >= 1 and frames >= 2, got {sequences}, {frames}")
    out = Path(out_dir)
    if source is not None:
        if format != "posed_rgbd":
            raise ConfigError(f"synthetic: a source render is only used for format posed_rgbd, got {format!r}")
        want = _meta(seed, sequences, frames, width, height, config, format)
        if not _holds_frames_of(Path(source), want):
            raise DataError(f"{source}: not a complete KITTI-layout render of seed {seed}, {frames} frames, "
                            f"{width}x{height}, this config and at least {sequences} sequences")
        for k in tqdm(range(sequences), desc=f"posed RGB-D twin {out.name}", unit="sequence"):
            seq = build_sequence(seed, k, frames, width, height, config)
            _write_sequence_files(out, format, seq, f"{k:02d}", _twin_from_kitti(out, Path(source), seq))
        posed_rgbd.write_format_marker(out)
        atomic_write_text(out / "synth.json", json.dumps(want, indent=2, sort_keys=True) + "\n")
        return out
    total = sequences * frames
    if workers <= 0:
        workers = min(os.cpu_count() or 1, 8) if total >= 64 else 1
    chunk = max(8, -(-frames // (2 * workers)))
    jobs = [(k, lo, min(lo + chunk, frames)) for k in range(sequences) for lo in range(0, frames, chunk)]
    results = {}
    with tqdm(total=total, desc=f"synth {out.name}", unit="frame", mininterval=1.0) as bar:
        if workers == 1:
            for k, lo, hi in jobs:
                results[(k, lo)] = _render_chunk(out, format, seed, k, frames, width, height, config, lo, hi, bar)
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futs = {pool.submit(_render_chunk, out, format, seed, k, frames, width, height, config, lo, hi):
                        (k, lo, hi) for k, lo, hi in jobs}
                for fut in as_completed(futs):
                    k, lo, hi = futs[fut]
                    results[(k, lo)] = fut.result()
                    bar.update(hi - lo)
    for k in range(sequences):
        recs = [r for lo in range(0, frames, chunk) for r in results[(k, lo)]]
        _write_sequence_files(out, format, _sequence(seed, k, frames, width, height, config), f"{k:02d}", recs)
    if format == "posed_rgbd":
        posed_rgbd.write_format_marker(out)
    atomic_write_text(out / "synth.json", json.dumps(_meta(seed, sequences, frames, width, height, config, format),
                                                     indent=2, sort_keys=True) + "\n")
    return out


def _complete(folder: Path, meta: dict) -> bool:
    try:
        return json.loads((folder / "synth.json").read_text()) == meta
    except (OSError, ValueError):
        return False


def ensure_synthetic_dataset(cache_dir, sequences: int = 2, frames: int = 100, width: int = 256, height: int = 80,
                             seed: int = 0, config: SynthConfig = SynthConfig(),
                             format: str = "kitti_odometry", workers: int = 0) -> Path:
    """Render once into ``cache_dir/synth_<hash of the parameters>`` and return that folder.

    A folder whose ``synth.json`` matches the parameters is reused as is. A render goes to
    a temporary sibling folder that is renamed into place when complete, so an interrupted
    render never looks complete (an incomplete folder is re-rendered). A posed-RGB-D request
    whose frames a KITTI-layout render in the same cache already holds (same seed, frames,
    size and config, at least as many sequences) links that render's files instead of ray
    casting them again.
    """
    meta = _meta(seed, sequences, frames, width, height, config, format)
    meta_json = json.loads(json.dumps(meta))  # the form read back from synth.json (tuples -> lists)
    key = hashlib.sha1(json.dumps(meta_json, sort_keys=True).encode()).hexdigest()[:12]
    cache = Path(cache_dir)
    final = cache / f"synth_{key}"
    if _complete(final, meta_json):
        return final
    tmp = cache / f".synth_{key}.tmp{os.getpid()}"
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        source = _kitti_render_in(cache, meta_json) if format == "posed_rgbd" else None
        render_dataset(tmp, sequences, frames, width, height, seed, config, format, workers, source)
        if final.exists() and not _complete(final, meta_json):
            shutil.rmtree(final)
        try:
            os.rename(tmp, final)
        except OSError:
            if not _complete(final, meta_json):  # someone else renamed a complete render in first: fine
                raise
    except OSError as exc:
        raise DataError(f"{final}: cannot create the synthetic dataset cache ({exc.strerror or exc})") from exc
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final
