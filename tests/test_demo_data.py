"""make demo's data stage: one ray cast per frame for both layouts (featrecon/demo.py)."""
from featrecon import demo
from featrecon.config import load_config
from featrecon.data import synthetic
from featrecon.data.kitti.odometry import find_sequences
from featrecon.data.posed_rgbd import read_scene


def test_demo_renders_the_kitti_layout_once_and_links_the_posed_twin(tmp_path, monkeypatch):
    cfg = load_config(demo.CONFIG, [f"data.cache_dir={tmp_path}", "data.synthetic.sequences=3",
                                    "data.synthetic.test_sequences=1", "data.synthetic.frames=3",
                                    "data.width=32", "data.height=16"])
    views = []
    real = synthetic.render_view
    monkeypatch.setattr(synthetic, "render_view", lambda *a, **k: views.append(1) or real(*a, **k))
    posed = demo._render_ground_truth(cfg, "posed_rgbd")
    assert len(views) == 3 * 3 * 2  # every sequence's frames, left and right, cast once
    kitti = [p.parent for p in tmp_path.glob("synth_*/synth.json") if p.parent != posed]
    assert len(kitti) == 1 and find_sequences(kitti[0]) == ["00", "01", "02"]
    assert sorted(p.name for p in posed.iterdir() if p.is_dir()) == ["00", "01"]  # the training sequences
    scene = read_scene(posed / "00")
    assert (posed / "00" / "rgb" / "left_000002.png").read_bytes() == \
        (kitti[0] / "sequences" / "00" / "image_2" / "000002.png").read_bytes()
    assert len(scene) > 0
    demo._render_ground_truth(cfg, "posed_rgbd")  # cached: nothing cast again
    assert len(views) == 18
