"""featrecon.evaluation: depth metrics (Eigen protocol), KITTI odometry metrics, reports.

Plots (:mod:`featrecon.evaluation.plots`) and reports (:mod:`featrecon.evaluation.vo_report`)
are imported on demand; the metrics need numpy only.
"""
from featrecon.evaluation.depth_metrics import (
    CAPS, DEPTH_METRICS, depth_errors, evaluate_depth, garg_crop_mask, metrics_markdown,
    resize_prediction,
)
from featrecon.evaluation.odometry import (
    KITTI_LENGTHS, align_trajectory, ate, chain_relative_poses, kitti_odometry_errors,
    kitti_odometry_errors_loop, trajectory_distances, umeyama,
)

__all__ = [
    "CAPS", "DEPTH_METRICS", "depth_errors", "evaluate_depth", "garg_crop_mask", "metrics_markdown",
    "resize_prediction", "KITTI_LENGTHS", "align_trajectory", "ate", "chain_relative_poses",
    "kitti_odometry_errors", "kitti_odometry_errors_loop", "trajectory_distances", "umeyama",
]
