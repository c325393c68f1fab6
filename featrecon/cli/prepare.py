"""``featrecon prepare``: pre-resized image copies + scaled calibration (a training cache).

``featrecon prepare --data-root DIR --dataset kitti_raw|kitti_odometry --width 608
--height 160 --out CACHE_DIR`` writes the colour images resized with INTER_AREA into the
same layout under CACHE_DIR, and the calibration scaled to the new size (raw:
``S_rect_xx`` = target size and ``P_rect_xx`` rows 0/1 scaled; odometry: ``P0..P3``
scaled; everything else copied unchanged). Loaders pointed at CACHE_DIR find images that
already have the target size and do no resizing. Poses and times are copied; Velodyne
scans and depth maps are not: the manifest ``featrecon_prepared.json`` records the source
root, and the loaders read ground truth from there at the original resolution.

Every file is written atomically; a rerun skips images already written (resumable). The
manifest says ``complete: false`` until the run finishes; loaders refuse such a cache.
"""
from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from featrecon.commands import positive_int
from featrecon.errors import ConfigError, DataError
from featrecon.io import atomic_write_bytes, atomic_write_text

NAME = "prepare"
TAKES_SET = False  # --set is refused: nothing here reads the config
HELP = "write pre-resized KITTI images and scaled calibration into a cache the loaders read without resizing"


EXAMPLE = "featrecon prepare --data-root /data/kitti_raw --dataset kitti_raw --width 608 --height 160 --out /data/kitti_608"
def add_arguments(parser) -> None:
    parser.add_argument("--data-root", required=True, metavar="DIR", help="original dataset root")
    parser.add_argument("--dataset", required=True, choices=("kitti_raw", "kitti_odometry"))
    parser.add_argument("--width", type=positive_int, default=608, help="target width (default 608)")
    parser.add_argument("--height", type=positive_int, default=160, help="target height (default 160)")
    parser.add_argument("--out", required=True, metavar="CACHE_DIR", help="cache folder to write")
    parser.add_argument("--workers", type=positive_int, default=min(4, os.cpu_count() or 1),
                        help="parallel image writers (threads)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _scaled_raw_calib(path: Path, width: int, height: int) -> tuple[dict, dict]:
    """calib_cam_to_cam.txt -> (scaled entries, {cam: (W0, H0)})."""
    # lazy: keeps featrecon --help free of torch (cv2, numpy)
    from featrecon.data.kitti.files import calib_matrix, read_calib
    from featrecon.data.schema import scale_K

    c = read_calib(path)
    sizes = {}
    for key in list(c):
        if key.startswith("P_rect_"):
            cam = key[len("P_rect_"):]
            W0, H0 = calib_matrix(c, f"S_rect_{cam}", (2,), path)
            sizes[cam] = (int(round(W0)), int(round(H0)))
            c[key] = scale_K(calib_matrix(c, key, (3, 4), path), width / W0, height / H0)
            c[f"S_rect_{cam}"] = [float(width), float(height)]
    return c, sizes


def _raw_plan(src: Path, out: Path, width: int, height: int):
    # lazy: keeps featrecon --help free of torch (cv2, numpy)
    from featrecon.data.kitti.files import write_calib
    from featrecon.data.kitti.raw import CAMERAS, find_drives

    jobs, sizes = [], {}
    drives = find_drives(src)
    if not drives:
        raise DataError(f"{src}: no KITTI raw drives (<date>/<date>_drive_NNNN_sync/image_02/data) found")
    for date in sorted({d[:10] for d in drives}):
        cpath = src / date / "calib_cam_to_cam.txt"
        if not cpath.is_file():
            raise DataError(f"{cpath}: calibration file not found")
        calib, cam_sizes = _scaled_raw_calib(cpath, width, height)
        for cam in CAMERAS:
            if cam not in cam_sizes:
                raise DataError(f"{cpath}: missing key 'P_rect_{cam}'")
        write_calib(out / date / "calib_cam_to_cam.txt", calib)
        for name in ("calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
            if (src / date / name).is_file():
                _copy(src / date / name, out / date / name)
        sizes[date] = [cam_sizes["02"][1], cam_sizes["02"][0]]
        for drive in (d for d in drives if d.startswith(date)):
            for cam in CAMERAS:
                rel = Path(date) / f"{drive}_sync" / f"image_{cam}" / "data"
                for img in sorted((src / rel).glob("*.png")):
                    jobs.append((img, out / rel / img.name, cam_sizes[cam], f"{cpath} S_rect_{cam}"))
    return jobs, sizes


def _odometry_plan(src: Path, out: Path, width: int, height: int):
    # lazy: keeps featrecon --help free of torch (cv2, numpy)
    from featrecon.data.kitti.files import calib_matrix, read_calib, write_calib
    from featrecon.data.kitti.odometry import find_sequences, image_size
    from featrecon.data.schema import scale_K

    jobs, sizes = [], {}
    seqs = find_sequences(src)
    if not seqs:
        raise DataError(f"{src / 'sequences'}: no sequences found")
    for seq in seqs:
        d = src / "sequences" / seq
        cpath = d / "calib.txt"
        if not cpath.is_file():
            raise DataError(f"{cpath}: calibration file not found")
        first = d / "image_2" / "000000.png"
        W0, H0 = image_size(first)
        c = read_calib(cpath)
        for key in ("P0", "P1", "P2", "P3"):  # P2, P3 required (calib_matrix names a missing one)
            if key in c or key in ("P2", "P3"):
                c[key] = scale_K(calib_matrix(c, key, (3, 4), cpath), width / W0, height / H0)
        write_calib(out / "sequences" / seq / "calib.txt", c)
        if (d / "times.txt").is_file():
            _copy(d / "times.txt", out / "sequences" / seq / "times.txt")
        pose = src / "poses" / f"{seq}.txt"
        if pose.is_file():
            _copy(pose, out / "poses" / f"{seq}.txt")
        sizes[seq] = [H0, W0]
        for cam in (2, 3):
            for img in sorted((d / f"image_{cam}").glob("*.png")):
                jobs.append((img, out / "sequences" / seq / f"image_{cam}" / img.name, (W0, H0),
                             f"the size of {first}"))
    return jobs, sizes


def _copy(a: Path, b: Path) -> None:
    atomic_write_bytes(b, a.read_bytes())


def _resize_one(job, width: int, height: int) -> bool:
    """Write one resized image; False when it was already there (resume)."""
    # lazy: keeps featrecon --help free of torch (cv2, numpy)
    from featrecon.data.image_io import write_rgb
    from featrecon.data.schema import load_resized

    src, dst, expect_wh, against = job
    if dst.is_file():
        return False
    write_rgb(dst, load_resized(src, width, height, expect_wh, against))
    return True


def prepare(data_root, dataset: str, width: int, height: int, out, workers: int = 1, progress: bool = True) -> dict:
    """Build (or resume) the cache; returns a summary dict (also the manifest's content)."""
    from tqdm import tqdm

    # lazy: keeps featrecon --help free of torch (cv2, numpy)
    from featrecon.data.schema import PREPARED_MANIFEST

    src, out = Path(data_root).resolve(), Path(out).resolve()
    if width < 1 or height < 1:
        raise ConfigError(f"prepare: --width/--height must be positive, got {width}x{height}")
    if src == out:
        raise ConfigError(f"prepare: --out must differ from --data-root ({src})")
    if not src.is_dir():
        raise DataError(f"{src}: data root not found")
    mpath = out / PREPARED_MANIFEST
    if mpath.is_file():
        try:
            old = json.loads(mpath.read_text())
        except (OSError, ValueError) as exc:
            raise DataError(f"{mpath}: unreadable prepare manifest ({exc}); delete it or choose another --out") from None
        if (old.get("dataset"), old.get("width"), old.get("height")) != (dataset, width, height):
            raise DataError(f"{mpath}: cache holds {old.get('dataset')} at {old.get('width')}x{old.get('height')}, "
                            f"not {dataset} at {width}x{height}: choose another --out")
    plan = _raw_plan if dataset == "kitti_raw" else _odometry_plan
    manifest = {"format": "featrecon-prepared", "version": 1, "dataset": dataset, "width": width,
                "height": height, "source": str(src), "sizes": {}, "complete": False}
    atomic_write_text(mpath, json.dumps(manifest, indent=1))
    jobs, sizes = plan(src, out, width, height)
    written = 0
    pool = ThreadPoolExecutor(max(1, int(workers)))
    try:
        with tqdm(total=len(jobs), desc=f"prepare {dataset}", unit="img", disable=not progress) as bar:
            for did in pool.map(lambda j: _resize_one(j, width, height), jobs):
                written += int(did)
                bar.update(1)
    finally:  # on an error, drop the queued images instead of finishing them
        pool.shutdown(wait=True, cancel_futures=True)
    manifest.update(sizes=sizes, complete=True, images=len(jobs))
    atomic_write_text(mpath, json.dumps(manifest, indent=1))
    return {**manifest, "written": written, "skipped": len(jobs) - written, "out": str(out)}


def run(args) -> int:
    r = prepare(args.data_root, args.dataset, args.width, args.height, args.out, args.workers,
                progress=not args.no_progress)
    print(f"prepare: {r['images']} images at {r['width']}x{r['height']} in {r['out']} "
          f"({r['written']} written, {r['skipped']} already there)")
    return 0
