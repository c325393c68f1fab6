"""Test helper: a tiny Temporal checkpoint (resnet18, 128x40 input) trained 2 steps on one rendered
sequence at 160x48 (~5 m per frame, so 10-100 m odometry segments exist), with its data."""
from pathlib import Path

from featrecon.config import Config
from featrecon.data.synthetic import SynthConfig, render_dataset


def tiny_temporal_checkpoint(base: Path, frames: int, grid_frames: int = 4) -> dict:
    """``{"root": the KITTI-odometry-layout data, "ckpt": latest.pt, "base": base}``."""
    from featrecon.training.trainer import Trainer

    root = render_dataset(base / "data", sequences=1, frames=frames, width=160, height=48, seed=3,
                          config=SynthConfig(speed_min=4.5, speed_max=5.5))
    cfg = Config()
    cfg.data.dataset, cfg.data.root = "kitti_odometry", str(root)
    cfg.data.train_sequences, cfg.data.test_sequences = ["00"], ["00"]
    cfg.data.width, cfg.data.height, cfg.data.num_workers = 128, 40, 0
    cfg.model.encoder = "resnet18"
    cfg.train.steps, cfg.train.batch_size, cfg.train.val_every, cfg.train.panel_every = 2, 1, 0, 0
    cfg.eval.grid_frames = grid_frames
    summary = Trainer(cfg, base / "run", quiet=True).run()
    assert summary["finished"]
    return {"root": root, "ckpt": base / "run" / "latest.pt", "base": base}
