"""Renderer/warper agreement, as a picture: ``python examples/renderer_agreement.py [--out PNG]``.

Renders clean frames of the synthetic dataset at 608x160 and warps (a) the right image into the
left with the left ground-truth depth and the 0.54 m baseline, (b) left frame t into left
frame t+1 with the depth of t+1 and the ground-truth poses (the paper's live -> reference).
Prints, for seeds 0-3, the warped L1 error over the unwarped L1 error on the pixels with a
correspondence (in view, depth > 0, not occluded in the source) and on all pixels in view,
and writes one PNG: reference, warped source, |warped - reference| and |source - reference|
(both x10) for one frame of each pair.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from featrecon.data.synthetic import SynthConfig, build_sequence, render_frame
from featrecon.geometry import inverse_warp, visible_in_source


def warp(src, depth, K, T, src_depth):
    """-> warped (H, W, 3), in-view mask, corresponding mask (in view and not occluded in the source)."""
    chw = lambda a: torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))[None].double()  # noqa: E731
    Kt, Tt = torch.tensor(K)[None], torch.tensor(T)[None]
    d = torch.from_numpy(depth.astype(np.float64))[None, None]
    warped, valid = inverse_warp(chw(src), d, Tt, Kt)
    in_view = valid[0, 0].numpy() & (depth > 0)
    src_d = torch.from_numpy(src_depth.astype(np.float64))[None, None]
    corr = in_view & visible_in_source(d, src_d, Tt, Kt)[0, 0].numpy()
    return warped[0].numpy().transpose(1, 2, 0), in_view, corr


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="renderer_agreement.png")
    ap.add_argument("--seeds", type=int, default=4)
    args = ap.parse_args(argv)
    W, H, clean = 608, 160, SynthConfig(clean=True)
    rows = []
    print("| seed | stereo, corresponding | stereo, all in view | temporal, corresponding | temporal, all in view |")
    print("|---|---|---|---|---|")
    for seed in range(args.seeds):
        seq = build_sequence(seed, 0, 12, W, H, clean)
        ratios = {"stereo": [[], []], "temporal": [[], []]}
        for i in (2, 6, 9):
            a, b = render_frame(seq, i), render_frame(seq, i + 1)
            pairs = {"stereo": (b["right"], b["T_left_to_right"], b["depth_right"]),
                     "temporal": (a["left"], np.linalg.inv(a["T_world_left"]) @ b["T_world_left"], a["depth_left"])}
            for name, (src, T, src_depth) in pairs.items():
                w, in_view, corr = warp(src, b["depth_left"], b["K"], T, src_depth)
                err, base = np.abs(w - b["left"]).mean(-1), np.abs(src - b["left"]).mean(-1)
                ratios[name][0].append(err[corr].mean() / base[corr].mean())
                ratios[name][1].append(err[in_view].mean() / base[in_view].mean())
                if seed == 0 and i == 6:
                    x10 = lambda e: np.repeat(np.clip(10 * e * in_view, 0, 1)[..., None], 3, -1)  # noqa: E731
                    rows.append((name, np.concatenate([b["left"], w * in_view[..., None], x10(err), x10(base)], 0)))
        r = {k: [float(np.mean(v[0])), float(np.mean(v[1]))] for k, v in ratios.items()}
        print(f"| {seed} | {r['stereo'][0]:.3f} | {r['stereo'][1]:.3f} | {r['temporal'][0]:.3f} | "
              f"{r['temporal'][1]:.3f} |")
    panels = []
    for name, img in rows:
        img = (np.clip(img, 0, 1) * 255).astype(np.uint8)[..., ::-1].copy()
        for k, label in enumerate(("reference (left, t+1)", f"{name}: warped source", "|warped - ref| x10",
                                   "|source - ref| x10 (no warp)")):
            cv2.putText(img, label, (6, k * H + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 255), 1, cv2.LINE_AA)
        panels.append(img)
    out = Path(args.out)
    cv2.imwrite(str(out), np.concatenate(panels, 1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
