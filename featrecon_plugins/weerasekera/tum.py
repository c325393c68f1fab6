"""TUM RGB-D format reader -> descriptor-training pairs (PAIR SAMPLE SCHEMA).

Layout of one sequence (``root`` is a sequence, or a folder whose sub-folders at any
depth are sequences, i.e. hold an ``rgb.txt``)::

    rgb.txt            "timestamp rgb/<t>.png" lines ('#' lines skipped)
    depth.txt          "timestamp depth/<t>.png"; 16-bit PNG, metres = value / 5000, 0 = invalid
    groundtruth.txt    "timestamp tx ty tz qx qy qz qw" = T_world<-cam (Hamilton quaternion)
    rgb/, depth/

Association: each RGB frame takes the depth map nearest in time when it is at most
``max_dt`` (default 0.02 s) away, greedily by smallest difference and each depth used
once (as in TUM's ``associate.py``). Poses are INTERPOLATED at the RGB timestamp: linear
in translation, slerp in rotation, between the two ground-truth samples that bracket it
when they are at most ``max_pose_gap`` (default 0.1 s) apart; frames outside the ground
truth or in a gap are dropped. The depth maps are taken as registered to the RGB camera
(TUM's default).

Intrinsics: the TUM ROS default fx = fy = 525, cx = 319.5, cy = 239.5 (for 640x480),
overridable with ``intrinsics=(fx, fy, cx, cy)`` in the stored images' pixels.

Pairs: the ``i``-th associated frame (every ``step``-th) is paired with the frames
``i - gap`` and ``i + gap``. Samples are those of
:class:`~featrecon_plugins.weerasekera.pairs.PosedRGBDPairs` (``meta``: scene, ref, src names =
RGB timestamps).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from featrecon.data.image_io import TUM_DEPTH_SCALE
from featrecon.data.posed_rgbd import ViewRecord
from featrecon_plugins.weerasekera.pairs import PosedRGBDPairs
from featrecon.errors import DataError

__all__ = ["TUM_DEFAULT_INTRINSICS", "read_file_list", "read_groundtruth", "quat_to_rot", "rot_to_quat",
           "interpolate_poses", "associate", "find_tum_sequences", "read_tum_sequence", "TumRGBDPairs"]

TUM_DEFAULT_INTRINSICS = (525.0, 525.0, 319.5, 239.5)  # fx, fy, cx, cy (ROS default, 640x480)


def _lines(path: Path, what: str):
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataError(f"{path}: {what} not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            yield i, s.replace(",", " ").split()


def read_file_list(path: str | Path) -> tuple[np.ndarray, list[str]]:
    """``timestamp filename`` lines -> ((N,) float64 seconds, [filename]), sorted by time."""
    path = Path(path)
    times, names = [], []
    for i, f in _lines(path, "file list"):
        if len(f) < 2:
            raise DataError(f"{path}:{i}: expected 'timestamp filename', got {' '.join(f)!r}")
        try:
            times.append(float(f[0]))
        except ValueError:
            raise DataError(f"{path}:{i}: timestamp {f[0]!r} is not a number") from None
        names.append(f[1])
    order = np.argsort(times, kind="stable")
    return np.asarray(times, dtype=np.float64)[order], [names[k] for k in order]


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) (..., 4) as (qx, qy, qz, qw) -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], -1).reshape(q.shape[:-1] + (3, 3))


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (qx, qy, qz, qw) with qw >= 0."""
    R = np.asarray(R, dtype=np.float64)
    m = np.array([1 + R[0, 0] + R[1, 1] + R[2, 2], 1 + R[0, 0] - R[1, 1] - R[2, 2],
                  1 - R[0, 0] + R[1, 1] - R[2, 2], 1 - R[0, 0] - R[1, 1] + R[2, 2]])
    k = int(np.argmax(m))
    s = 2.0 * np.sqrt(m[k])
    if k == 0:
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    elif k == 1:
        q = [s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif k == 2:
        q = [(R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4, (R[1, 0] - R[0, 1]) / s]
    q = np.asarray(q)
    return q if q[3] >= 0 else -q


def read_groundtruth(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """groundtruth.txt -> (times (N,), translations (N, 3), quaternions (N, 4) xyzw), sorted."""
    path = Path(path)
    rows = []
    for i, f in _lines(path, "ground-truth file"):
        if len(f) != 8:
            raise DataError(f"{path}:{i}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got {len(f)}")
        try:
            r = [float(v) for v in f]
        except ValueError:
            raise DataError(f"{path}:{i}: non-numeric value") from None
        if not np.isfinite(r).all() or np.linalg.norm(r[4:]) < 1e-6:
            raise DataError(f"{path}:{i}: need finite numbers and a non-zero quaternion")
        rows.append(r)
    if not rows:
        raise DataError(f"{path}: no poses")
    a = np.asarray(rows)
    a = a[np.argsort(a[:, 0], kind="stable")]
    return a[:, 0], a[:, 1:4], a[:, 4:] / np.linalg.norm(a[:, 4:], axis=1, keepdims=True)


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    d = float(q0 @ q1)
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)


def interpolate_poses(gt_times: np.ndarray, trans: np.ndarray, quats: np.ndarray, times: np.ndarray,
                      max_gap: float = 0.1) -> list:
    """T_world<-cam (4, 4) at each of ``times`` (linear + slerp), or None outside/in a gap."""
    out = []
    for t in np.asarray(times, dtype=np.float64):
        j = int(np.searchsorted(gt_times, t, side="left"))
        if j < len(gt_times) and gt_times[j] == t:
            lo = hi = j
        elif 0 < j < len(gt_times):
            lo, hi = j - 1, j
        else:
            out.append(None)
            continue
        if gt_times[hi] - gt_times[lo] > max_gap:
            out.append(None)
            continue
        a = 0.0 if hi == lo else (t - gt_times[lo]) / (gt_times[hi] - gt_times[lo])
        T = np.eye(4)
        T[:3, :3] = quat_to_rot(_slerp(quats[lo], quats[hi], a))
        T[:3, 3] = (1 - a) * trans[lo] + a * trans[hi]
        out.append(T)
    return out


def associate(a: np.ndarray, b: np.ndarray, max_dt: float = 0.02) -> dict:
    """Greedy nearest-time matching {index in a: index in b}, |a - b| <= max_dt, one-to-one."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    cand = []
    for i, t in enumerate(a):
        lo, hi = np.searchsorted(b, t - max_dt, "left"), np.searchsorted(b, t + max_dt, "right")
        cand += [(abs(t - b[j]), i, j) for j in range(lo, hi)]
    out, used = {}, set()
    for _, i, j in sorted(cand):
        if i not in out and j not in used:
            out[i] = j
            used.add(j)
    return out


def find_tum_sequences(root: str | Path) -> list[Path]:
    """``root`` when it holds rgb.txt, else every folder below it that does, sorted."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: TUM RGB-D root not found")
    if (root / "rgb.txt").is_file():
        return [root]
    seqs = sorted(p.parent for p in root.rglob("rgb.txt"))
    if not seqs:
        raise DataError(f"{root}: no TUM RGB-D sequences (no rgb.txt)")
    return seqs


def read_tum_sequence(seq_dir: str | Path, intrinsics=TUM_DEFAULT_INTRINSICS, max_dt: float = 0.02,
                      max_pose_gap: float = 0.1) -> list[ViewRecord]:
    """Associated frames of one sequence as posed-RGB-D view records (name = RGB timestamp)."""
    d = Path(seq_dir)
    rt, rn = read_file_list(d / "rgb.txt")
    dt, dn = read_file_list(d / "depth.txt")
    gt, tr, qu = read_groundtruth(d / "groundtruth.txt")
    match = associate(rt, dt, max_dt)
    poses = interpolate_poses(gt, tr, qu, rt, max_pose_gap)
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    out = []
    for i in range(len(rt)):
        if i not in match or poses[i] is None:
            continue
        rgb, depth = d / rn[i], d / dn[match[i]]
        for p, lst in ((rgb, "rgb.txt"), (depth, "depth.txt")):
            if not p.is_file():
                raise DataError(f"{p}: file listed in {d / lst} not found")
        out.append(ViewRecord(f"{rt[i]:.6f}", rgb, depth, K, poses[i]))
    return out


class TumRGBDPairs(PosedRGBDPairs):
    """Pairs of TUM RGB-D sequences (module docstring), resized to (width, height) if given."""

    depth_scale = TUM_DEPTH_SCALE  # TUM depth PNGs: value / 5000 = metres

    def __init__(self, root, width: int | None = None, height: int | None = None, gap: int = 5, step: int = 1,
                 intrinsics=TUM_DEFAULT_INTRINSICS, max_dt: float = 0.02, max_pose_gap: float = 0.1,
                 max_pairs: int | None = None) -> None:
        if (width is None) != (height is None):
            raise DataError(f"{root}: give both width and height, or neither")
        if gap < 1 or step < 1:
            raise DataError(f"{root}: gap and step must be >= 1, got {gap}, {step}")
        self.root, self.width, self.height = Path(root), width, height
        self.items = []
        for sd in find_tum_sequences(self.root):
            recs = read_tum_sequence(sd, intrinsics, max_dt, max_pose_gap)
            name = sd.name if sd == self.root else sd.relative_to(self.root).as_posix()
            for i in range(0, len(recs), step):
                self.items += [(name, recs[i], recs[j]) for j in (i - gap, i + gap) if 0 <= j < len(recs)]
        if max_pairs is not None:
            self.items = self.items[: int(max_pairs)]
        if not self.items:
            raise DataError(f"{self.root}: no TUM RGB-D pairs (no associated frames {gap} apart; "
                            f"max_dt={max_dt} s)")
