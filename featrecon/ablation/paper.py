"""The paper's own KITTI numbers (Zhan et al. 2018, Section 4), for reference columns only.

Depth: Eigen split test set, metric order of
:data:`featrecon.evaluation.depth_metrics.DEPTH_METRICS` (abs rel, sq rel, rmse, rmse
log, a1, a2, a3). The ablation table is at the 50 m cap; at 80 m the paper reports only
Temporal and Full-NYUv2. VO: KITTI odometry sequences 09 and 10, (t_err %, r_err deg/100 m).
"""
from __future__ import annotations

__all__ = ["PAPER_DEPTH", "PAPER_VO", "PAPER_LABEL"]

PAPER_LABEL = {"cap50": "paper (KITTI, Eigen, 50 m)", "cap80": "paper (KITTI, Eigen, 80 m)",
               "vo": "paper (KITTI odometry 09 / 10)"}

PAPER_DEPTH = {
    "cap50": {
        "baseline": (0.143, 0.859, 4.310, 0.229, 0.802, 0.933, 0.973),
        "temporal": (0.135, 0.905, 4.366, 0.225, 0.818, 0.937, 0.973),
        "imagenet_feat": (0.136, 0.880, 4.390, 0.230, 0.823, 0.935, 0.970),
        "kitti_feat": (0.130, 0.860, 4.271, 0.221, 0.831, 0.938, 0.973),
        "nyuv2_feat": (0.132, 0.906, 4.279, 0.220, 0.831, 0.939, 0.974),
        "full_nyuv2": (0.128, 0.815, 4.204, 0.216, 0.835, 0.941, 0.975),
        "baseline2": (0.155, 1.307, 4.560, 0.242, 0.805, 0.928, 0.968),
        "temporal2": (0.141, 0.998, 4.354, 0.232, 0.814, 0.932, 0.971),
        "depth_feat": (0.142, 0.956, 4.377, 0.230, 0.817, 0.934, 0.971),
        "full_depth": (0.137, 0.893, 4.348, 0.228, 0.821, 0.935, 0.971),
    },
    "cap80": {
        "temporal": (0.144, 1.391, 5.869, 0.241, 0.803, 0.928, 0.969),
        "full_nyuv2": (0.135, 1.132, 5.585, 0.229, 0.820, 0.933, 0.971),
    },
}

#: row -> {sequence: (t_err %, r_err deg/100 m)}
PAPER_VO = {
    "temporal": {"09": (11.93, 3.91), "10": (12.45, 3.46)},
    "full_nyuv2": {"09": (11.92, 3.60), "10": (12.62, 3.43)},
}
