"""Every training run writes TensorBoard events: the logged scalars, validation and panels,
read back with tensorboard's own reader."""
import json

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from featrecon.config import load_config
from featrecon.data.kitti.odometry import KittiOdometry
from featrecon.training.tensorboard import EVENTS_DIR
from featrecon.training.trainer import Trainer

W, H = 128, 40


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from featrecon.data.synthetic import render_dataset

    return render_dataset(tmp_path_factory.mktemp("tb") / "kitti", sequences=2, frames=4, width=W, height=H)


@pytest.mark.slow
def test_training_events_hold_the_logged_values(data, tmp_path):
    cfg = load_config(overrides=[f"data.width={W}", f"data.height={H}", "train.batch_size=1", "data.num_workers=0",
                                 "train.log_every=1", "train.val_every=2", "train.val_batches=1",
                                 "train.panel_every=2", "train.ckpt_every=1000", "model.encoder=resnet18",
                                 "train.steps=2", "loss.temporal=false"])
    datasets = (KittiOdometry(data, ["00"], W, H, depth_gt=False), KittiOdometry(data, ["01"], W, H))
    Trainer(cfg, tmp_path / "run", quiet=True, datasets=datasets).run()
    logged = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    val = [json.loads(x) for x in (tmp_path / "run" / "val.jsonl").read_text().splitlines()]
    acc = EventAccumulator(str(tmp_path / "run" / EVENTS_DIR), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    tags = acc.Tags()
    for name in ("loss", "ir", "ds", "lr"):
        events = acc.Scalars(name)
        assert [e.step for e in events] == [r["step"] for r in logged]
        assert [e.value for e in events] == pytest.approx([r[name] for r in logged], rel=1e-6)
    assert any(t.startswith("health/") for t in tags["scalars"])
    v = [r for r in val if r["step"] == 2][0]
    assert acc.Scalars("val/loss")[-1].value == pytest.approx(v["loss"], rel=1e-6)
    assert acc.Scalars("val/depth/cap50/abs_rel")[-1].value == pytest.approx(v["depth"]["cap50"]["abs_rel"], rel=1e-6)
    assert "panel" in tags["images"] and acc.Images("panel")[-1].step == 2
