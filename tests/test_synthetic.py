"""Synthetic renderer: determinism, KITTI layout, calibration, depth files, and agreement with the warper."""
import json

import numpy as np
import pytest
import torch

from featrecon.cli import main as cli_main
from featrecon.data import synthetic
from featrecon.data.image_io import read_depth_png, read_rgb
from featrecon.data.kitti.files import calib_matrix, read_calib, read_poses, read_times
from featrecon.data.synthetic import (SynthConfig, apply_nuisances, build_sequence, ensure_synthetic_dataset,
                                      render_dataset, render_frame)
from featrecon.errors import ConfigError
from featrecon.geometry import inverse_warp, visible_in_source

CLEAN = SynthConfig(clean=True)


def _chw(a):
    return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))[None].double()


def warp_errors(ref, src, depth, K, T, src_depth=None):
    """(warped error / unwarped error) over valid & depth > 0 pixels; also with occluded pixels removed.

    Occluded: the source's own depth at the projected point disagrees by > 2 % with the
    reprojected depth of the reference point (needs ``src_depth``; geometry.visible_in_source).
    """
    Kt, Tt = torch.tensor(K, dtype=torch.float64)[None], torch.tensor(T, dtype=torch.float64)[None]
    d = torch.from_numpy(np.asarray(depth, np.float64))[None, None]
    warped, valid = inverse_warp(_chw(src), d, Tt, Kt)
    m = valid[0, 0].numpy() & (depth > 0)
    err = np.abs(warped[0].numpy().transpose(1, 2, 0) - ref).mean(-1)
    base = np.abs(src - ref).mean(-1)
    ratio = err[m].mean() / base[m].mean()
    if src_depth is None:
        return ratio, None
    visible = m & visible_in_source(d, torch.from_numpy(np.asarray(src_depth, np.float64))[None, None], Tt,
                                    Kt)[0, 0].numpy()
    return ratio, err[visible].mean() / base[visible].mean()


def test_same_seed_same_arrays_other_seed_differs():
    a = render_frame(build_sequence(3, 1, 4, 64, 24), 2)
    b = render_frame(build_sequence(3, 1, 4, 64, 24), 2)
    c = render_frame(build_sequence(4, 1, 4, 64, 24), 2)
    for key in ("left", "right", "depth_left", "depth_right", "T_world_left"):
        assert np.array_equal(a[key], b[key]), key
    assert not np.array_equal(a["left"], c["left"])
    assert not np.array_equal(a["T_world_left"], c["T_world_left"])
    assert a["left"].dtype == np.float32 and a["left"].shape == (24, 64, 3)
    assert a["depth_left"].shape == (24, 64) and 0 <= a["left"].min() and a["left"].max() <= 1


def test_files_bit_identical_and_worker_count_irrelevant(tmp_path):
    render_dataset(tmp_path / "a", sequences=1, frames=3, width=48, height=16, seed=5, workers=1)
    render_dataset(tmp_path / "b", sequences=1, frames=3, width=48, height=16, seed=5, workers=2)
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) == 3 * 4 + 4
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_kitti_layout_calib_poses_times(tmp_path):
    W, H = 64, 24
    out = render_dataset(tmp_path, sequences=2, frames=3, width=W, height=H, seed=1)
    for seq in ("00", "01"):
        d = out / "sequences" / seq
        for sub in ("image_2", "image_3", "depth_2", "depth_3"):
            assert sorted(p.name for p in (d / sub).iterdir()) == ["000000.png", "000001.png", "000002.png"]
        assert read_rgb(d / "image_3" / "000002.png").shape == (H, W, 3)
        calib = read_calib(d / "calib.txt")
        assert {"P0", "P1", "P2", "P3", "Tr"} <= set(calib)
        P2, P3 = calib_matrix(calib, "P2", (3, 4)), calib_matrix(calib, "P3", (3, 4))
        assert (P2[0, 3] - P3[0, 3]) / P2[0, 0] == pytest.approx(0.54, abs=1e-9)
        # KITTI intrinsics scaled to the output size (the 2011_09_26 P_rect_02 values)
        np.testing.assert_allclose(P2[:, :3], [[721.5377 * W / 1242, 0, 609.5593 * W / 1242],
                                               [0, 721.5377 * H / 375, 172.854 * H / 375], [0, 0, 1]], rtol=1e-9)
        poses = read_poses(out / "poses" / f"{seq}.txt")
        assert poses.shape == (3, 4, 4)
        np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
        steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        assert np.all((steps >= 0.5 - 1e-6) & (steps <= 1.5 + 1e-6))  # KITTI-like speed, m per frame
        assert np.all(poses[1:, 2, 3] > 0)  # drives forward (+z of the first camera)
        np.testing.assert_allclose(read_times(d / "times.txt"), [0.0, 0.1, 0.2], atol=1e-9)
    meta = json.loads((out / "synth.json").read_text())
    assert meta["seed"] == 1 and meta["frames"] == 3 and meta["width"] == W and meta["format"] == "kitti_odometry"
    assert meta["config"]["baseline"] == 0.54 and meta["config"]["clean"] is False


def test_depth_png_round_trip_and_storable(tmp_path):
    out = render_dataset(tmp_path, sequences=1, frames=2, width=64, height=24, seed=2, config=CLEAN)
    seq = build_sequence(2, 0, 2, 64, 24, CLEAN)
    fr = render_frame(seq, 1)
    for cam, sub in (("left", "depth_2"), ("right", "depth_3")):
        d = read_depth_png(out / "sequences" / "00" / sub / "000001.png")
        assert np.abs(d - fr[f"depth_{cam}"]).max() <= 1 / 256
        assert (d > 0).all() and d.max() < 250  # every pixel hits something at a storable depth
    # clean images in the files are the 8-bit rounding of render_frame's arrays
    img = read_rgb(out / "sequences" / "00" / "image_2" / "000001.png")
    assert np.abs(img - fr["left"]).max() <= 0.5 / 255 + 1e-6


AGREE_W, AGREE_H = 608, 160  # the paper's training resolution


@pytest.mark.slow
def test_stereo_warp_agrees_with_renderer_through_files(tmp_path):
    """THE KEY TEST, stereo: right image warped into the left with the left GT depth, from files.

    Target: warped error < 10 % of the unwarped error on the pixels that have a
    correspondence (inside the right image, depth > 0, not occluded there). All pixels
    inside the image, occluded ones included, are bounded too (about 5 % are occluded).
    """
    out = render_dataset(tmp_path, sequences=1, frames=9, width=AGREE_W, height=AGREE_H, seed=0, config=CLEAN)
    d = out / "sequences" / "00"
    calib = read_calib(d / "calib.txt")
    P2, P3 = calib_matrix(calib, "P2", (3, 4)), calib_matrix(calib, "P3", (3, 4))
    K, b = P2[:, :3], (P2[0, 3] - P3[0, 3]) / P2[0, 0]
    T = np.eye(4)
    T[0, 3] = -b
    T_wrong = T.copy()
    T_wrong[0, 3] = -0.9 * b
    rs, masked, wrong = [], [], []
    for i in (0, 4, 8):
        left, right = read_rgb(d / "image_2" / f"{i:06d}.png"), read_rgb(d / "image_3" / f"{i:06d}.png")
        dl, dr = read_depth_png(d / "depth_2" / f"{i:06d}.png"), read_depth_png(d / "depth_3" / f"{i:06d}.png")
        r, rm = warp_errors(left, right, dl, K, T, dr)
        rs.append(r), masked.append(rm), wrong.append(warp_errors(left, right, dl, K, T_wrong)[0])
    print(f"stereo warp/unwarped error: {np.mean(masked):.3f} on corresponding pixels, {np.mean(rs):.3f} on all "
          f"in view; 10% wrong baseline: {np.mean(wrong):.3f}")
    assert np.mean(masked) < 0.10
    assert np.mean(rs) < 0.13
    assert np.mean(wrong) > 2 * np.mean(rs)


@pytest.mark.slow
def test_temporal_warp_agrees_with_renderer():
    """THE KEY TEST, temporal: left t warped into left t+1 (the paper's live -> reference) with the
    depth of t+1 and T = inv(T_w_t) @ T_w_t+1.

    Same target as stereo on corresponding pixels. All pixels in view are bounded more
    loosely: driving forward disoccludes more, and the live view (t) sees every surface
    from further away, i.e. with less detail than the reference has.
    """
    seq = build_sequence(0, 0, 12, AGREE_W, AGREE_H, CLEAN)
    rs, masked, wrong = [], [], []
    for i in (2, 6, 9):
        a, b = render_frame(seq, i), render_frame(seq, i + 1)
        T = np.linalg.inv(a["T_world_left"]) @ b["T_world_left"]
        r, rm = warp_errors(b["left"], a["left"], b["depth_left"], a["K"], T, a["depth_left"])
        T_wrong = T.copy()
        T_wrong[:3, 3] *= 0.8  # 20 % too short a step
        rs.append(r), masked.append(rm), wrong.append(warp_errors(b["left"], a["left"], b["depth_left"], a["K"],
                                                                   T_wrong)[0])
    print(f"temporal warp/unwarped error: {np.mean(masked):.3f} on corresponding pixels, {np.mean(rs):.3f} on all "
          f"in view; 20% short step: {np.mean(wrong):.3f}")
    assert np.mean(masked) < 0.10
    assert np.mean(rs) < 0.20
    assert np.mean(wrong) > 1.5 * np.mean(rs)


def test_footprint_steps_are_the_hits_of_the_neighbouring_rays():
    """Ray differentials: the footprint axes of a ground hit are exactly the moves of the hit point
    to the hits of the rays one pixel to the right and one pixel down (the ground is a plane)."""
    from featrecon.data.synthetic.shading import _MAX_STRETCH, _surface_steps
    # K: fx = fy = 300, cx = 160, cy = 50; camera 1.65 m above the ground (y down), level
    o = np.array([0.3, -1.65, 2.0])
    uv = np.array([[10.0, 70], [160, 99], [300, 62]])  # 12 rows below the horizon (v = 50) at most

    def ground(u, v):  # hit of the ray through pixel (u, v) with the plane y = 0
        d = np.stack([(u - 160) / 300.0, (v - 50) / 300.0, np.ones_like(u)], -1)
        return o + (1.65 / d[:, 1:2]) * d

    P = ground(uv[:, 0], uv[:, 1])
    d = np.stack([(uv[:, 0] - 160) / 300, (uv[:, 1] - 50) / 300, np.ones(3)], -1)
    n = np.tile([0.0, 1.0, 0.0], (3, 1))
    ju, jv = _surface_steps(o, P, n, d, np.tile([1 / 300, 0, 0], (3, 1)), np.tile([0, 1 / 300, 0], (3, 1)))
    np.testing.assert_allclose(ju, ground(uv[:, 0] + 1, uv[:, 1]) - P, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(jv, ground(uv[:, 0], uv[:, 1] + 1) - P, rtol=1e-9, atol=1e-12)
    assert np.all(np.linalg.norm(jv, axis=1) > np.linalg.norm(ju, axis=1))  # stretched along the view
    # 2 rows below the horizon the next row's hit is 1.65 * 300 * (1/2 - 1/3) = 82.5 m further: capped
    P = ground(np.array([100.0]), np.array([52.0]))
    d = (P - o) / (P - o)[:, 2:]
    _, jv = _surface_steps(o, P, n[:1], d, np.array([[1 / 300, 0, 0]]), np.array([[0, 1 / 300, 0]]))
    assert np.linalg.norm(jv) == pytest.approx(_MAX_STRETCH * (1 / 300) * (P - o)[0, 2], rel=1e-9)  # 30x frontal


def test_anisotropic_texture_filter_keeps_detail_across_the_major_axis():
    """A footprint 4 texels long in u and 1 texel wide in v averages a u-stripe pattern away but keeps
    v-stripes 4 texels apart (an isotropic filter of the major axis blurs both); a linear ramp
    comes back exactly whatever the footprint."""
    from featrecon.data.synthetic.textures import MAX_TAPS, Texture
    assert MAX_TAPS >= 2
    n = 64
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    u_stripes = Texture.from_image(np.repeat((xx % 2)[..., None], 3, -1), 1.0)
    v_stripes = Texture.from_image(np.repeat((yy % 4 < 2)[..., None].astype(float), 3, -1), 1.0)
    u = np.full(16, 20.0)
    v = np.linspace(8.0, 12.0, 16)
    ju, jv = np.tile([4.0, 0.0], (16, 1)), np.tile([0.0, 1.0], (16, 1))
    np.testing.assert_allclose(u_stripes.sample(u, v, ju, jv), 0.5, atol=1e-6)
    across = v_stripes.sample(u, v, ju, jv)[:, 0]
    assert across.max() - across.min() > 0.9
    iso = v_stripes.sample(u, v, ju, np.tile([0.0, 4.0], (16, 1)))[:, 0]
    assert iso.max() - iso.min() < 0.1
    ramp = Texture.from_image(np.repeat(((xx + 0.5) / n)[..., None], 3, -1), 1.0)
    x = np.linspace(12.0, 40.0, 16)
    np.testing.assert_allclose(ramp.sample(x, v, ju, jv)[:, 0], x / n, atol=1e-6)


def test_lens_blur_kernel_has_its_sigma_and_borders_see_beyond_the_image():
    from featrecon.data.synthetic.render import gaussian_kernel
    k = gaussian_kernel(0.8)
    x = np.arange(len(k)) - len(k) // 2
    assert k.sum() == pytest.approx(1.0) and np.sqrt((k * x ** 2).sum()) == pytest.approx(0.8, rel=0.01)
    assert gaussian_kernel(0.0).tolist() == [1.0]
    # a view rendered with the blur equals the centre of a wider blurred view: no padding at the border
    seq = build_sequence(1, 0, 2, 64, 24, CLEAN)
    from featrecon.data.synthetic.render import render_view
    T = seq.T_scene_left[1]
    img, _ = render_view(seq.scene, T, seq.K, 64, 24, 2, 0.0, 0.8)
    K2 = seq.K.copy()
    K2[:2, 2] += 4
    wide, _ = render_view(seq.scene, T, K2, 72, 32, 2, 0.0, 0.8)
    np.testing.assert_allclose(img, wide[4:-4, 4:-4], atol=1e-5)
    # and it is the sharp render convolved with the kernel (np.convolve along rows, then columns)
    sharp, _ = render_view(seq.scene, T, K2, 72, 32, 2, 0.0, 0.0)
    conv = np.apply_along_axis(lambda a: np.convolve(a, k, "same"), 1, sharp.astype(np.float64))
    conv = np.apply_along_axis(lambda a: np.convolve(a, k, "same"), 0, conv)
    np.testing.assert_allclose(img, conv[4:-4, 4:-4], atol=1e-5)
    assert np.abs(img - sharp[4:-4, 4:-4]).max() > 0.05  # the blur did something


def test_nuisances_match_their_definitions():
    img = np.full((21, 41, 3), 0.5, np.float32)
    rng = np.random.default_rng(0)
    gain = SynthConfig(noise=False, vignetting=False)
    np.testing.assert_allclose(apply_nuisances(img, np.log(1.3), rng, gain), 0.65, rtol=1e-6)
    vig = SynthConfig(noise=False, exposure=False, vignetting_strength=0.4)
    out = apply_nuisances(img, 0.0, rng, vig)
    assert out[10, 20, 0] == pytest.approx(0.5) and out[0, 0, 0] == pytest.approx(0.5 * 0.6, rel=1e-5)
    noisy = SynthConfig(exposure=False, vignetting=False, noise_sigma=0.01, shot_noise=0.02)
    big = np.full((200, 200, 3), 0.25, np.float32)
    std = (apply_nuisances(big, 0.0, rng, noisy) - 0.25).std()
    assert std == pytest.approx(np.sqrt(0.01 ** 2 + 0.02 ** 2 * 0.25), rel=0.05)
    assert np.array_equal(apply_nuisances(img, 0.7, rng, SynthConfig(clean=True)), img)


def test_default_config_changes_exposure_between_left_and_right():
    seq = build_sequence(0, 0, 3, 64, 24)
    assert np.all(seq.log_gain[:, 0] != seq.log_gain[:, 1])
    clean = build_sequence(0, 0, 3, 64, 24, CLEAN)
    assert np.all(clean.log_gain == 0)
    a, c = render_frame(seq, 1), render_frame(clean, 1)
    ratio = a["left"].mean() / c["left"].mean(), a["right"].mean() / c["right"].mean()
    assert abs(ratio[0] - ratio[1]) > 0.005  # left and right got different gains
    assert np.array_equal(a["depth_left"], c["depth_left"])  # nuisances never touch geometry


def test_textureless_fraction_and_scene_layout():
    plain = build_sequence(0, 0, 3, 32, 16, SynthConfig(textureless_fraction=1.0)).scene
    assert set(plain.w_mat) == {""}
    textured = build_sequence(0, 0, 3, 32, 16, SynthConfig(textureless_fraction=0.0)).scene
    assert "" not in set(textured.w_mat)
    # structures stay off the camera's lane |l| < 1.5 m along the driven part
    x, z = textured.b_c[:, 0], textured.b_c[:, 1]
    a, lat = textured.path.to_path_coords(x, z)
    near = (a > -5) & (a < 20)
    assert np.all(np.abs(lat[near]) > 1.5)


def test_ensure_renders_once_and_rerenders_incomplete(tmp_path, monkeypatch):
    kw = dict(sequences=1, frames=2, width=32, height=16, seed=7)
    p = ensure_synthetic_dataset(tmp_path, **kw)
    assert (p / "synth.json").is_file() and (p / "sequences" / "00" / "image_3" / "000001.png").is_file()
    assert [q.name for q in tmp_path.iterdir()] == [p.name]  # no temp folder left behind
    calls = []
    real = synthetic.render_dataset
    monkeypatch.setattr(synthetic, "render_dataset", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert ensure_synthetic_dataset(tmp_path, **kw) == p and calls == []
    (p / "synth.json").unlink()  # looks interrupted
    assert ensure_synthetic_dataset(tmp_path, **kw) == p and calls == [1]
    other = ensure_synthetic_dataset(tmp_path, **{**kw, "seed": 8})
    assert other != p and calls == [1, 1]


def test_cli_synth_and_bad_arguments(tmp_path, capsys):
    assert cli_main(["synth", "--out", str(tmp_path / "o"), "--sequences", "1", "--frames", "2",
                     "--width", "32", "--height", "16", "--clean"]) == 0
    assert "wrote 2 stereo frames" in capsys.readouterr().out
    assert json.loads((tmp_path / "o" / "synth.json").read_text())["config"]["clean"] is True
    assert cli_main(["synth", "--out", str(tmp_path / "p"), "--frames", "1"]) == 2
    assert "frames >= 2" in capsys.readouterr().err
    with pytest.raises(ConfigError):
        render_dataset(tmp_path / "q", format="tum")


def test_posed_rgbd_twin_links_a_kitti_render_byte_for_byte(tmp_path, monkeypatch):
    """A posed-RGB-D request whose frames a KITTI-layout render in the cache holds gives the files a
    direct render writes, without ray casting; a render of other parameters is not used."""
    from featrecon.errors import DataError

    kw = dict(frames=3, width=48, height=16, seed=2)
    direct = synthetic.render_dataset(tmp_path / "direct", sequences=2, workers=1, format="posed_rgbd", **kw)
    cache = tmp_path / "cache"
    kitti = ensure_synthetic_dataset(cache, sequences=3, **kw)
    clean = ensure_synthetic_dataset(cache, sequences=3, config=SynthConfig(clean=True), **kw)

    def no_ray_casting(*a, **k):
        raise AssertionError("ray cast although the KITTI-layout render holds these frames")

    monkeypatch.setattr(synthetic, "render_view", no_ray_casting)
    twin = ensure_synthetic_dataset(cache, sequences=2, format="posed_rgbd", **kw)
    names = sorted(p.relative_to(direct) for p in direct.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(twin) for p in twin.rglob("*") if p.is_file()) and len(names) == 30
    assert all((direct / n).read_bytes() == (twin / n).read_bytes() for n in names)
    with pytest.raises(AssertionError, match="ray cast"):  # no render of this config in the cache
        ensure_synthetic_dataset(cache, sequences=2, format="posed_rgbd", config=SynthConfig(clean=False,
                                 exposure=False), **kw)
    with pytest.raises(DataError, match="not a complete KITTI-layout render"):
        synthetic.render_dataset(tmp_path / "x", sequences=2, format="posed_rgbd", source=clean, **kw)
    with pytest.raises(DataError, match="at least 4 sequences"):
        synthetic.render_dataset(tmp_path / "y", sequences=4, format="posed_rgbd", source=kitti, **kw)


def test_turn_radius_and_straight_length_bound_the_road():
    rng = lambda: np.random.default_rng(5)  # noqa: E731
    default = synthetic.scene.RoadPath.generate(rng(), 2000.0, -120.0, np.radians(60))
    sharp = synthetic.scene.RoadPath.generate(rng(), 2000.0, -120.0, np.radians(60), (15.0, 20.0), (10.0, 12.0))
    for path, (r0, r1), (l0, l1) in ((default, (40, 90), (40, 120)), (sharp, (15, 20), (10, 12))):
        k = path.kappa[path.kappa != 0]
        assert len(k) > 5 and np.all((1 / np.abs(k) >= r0 - 1e-9) & (1 / np.abs(k) <= r1 + 1e-9))
        straights = path.length[1:-1][path.kappa[1:-1] == 0]  # the first and the last are special
        assert len(straights) > 3 and np.all((straights >= l0) & (straights <= l1))
    seq = build_sequence(0, 0, frames=40, config=SynthConfig(turn_radius_min=15, turn_radius_max=16))
    assert np.all(np.abs(seq.scene.path.kappa[seq.scene.path.kappa != 0]) > 1 / 16.01)
