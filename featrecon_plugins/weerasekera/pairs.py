"""The descriptor's training pairs from a posed RGB-D folder (format: :mod:`featrecon.data.posed_rgbd`).

Registered as the dataset ``posed_rgbd`` (pair schema) by this plugin's hook module; the sample
schema is in :mod:`featrecon.data.posed_rgbd`. Resizing to (width, height) scales K by the
:func:`featrecon.geometry.scale_intrinsics` rule; images use area interpolation, depth nearest.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from torch.utils.data import Dataset

from featrecon.data import schema
from featrecon.data.image_io import KITTI_DEPTH_SCALE, read_depth_png, read_rgb
from featrecon.data.posed_rgbd import ViewRecord, find_scenes, read_pairs, read_scene
from featrecon.errors import DataError

__all__ = ["PosedRGBDPairs"]


class PosedRGBDPairs(Dataset):
    """Pairs of every scene under ``root`` (schema: module docstring), in scene then pair order.

    Args:
        width, height: output size (None = each image's own size; both or neither).
        max_pairs: keep only the first ``max_pairs`` pairs.
    """

    depth_scale = KITTI_DEPTH_SCALE  # depth PNG value per metre

    def __init__(self, root, width: int | None = None, height: int | None = None, max_pairs: int | None = None):
        if (width is None) != (height is None):
            raise DataError(f"{root}: give both width and height, or neither")
        self.root, self.width, self.height = Path(root), width, height
        self.items = []
        for sd in find_scenes(self.root):
            recs = read_scene(sd)
            name = sd.relative_to(self.root).as_posix()
            self.items += [(name, recs[a], recs[b]) for a, b in read_pairs(sd, recs)]
        if max_pairs is not None:
            self.items = self.items[: int(max_pairs)]
        if not self.items:
            raise DataError(f"{self.root}: no pairs found")

    def __len__(self) -> int:
        return len(self.items)

    def _load(self, rec: ViewRecord, depth: bool):
        img = read_rgb(rec.rgb_path)
        h0, w0 = img.shape[:2]
        W, H = (w0, h0) if self.width is None else (self.width, self.height)
        K = schema.scale_K(rec.K, W / w0, H / h0)
        img = schema.resize_rgb(img, W, H)
        if not depth:
            return img, K, None
        dep = read_depth_png(rec.depth_path, self.depth_scale)
        if dep.shape != (h0, w0):
            raise DataError(f"{rec.depth_path}: depth is {dep.shape[1]}x{dep.shape[0]}, image {w0}x{h0}")
        if (W, H) != (w0, h0):
            dep = cv2.resize(dep, (W, H), interpolation=cv2.INTER_NEAREST)
        return img, K, dep

    def __getitem__(self, i: int) -> dict:
        scene, ref, src = self.items[i]
        img_r, K_r, dep = self._load(ref, True)
        img_s, K_s, _ = self._load(src, False)
        if img_s.shape != img_r.shape:
            raise DataError(f"{src.rgb_path}: size {img_s.shape[1]}x{img_s.shape[0]} differs from reference "
                            f"{ref.rgb_path}; pass width and height")
        T = np.linalg.inv(src.T_world_cam) @ ref.T_world_cam
        return {"ref": schema.to_chw(img_r), "src": schema.to_chw(img_s), "depth_ref": schema.to_chw(dep),
                "K_ref": schema.as_f32(K_r), "K_src": schema.as_f32(K_s), "T_ref_to_src": schema.as_f32(T),
                "meta": {"scene": scene, "ref": ref.name, "src": src.name}}
