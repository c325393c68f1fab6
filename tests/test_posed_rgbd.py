"""Posed RGB-D format: write/read round trip, default pairs, pair-sample geometry, errors."""
import numpy as np
import pytest
import torch

from featrecon.data.image_io import read_depth_png, read_rgb
from featrecon.data.posed_rgbd import View, find_scenes, read_pairs, read_scene, write_scene
from featrecon_plugins.weerasekera.pairs import PosedRGBDPairs
from featrecon.data.synthetic import SynthConfig, render_dataset
from featrecon.errors import DataError
from featrecon.geometry import inverse_warp, scale_intrinsics


def _pose(yaw, t):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = t
    return T


def _views(rng, n=3, h=12, w=20):
    K = np.array([[30.0, 0, 9.5], [0, 31.0, 5.5], [0, 0, 1]])
    out = []
    for i in range(n):
        rgb = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
        depth = None if i == 1 else np.round(rng.uniform(1, 50, (h, w)) * 256) / 256
        if depth is not None:
            depth[0, 0] = 0.0  # invalid pixel
        out.append(View(f"v{i}", rgb, depth, K, _pose(0.1 * i, [0.5 * i, 0.0, 1.0 * i])))
    return out


def test_write_read_round_trip(tmp_path):
    views = _views(np.random.default_rng(0))
    scene = tmp_path / "root" / "sceneA"
    write_scene(scene, views, pairs=[("v0", "v1"), ("v2", "v0")])
    assert (tmp_path / "root" / "format.json").is_file()
    lines = (scene / "views.txt").read_text().splitlines()
    assert lines[0].startswith("#") and len(lines) == 4 and len(lines[2].split()) == 19
    assert lines[2].split()[2] == "-"  # v1 has no depth
    recs = read_scene(scene)
    assert [r.name for r in recs] == ["v0", "v1", "v2"]
    for v, r in zip(views, recs):
        np.testing.assert_allclose(r.K, v.K, rtol=1e-8)
        np.testing.assert_allclose(r.T_world_cam, v.T_world_cam, atol=1e-8)
        assert np.array_equal(np.round(read_rgb(r.rgb_path) * 255).astype(np.uint8), v.rgb)
        if v.depth is None:
            assert r.depth_path is None
        else:
            assert np.array_equal(read_depth_png(r.depth_path), v.depth.astype(np.float32))
    assert read_pairs(scene, recs) == [(0, 1), (2, 0)]
    assert find_scenes(tmp_path / "root") == [scene]


def test_default_pairs_are_neighbours_of_views_with_depth(tmp_path):
    views = _views(np.random.default_rng(1), n=4)
    write_scene(tmp_path / "s", views)
    recs = read_scene(tmp_path / "s")
    # v1 has no depth: it is never a reference, but is a source of v0 and v2
    assert read_pairs(tmp_path / "s", recs) == [(0, 1), (2, 1), (2, 3), (3, 2)]


def test_pair_sample_schema_and_resize(tmp_path):
    views = _views(np.random.default_rng(2))
    write_scene(tmp_path / "scene", views, pairs=[("v2", "v1"), ("v0", "v2")])
    assert len(PosedRGBDPairs(tmp_path)) == 2
    ds = PosedRGBDPairs(tmp_path, width=10, height=6, max_pairs=1)
    assert len(ds) == 1
    s = ds[0]
    assert s["ref"].shape == (3, 6, 10) and s["src"].shape == (3, 6, 10) and s["depth_ref"].shape == (1, 6, 10)
    for k in ("ref", "src", "depth_ref", "K_ref", "K_src", "T_ref_to_src"):
        assert s[k].dtype == torch.float32, k
    assert s["meta"] == {"scene": "scene", "ref": "v2", "src": "v1"}
    expect_T = np.linalg.inv(views[1].T_world_cam) @ views[2].T_world_cam
    np.testing.assert_allclose(s["T_ref_to_src"].numpy(), expect_T, atol=1e-6)
    expect_K = scale_intrinsics(torch.tensor(views[2].K), 10 / 20, 6 / 12)
    np.testing.assert_allclose(s["K_ref"].numpy(), expect_K.numpy(), rtol=1e-6)
    assert set(np.unique(s["depth_ref"].numpy())) <= set(np.unique(views[2].depth.astype(np.float32)))  # nearest
    full = PosedRGBDPairs(tmp_path)[0]
    assert full["ref"].shape == (3, 12, 20)
    np.testing.assert_allclose(full["depth_ref"][0].numpy(), views[2].depth, atol=0)


def test_rendered_pairs_are_geometrically_consistent(tmp_path):
    render_dataset(tmp_path, sequences=1, frames=3, width=256, height=80, seed=0, config=SynthConfig(clean=True),
                   format="posed_rgbd")
    ds = PosedRGBDPairs(tmp_path)
    names = [(ds.items[i][1].name, ds.items[i][2].name) for i in range(len(ds))]
    assert ("left_000000", "right_000000") in names and ("left_000001", "left_000000") in names
    assert len(ds) == 3 * 2 + 2 * 2
    ratios = {}
    for i in range(len(ds)):
        s = ds[i]
        ref, src, d = s["ref"][None], s["src"][None], s["depth_ref"][None]
        warped, valid = inverse_warp(src, d, s["T_ref_to_src"][None], s["K_ref"][None], s["K_src"][None])
        m = (valid & (d > 0))[0, 0]
        err = (warped - ref).abs().mean(1)[0][m].mean()
        base = (src - ref).abs().mean(1)[0][m].mean()
        bad, _ = inverse_warp(src, d, torch.linalg.inv(s["T_ref_to_src"])[None], s["K_ref"][None])
        ratios[names[i]] = (float(err / base), float((bad - ref).abs().mean(1)[0][m].mean() / base))
    print({k: tuple(round(x, 3) for x in v) for k, v in ratios.items()})
    for (ref_name, src_name), (good, bad) in ratios.items():
        assert good < 0.45, (ref_name, src_name, good)
        assert bad > 2 * good  # the opposite transform is clearly wrong


def _scene(tmp_path):
    write_scene(tmp_path / "s", _views(np.random.default_rng(3)))
    return tmp_path / "s"


def test_malformed_views_line_names_file_and_line(tmp_path):
    s = _scene(tmp_path)
    lines = (s / "views.txt").read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:-1])  # 18 columns
    (s / "views.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"views\.txt:3: expected 19 columns.*got 18"):
        read_scene(s)
    with pytest.raises(DataError, match=r"views\.txt:3"):
        PosedRGBDPairs(tmp_path)


def test_pair_errors_name_file_and_line(tmp_path):
    s = _scene(tmp_path)
    (s / "pairs.txt").write_text("v0 v2\nv0 nope\n")
    with pytest.raises(DataError, match=r"pairs\.txt:2: unknown view 'nope'"):
        PosedRGBDPairs(tmp_path)
    (s / "pairs.txt").write_text("v1 v0\n")
    with pytest.raises(DataError, match=r"pairs\.txt:1: reference view 'v1' has no depth"):
        PosedRGBDPairs(tmp_path)
    with pytest.raises(DataError, match="unknown view"):
        write_scene(tmp_path / "t", _views(np.random.default_rng(4)), pairs=[("v0", "zz")])


def test_missing_files_and_bad_marker(tmp_path):
    s = _scene(tmp_path)
    (s / "rgb" / "v2.png").unlink()
    with pytest.raises(DataError, match=r"views\.txt:4: file .*v2\.png not found"):
        read_scene(s)
    (tmp_path / "format.json").write_text('{"format": "other", "version": 1}')
    with pytest.raises(DataError, match="format.json"):
        PosedRGBDPairs(tmp_path)
    with pytest.raises(DataError, match="no posed RGB-D scenes"):
        PosedRGBDPairs(tmp_path / "s" / "rgb")
