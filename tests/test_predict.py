"""``featrecon predict`` / ``odometry``: one's own images and videos through a trained checkpoint.

Independent truths: the pinhole rule for the depth scale (analytic cases), a fronto-parallel plane
through the point-cloud writer and back (its points on the plane, at the pixels' rays), a video
written with OpenCV read back frame by frame, ``eval-depth`` / ``eval-vo --checkpoint`` on the same
frames (tests/test_real_stereo.py compares predict with eval-depth on a real pair), and every bad
input's one-line error with nothing written.
"""
import json
import math

import cv2
import numpy as np
import pytest

from featrecon.cli import main
from featrecon.data.kitti.files import read_poses
from featrecon.errors import ConfigError, DataError
from featrecon.inference.camera import Camera, resolve_intrinsics
from featrecon.inference.depth_files import bar_position, colorize_depth, depth_ticks
from featrecon.inference.frames import count_frames, find_sources, iter_frames
from featrecon.inference.pointcloud import depth_to_points, read_ply, write_ply
from featrecon.io import _umask
from tiny_checkpoint import tiny_temporal_checkpoint


# ------------------------------------------------------------------ intrinsics (analytic)

def test_a_user_focal_length_scales_depth_by_the_ratio_at_the_network_size():
    train = Camera(100.0, 50.0, 32.0, 16.0, 64, 32)  # K of the training images at the network size 64x32
    # a 256x128 photo with fx = 800 px: at the network size 200 px, twice the training focal length
    intr = resolve_intrinsics(train, 256, 128, 64, 32, fx=800.0, fy=400.0, cx=128.0, cy=64.0)
    assert intr.depth_scale == pytest.approx(2.0) and intr.source == "--fx/--fy/--cx/--cy"
    assert "depth x 2.0000" in intr.note
    # an anisotropic resize: the geometric mean of the two axes' ratios
    intr = resolve_intrinsics(train, 256, 128, 64, 32, fx=400.0, fy=800.0, cx=128.0, cy=64.0)
    assert intr.depth_scale == pytest.approx(math.sqrt(1.0 * 4.0))
    # no flags: the training camera, scaled to the image, and no rescaling
    intr = resolve_intrinsics(train, 128, 64, 64, 32)
    assert intr.source == "checkpoint" and intr.depth_scale == 1.0 and intr.camera == Camera(200, 100, 64, 32, 128, 64)
    # a field of view: f = (W / 2) / tan(fov / 2), principal point at the centre
    intr = resolve_intrinsics(None, 200, 100, 64, 32, fov=90.0)
    assert intr.camera.fx == pytest.approx(100.0) and (intr.camera.cx, intr.camera.cy) == (100.0, 50.0)
    assert intr.depth_scale == 1.0 and "records no training camera" in intr.note
    assert resolve_intrinsics(None, 200, 100, 64, 32) is None


@pytest.mark.parametrize("kw, needle", [({"fx": 1.0}, "--fx, --fy, --cx and --cy go together"),
                                        ({"fov": 200.0}, "--fov=200.0"),
                                        ({"fov": 60.0, "fx": 1.0}, "give the focal length one way"),
                                        ({"fx": -1.0, "fy": 1.0, "cx": 0.0, "cy": 0.0}, "--fx=-1.0")])
def test_bad_intrinsics_are_refused_naming_the_flag(kw, needle):
    with pytest.raises(ConfigError, match=needle):
        resolve_intrinsics(None, 100, 50, 64, 32, **kw)


# ------------------------------------------------------------------ files

def test_a_fronto_parallel_plane_gives_points_on_the_plane(tmp_path):
    H, W, Z = 30, 40, 7.5
    K = np.array([[50.0, 0, 19.5], [0, 45.0, 14.5], [0, 0, 1]])
    rgb = np.random.default_rng(0).random((H, W, 3)).astype(np.float32)
    depth = np.full((H, W), Z)
    depth[0, 0] = 0.0  # invalid: left out
    pts, col = depth_to_points(depth, K, rgb)
    write_ply(tmp_path / "plane.ply", pts, col)
    p, c = read_ply(tmp_path / "plane.ply")
    assert p.shape == (H * W - 1, 3) and np.allclose(p[:, 2], Z)
    v, u = np.divmod(np.arange(1, H * W), W)  # the valid pixels, row by row
    assert np.allclose(p[:, 0], (u - 19.5) * Z / 50.0, atol=1e-5) and np.allclose(p[:, 1], (v - 14.5) * Z / 45.0, atol=1e-5)
    assert np.array_equal(c, (rgb.reshape(-1, 3)[1:] * 255 + 0.5).astype(np.uint8))
    assert (tmp_path / "plane.ply").read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")


def test_the_colour_bar_is_labelled_with_round_depths():
    for near, far in ((1.2, 9.7), (3.1, 140.0), (0.35, 0.9), (20.0, 21.0)):
        ticks = depth_ticks(near, far, n=6)
        pos = [bar_position(d, near, far) for d in ticks]
        assert 2 <= len(ticks) <= 6 and all(near <= d <= far for d in ticks), (near, far, ticks)
        assert all(any(math.isclose(d, m * 10.0 ** k) for m in np.arange(1, 10, 0.1) for k in range(-2, 4))
                   for d in ticks)
        assert min(abs(a - b) for a in pos for b in pos if a != b) >= 0.1 - 1e-9  # spread along the scale
    # a near-to-far range of 3-140 m has labels near the camera, not only in the far tail
    assert depth_ticks(3.1, 140.0)[:2] == [4, 5]
    img = colorize_depth(np.linspace(1, 10, 80 * 60).reshape(60, 80))  # near at the top, far at the bottom
    assert img.shape[0] == 60 and img.shape[1] == 80 + 68 and img.dtype == np.uint8
    rows = img[:, :80].astype(float).mean(axis=(1, 2))
    assert rows[0] > 150 > 30 > rows[-1]  # magma on inverse depth: near bright, far dark


def _write_video(path, frames, fps=10):
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()


def test_a_video_written_with_opencv_is_read_frame_by_frame(tmp_path):
    levels = [20, 60, 100, 140, 180, 220, 240]
    frames = [np.full((24, 32, 3), v, np.uint8) for v in levels]
    _write_video(tmp_path / "clip.avi", frames)
    sources = find_sources([tmp_path / "clip.avi"])
    assert [s.kind for s in sources] == ["video"] and sources[0].frames == 7
    got = list(iter_frames(sources))
    assert [f.index for f in got] == list(range(7)) and [f.name for f in got][:2] == ["clip_000000", "clip_000001"]
    assert np.allclose([f.rgb.mean() * 255 for f in got], levels, atol=3)
    every = list(iter_frames(sources, every=3, max_frames=2))
    assert [f.index for f in every] == [0, 3] and count_frames(sources, every=3, max_frames=2) == 2
    assert count_frames(sources, every=3) == 3


def test_bad_inputs_are_named(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="empty: folder has no images"):
        find_sources([tmp_path / "empty"])
    with pytest.raises(DataError, match="nothere.png: no such file or folder"):
        find_sources([tmp_path / "nothere.png"])
    (tmp_path / "junk.mp4").write_bytes(b"\0" * 100)
    with pytest.raises(DataError, match="junk.mp4: not an image or video file that OpenCV can read"):
        find_sources([tmp_path / "junk.mp4"])
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for d in ("a", "b"):
        cv2.imwrite(str(tmp_path / d / "x.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ConfigError, match="two inputs named 'x'"):
        find_sources([tmp_path / "a", tmp_path / "b"])


# ------------------------------------------------------------------ end to end with a checkpoint

FRAMES = 12


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return tiny_temporal_checkpoint(tmp_path_factory.mktemp("predict"), FRAMES)


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith("error: ") and "Traceback" not in "\n".join(err), err
    return err[-1]


@pytest.mark.slow
def test_predict_writes_metric_depth_pngs_clouds_and_a_report(trained, tmp_path, capsys):
    images = trained["root"] / "sequences" / "00" / "image_2"
    out = tmp_path / "pred"
    assert main(["predict", "--checkpoint", str(trained["ckpt"]), str(images), "--out", str(out), "--pointcloud",
                 "--max-frames", "3", "--batch-size", "2"]) == 0
    err = capsys.readouterr().err
    assert "160x48 images: intrinsics: the checkpoint's training camera" in err
    report = json.loads((out / "predictions.json").read_text())
    assert report["n_frames"] == 3 and report["network_size"] == [40, 128]
    assert report["intrinsics"][0]["source"] == "checkpoint" and report["intrinsics"][0]["depth_scale"] == 1.0
    name = report["frames"][0]["name"]
    depth = np.load(out / f"{name}_depth.npy")
    assert depth.shape == (48, 160) and depth.dtype == np.float32 and (depth > 0).all()
    png = cv2.imread(str(out / f"{name}_depth.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and np.allclose(png / 256.0, depth, atol=1 / 512 + 1e-6)
    assert cv2.imread(str(out / f"{name}_depth_color.png")).shape[:2] == (48, 160 + 68)
    pts, _ = read_ply(out / f"{name}.ply")
    assert len(pts) == 48 * 160 and np.allclose(np.sort(pts[:, 2]), np.sort(depth.ravel()), rtol=1e-5)
    # the focal length of another camera: the depth scales by the ratio
    cam = json.loads((out / "predictions.json").read_text())["intrinsics"][0]["camera"]
    out2 = tmp_path / "pred2"
    assert main(["predict", "--checkpoint", str(trained["ckpt"]), str(images / f"{name}.png"), "--out", str(out2),
                 "--fx", str(2 * cam["fx"]), "--fy", str(2 * cam["fy"]), "--cx", str(cam["cx"]),
                 "--cy", str(cam["cy"])]) == 0
    assert np.allclose(np.load(out2 / f"{name}_depth.npy"), 2 * depth, rtol=1e-5)
    assert json.loads((out2 / "predictions.json").read_text())["intrinsics"][0]["depth_scale"] == pytest.approx(2.0)


@pytest.mark.slow
def test_predict_reads_a_video(trained, tmp_path):
    images = sorted((trained["root"] / "sequences" / "00" / "image_2").glob("*.png"))
    _write_video(tmp_path / "drive.avi", [cv2.imread(str(p)) for p in images])
    out = tmp_path / "pred"
    assert main(["predict", "--checkpoint", str(trained["ckpt"]), str(tmp_path / "drive.avi"), "--out", str(out),
                 "--every", "4"]) == 0
    report = json.loads((out / "predictions.json").read_text())
    assert [f["frame"] for f in report["frames"]] == [0, 4, 8] and report["frames"][1]["name"] == "drive_000004"
    # odometry streams the video frame by frame; --gt takes the same frames of the sequence's pose file
    vo = tmp_path / "vo"
    assert main(["odometry", "--checkpoint", str(trained["ckpt"]), str(tmp_path / "drive.avi"), "--out", str(vo),
                 "--every", "2", "--gt", str(trained["root"] / "poses" / "00.txt"), "--lengths", "10"]) == 0
    got = json.loads((vo / "odometry.json").read_text())
    assert got["positions"] == list(range(0, len(images), 2)) and len(read_poses(vo / "poses.txt")) == len(got["positions"])


@pytest.mark.slow
def test_odometry_equals_eval_vo_on_the_same_frames(trained, tmp_path, capsys):
    root, ckpt = trained["root"], str(trained["ckpt"])
    assert main(["eval-vo", "--checkpoint", ckpt, "--out", str(tmp_path / "ev"), "--data-root", str(root),
                 "--set", "data.test_sequences=[00]", "--set", "eval.vo_lengths=[10,20]"]) == 0
    ev = json.loads((tmp_path / "ev" / "vo_metrics.json").read_text())["00"]
    out = tmp_path / "vo"
    assert main(["odometry", "--checkpoint", ckpt, str(root / "sequences" / "00" / "image_2"), "--out", str(out),
                 "--gt", str(root / "poses" / "00.txt"), "--calib", str(root / "sequences" / "00" / "calib.txt"),
                 "--lengths", "10", "20", "--batch-size", "3"]) == 0
    assert np.allclose(read_poses(out / "poses.txt"), read_poses(tmp_path / "ev" / "00.txt"), atol=1e-6)
    got = json.loads((out / "odometry.json").read_text())["metrics"]
    assert got["t_err"] == pytest.approx(ev["t_err"], abs=1e-6) and got["ate"]["rmse"] == pytest.approx(
        ev["ate"]["rmse"], abs=1e-6)
    for name in ("trajectory.png", "vo_metrics.md", "00_trajectory.png"):
        assert (out / name).is_file(), name
    capsys.readouterr()


@pytest.mark.slow
def test_bad_inputs_exit_2_with_one_line_and_nothing_written(trained, tmp_path, capsys):
    ckpt, images = str(trained["ckpt"]), trained["root"] / "sequences" / "00" / "image_2"
    (tmp_path / "empty").mkdir()
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    (tmp_path / "junk.mp4").write_bytes(b"\0" * 64)
    cv2.VideoWriter(str(tmp_path / "none.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24)).release()
    from featrecon.checkpoint import save_checkpoint
    save_checkpoint(tmp_path / "desc.pt", {"kind": "descriptor", "step": 0, "config": {}, "models": {}})
    cases = [
        (["predict", "--checkpoint", ckpt, str(tmp_path / "empty")], "empty: folder has no images"),
        (["predict", "--checkpoint", ckpt, str(tmp_path / "broken.png")], "broken.png"),
        (["predict", "--checkpoint", ckpt, str(tmp_path / "junk.mp4")], "junk.mp4: not an image or video"),
        (["predict", "--checkpoint", ckpt, str(tmp_path / "none.avi")], "none.avi"),
        (["predict", "--checkpoint", str(tmp_path / "desc.pt"), str(images)], "desc.pt"),
        (["predict", "--checkpoint", str(tmp_path / "missing.pt"), str(images)], "missing.pt"),
        (["predict", "--checkpoint", ckpt, str(images), "--device", "cuda:7"], "--device=cuda:7"),
        (["predict", "--checkpoint", ckpt, str(images), "--every", "0"], "--every: expected an integer >= 1"),
        (["predict", "--checkpoint", ckpt, str(images), "--set", "data.width=64"], "--set data.width=64"),
        (["odometry", "--checkpoint", ckpt, str(images / "000000.png")], "odometry needs a folder of frames"),
        (["odometry", "--checkpoint", ckpt, str(images), "--gt", str(tmp_path / "missing.txt")], "missing.txt"),
    ]
    for args, needle in cases:
        out = tmp_path / "out"
        assert main(args + ["--out", str(out)]) == 2, args
        line = _error_line(capsys)
        assert needle in line, (args, line)
        assert not out.exists() and not list(tmp_path.glob(".out.*")), args  # nothing written, no temp folder left
    # an existing non-empty output folder is refused, then replaced only with --overwrite
    out = tmp_path / "kept"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    assert main(["predict", "--checkpoint", ckpt, str(images / "000000.png"), "--out", str(out)]) == 2
    assert "holds other files" in _error_line(capsys) and (out / "mine.txt").read_text() == "keep"
    assert main(["predict", "--checkpoint", ckpt, str(images / "000000.png"), "--out", str(out), "--overwrite"]) == 0
    assert not (out / "mine.txt").exists() and (out / "000000_depth.npy").is_file()
    assert (out.stat().st_mode & 0o777) == (0o777 & ~_umask())  # an ordinary folder, not mkdtemp's 0700
