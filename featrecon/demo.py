"""``make demo``: the main job on the built-in synthetic data, end to end on the CPU.

1. render the synthetic stereo video (cached) and its ground-truth posed RGB-D twin;
2. train the Weerasekera-style descriptor on the ground truth of the training sequences;
3. train Temporal + descriptor feature loss (configs/demo.yaml);
4. evaluate depth (both caps, no median scaling) and VO on the held-out sequences;
5. print the tables and the paths of the pictures.

Re-running skips finished steps and resumes interrupted ones. Output: ``runs/demo`` (or
``$FEATRECON_DEMO_OUT``); ``FEATRECON_DEMO_STEPS`` overrides both training budgets (a smoke test).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from featrecon.config import load_config

ROOT = Path(__file__).resolve().parents[1]


def _stage(title: str) -> None:
    print(f"\n=== {title}", flush=True)


def _finished(run: Path) -> bool:
    return (run / "summary.json").exists()


def main(argv=None) -> int:
    from featrecon.data.builtin import default_cache_dir
    from featrecon.data.synthetic import SynthConfig, ensure_synthetic_dataset
    from featrecon.evaluation.depth_eval import evaluate_depth_checkpoint
    from featrecon.evaluation.depth_metrics import metrics_markdown
    from featrecon.evaluation.vo_eval import evaluate_vo_checkpoint
    from featrecon.evaluation.vo_report import vo_markdown
    from featrecon.training.descriptor import DescriptorTrainer
    from featrecon.training.trainer import Trainer

    out = Path(os.environ.get("FEATRECON_DEMO_OUT", "runs/demo"))
    overrides = []
    if os.environ.get("FEATRECON_DEMO_STEPS"):
        n = int(os.environ["FEATRECON_DEMO_STEPS"])
        overrides += [f"train.steps={n}", f"descriptor.steps={n}"]
    cfg = load_config(ROOT / "configs" / "demo.yaml", overrides)
    t0 = time.time()
    sc = cfg.data.synthetic
    n_train = sc.sequences - sc.test_sequences

    _stage(f"1/4 synthetic ground truth for the descriptor ({n_train} training sequences, posed RGB-D)")
    posed = ensure_synthetic_dataset(default_cache_dir(cfg.data), sequences=n_train, frames=sc.frames,
                                     width=cfg.data.width, height=cfg.data.height, seed=sc.seed,
                                     config=SynthConfig(clean=sc.clean), format="posed_rgbd")
    print(f"posed RGB-D: {posed}")

    _stage(f"2/4 descriptor training ({cfg.descriptor.steps} steps)")
    desc_run = out / "descriptor"
    if not _finished(desc_run):
        dcfg = load_config(ROOT / "configs" / "demo.yaml", overrides + [f"data.root={posed}",
                                                                        "data.dataset=posed_rgbd"])
        DescriptorTrainer(dcfg, desc_run, resume=(desc_run / "latest.pt").exists()).run()
    else:
        print(f"done already: {desc_run}")

    _stage(f"3/4 Temporal + feature loss '{cfg.feature.name}' ({cfg.train.steps} steps, "
           f"{cfg.data.width}x{cfg.data.height}, batch {cfg.train.batch_size})")
    run = out / "temporal_feat"
    cfg.feature.weights = str(desc_run / "latest.pt")
    if not _finished(run):
        Trainer(cfg, run, resume=(run / "latest.pt").exists()).run()
    else:
        print(f"done already: {run}")

    _stage("4/4 evaluation on the held-out synthetic sequences")
    ckpt = run / "latest.pt"
    depth = evaluate_depth_checkpoint(ckpt, out_dir=out / "eval_depth", progress=False)
    vo = evaluate_vo_checkpoint(ckpt, out_dir=out / "eval_vo", progress=False)

    print("\nDepth (synthetic held-out sequences, no median scaling):")
    print(metrics_markdown(depth))
    rows = [(seq, r) for seq, r in vo["sequences"].items() if r.get("has_gt")]
    print("\nVisual odometry:")
    print(vo_markdown(rows) if rows else "(no ground-truth poses)")
    pictures = sorted((run / "panels").glob("*.png"))[-1:] + sorted((out / "eval_depth").glob("*.png")) + \
        sorted((out / "eval_vo").glob("*.png"))
    print("\nPictures:")
    for p in pictures:
        print(f"  {p}")
    print(f"\nrun directory: {run}   (total {time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
