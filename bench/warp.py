"""Benchmark: featrecon.geometry.inverse_warp vs kornia's warp_frame_depth vs grid_sample alone.

At B=4, 160x608 on the machine it runs on, for C=3 and C=32: forward and forward+backward times.
The floor is ``F.grid_sample`` on the very same sampling grid and the same (contiguous)
source: ``ours / floor`` is the cost of the geometry on top (below 1 when our warp's own
channels_last sampling beats the contiguous kernel). A second set of rows gives the source
in channels_last, as the feature maps of networks run in that format. All figures are
measured in one run; ratios are printed, not asserted.

    python bench/warp.py [--device cpu|cuda] [--repeats N]
"""
from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F

from featrecon.geometry import inverse_warp, sampling_grid, se3_exp


def _time(fn, repeats: int, device) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def _inputs(C, device, B=4, h=160, w=608):
    g = torch.Generator().manual_seed(0)
    src = torch.rand(B, C, h, w, generator=g).to(device)
    depth = (2 + 40 * torch.rand(B, 1, h, w, generator=g)).to(device)
    T = se3_exp(torch.randn(B, 6, generator=g) * 0.05).to(device)
    K = torch.tensor([[721.5 * w / 1242, 0, 609.6 * w / 1242], [0, 721.5 * h / 375, 172.9 * h / 375], [0, 0, 1]],
                     device=device).expand(B, 3, 3).contiguous()
    return src, depth, T, K


def bench_one(C: int, device, repeats: int) -> dict:
    from kornia.geometry.depth import warp_frame_depth

    src, depth, T, K = _inputs(C, device)
    # the floor: grid_sample on the exact grid our warp uses
    with torch.no_grad():
        grid = sampling_grid(depth, T, K)[0].contiguous()

    def floor():
        return F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)

    def ours():
        return inverse_warp(src, depth, T, K)[0]

    def kornia():
        return warp_frame_depth(src, depth, T, K)

    src_cl = src.contiguous(memory_format=torch.channels_last)  # feature maps of nets run in channels_last

    def floor_cl():
        return F.grid_sample(src_cl, grid, mode="bilinear", padding_mode="zeros", align_corners=True)

    def ours_cl():
        return inverse_warp(src_cl, depth, T, K)[0]

    res = {"C": C}
    with torch.no_grad():
        for name, fn in (("floor", floor), ("ours", ours), ("kornia", kornia), ("floor_cl", floor_cl),
                         ("ours_cl", ours_cl)):
            res[f"fwd_{name}_ms"] = _time(fn, repeats, device)
    src.requires_grad_(True)
    depth.requires_grad_(True)
    for name, fn in (("floor", floor), ("ours", ours), ("kornia", kornia)):
        def step(fn=fn):
            out = fn()
            out.sum().backward()
        res[f"fwdbwd_{name}_ms"] = _time(step, repeats, device)
    return res


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args(argv)
    from featrecon.runtime import keep_freed_memory

    tuned = keep_freed_memory()  # as featrecon's CLI does; FEATRECON_MALLOC=system to compare
    device = torch.device(args.device)
    rows = [bench_one(C, device, args.repeats) for C in (3, 32)]
    print(f"inverse_warp at B=4, 160x608 on {device} (best of {args.repeats}, ms; "
          f"malloc keeps freed memory: {'yes' if tuned else 'no'})")
    print("| C | pass | grid_sample floor | ours | kornia | kornia/ours | ours/floor |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        for p, label in (("fwd", "forward"), ("fwdbwd", "fwd+bwd")):
            f, o, k = r[f"{p}_floor_ms"], r[f"{p}_ours_ms"], r[f"{p}_kornia_ms"]
            r[f"{p}_speedup_vs_kornia"], r[f"{p}_over_floor"] = k / o, o / f
            print(f"| {r['C']} | {label} | {f:.2f} | {o:.2f} | {k:.2f} | {k / o:.2f}x | {o / f:.2f}x |")
    print("source already in channels_last (as the features of nets run with train.channels_last):")
    for r in rows:
        r["fwd_cl_over_floor_cl"] = r["fwd_ours_cl_ms"] / r["fwd_floor_cl_ms"]
        r["fwd_kornia_over_ours_cl"] = r["fwd_kornia_ms"] / r["fwd_ours_cl_ms"]
        print(f"| {r['C']} | forward, channels_last source | {r['fwd_floor_cl_ms']:.2f} | {r['fwd_ours_cl_ms']:.2f} | "
              f"{r['fwd_kornia_ms']:.2f} (contiguous) | {r['fwd_kornia_over_ours_cl']:.2f}x | "
              f"{r['fwd_cl_over_floor_cl']:.2f}x |")
    print("targets (forward): kornia/ours >= 3 at C=3, >= 1.5 at C=32; ours/floor <= 1.3")
    return {"warp": rows}


if __name__ == "__main__":
    main()
