"""Experiment (not used by featrecon): can any kernel bring the C=3 warp within 1.3x of grid_sample?

At B=4, 160x608, C=3 on this CPU, forward only, no autograd, best of N (ms):

* ``floor``: ``F.grid_sample`` on a ready-made grid (what bench/warp.py compares with);
* ``eager``: :func:`featrecon.geometry.inverse_warp` as shipped (geometry + grid_sample + mask);
* ``inductor geometry``: :func:`featrecon.geometry.sampling_grid` through ``torch.compile``
  (one fused, vectorised C++ kernel), then grid_sample;
* ``C++ geometry``: a hand-written, SIMD-annotated C++ loop (``-O3 -march=native``) that
  writes the grid and the mask into preallocated tensors, then grid_sample; its own time is
  printed too;
* ``C++ fused``: geometry and bilinear sampling in one scalar C++ loop (no grid in memory).

The C++ variants are built with ``torch.utils.cpp_extension.load_inline`` (needs a C++
compiler and ninja; about 30 s the first time). Run: ``python bench/warp_kernels.py``
(kept out of ``python -m bench``: it is an experiment, not a target).
"""
from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F

_CPP = r"""
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <cmath>

// depth (B,1,h,w), M (B,3,3) and t (B,3) map reference pixels (u, v, 1) * z to normalised
// source coordinates; writes grid (B,h,w,2) and valid (B,1,h,w) like featrecon's inverse_warp.
void geometry_out(torch::Tensor depth, torch::Tensor M, torch::Tensor t, torch::Tensor grid, torch::Tensor valid,
                  double eps, double lim) {
  const int64_t B = depth.size(0), h = depth.size(2), w = depth.size(3);
  const float* D = depth.data_ptr<float>(); const float* Mp = M.data_ptr<float>(); const float* tp = t.data_ptr<float>();
  float* G = grid.data_ptr<float>(); uint8_t* V = reinterpret_cast<uint8_t*>(valid.data_ptr<bool>());
  const float fe = static_cast<float>(eps), fl = static_cast<float>(lim);
  at::parallel_for(0, B * h, 16, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const int64_t b = r / h; const float y = static_cast<float>(r % h);
      const float* m = Mp + b * 9; const float* tt = tp + b * 3;
      const float a0 = m[1] * y + m[2], a1 = m[4] * y + m[5], a2 = m[7] * y + m[8];
      const float m0 = m[0], m3 = m[3], m6 = m[6], t0 = tt[0], t1 = tt[1], t2 = tt[2];
      const float* __restrict dr = D + r * w; float* __restrict gr = G + r * w * 2;
      uint8_t* __restrict vr = V + r * w;
      #pragma omp simd
      for (int64_t x = 0; x < w; ++x) {
        const float X = static_cast<float>(x), z = dr[x];
        const float pz = (m6 * X + a2) * z + t2;
        const float zc = std::fmax(pz, fe);
        const float gx = ((m0 * X + a0) * z + t0) / zc, gy = ((m3 * X + a1) * z + t1) / zc;
        gr[2 * x] = gx; gr[2 * x + 1] = gy;
        vr[x] = static_cast<uint8_t>((pz > fe) & (std::fabs(gx) <= fl) & (std::fabs(gy) <= fl));
      }
    }
  });
}

// source (B,C,hs,ws) contiguous; M (B,3,3), t (B,3) in source pixel units; zeros outside.
std::vector<torch::Tensor> fused(torch::Tensor src, torch::Tensor depth, torch::Tensor M, torch::Tensor t, double eps) {
  const int64_t B = src.size(0), C = src.size(1), hs = src.size(2), ws = src.size(3);
  const int64_t h = depth.size(2), w = depth.size(3), plane = hs * ws, oplane = h * w;
  auto out = torch::empty({B, C, h, w}, src.options());
  auto valid = torch::empty({B, 1, h, w}, src.options().dtype(torch::kBool));
  const float* S = src.data_ptr<float>(); const float* D = depth.data_ptr<float>();
  const float* Mp = M.data_ptr<float>(); const float* tp = t.data_ptr<float>();
  float* O = out.data_ptr<float>(); bool* V = valid.data_ptr<bool>();
  const float fe = static_cast<float>(eps), xmax = static_cast<float>(ws - 1), ymax = static_cast<float>(hs - 1);
  const float tol = 1e-5f;
  at::parallel_for(0, B * h, 8, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      const int64_t b = r / h, row = r % h; const float y = static_cast<float>(row);
      const float* m = Mp + b * 9; const float* tt = tp + b * 3;
      const float a0 = m[1] * y + m[2], a1 = m[4] * y + m[5], a2 = m[7] * y + m[8];
      const float* dr = D + r * w; const float* Sb = S + b * C * plane;
      float* Ob = O + b * C * oplane + row * w; bool* vr = V + r * w;
      for (int64_t x = 0; x < w; ++x) {
        const float X = static_cast<float>(x), z = dr[x];
        const float pz = (m[6] * X + a2) * z + tt[2];
        const float zc = pz > fe ? pz : fe;
        const float sx = ((m[0] * X + a0) * z + tt[0]) / zc, sy = ((m[3] * X + a1) * z + tt[1]) / zc;
        vr[x] = (pz > fe) & (sx >= -tol) & (sx <= xmax + tol) & (sy >= -tol) & (sy <= ymax + tol);
        const bool near = sx > -2.f && sx < xmax + 2.f && sy > -2.f && sy < ymax + 2.f;
        const float fx0 = near ? std::floor(sx) : -4.f, fy0 = near ? std::floor(sy) : -4.f;
        const float ax = sx - fx0, ay = sy - fy0;
        const int64_t x0 = static_cast<int64_t>(fx0), y0 = static_cast<int64_t>(fy0);
        const bool ix0 = x0 >= 0 && x0 < ws, ix1 = x0 + 1 >= 0 && x0 + 1 < ws;
        const bool iy0 = y0 >= 0 && y0 < hs, iy1 = y0 + 1 >= 0 && y0 + 1 < hs;
        const float w00 = (1 - ax) * (1 - ay), w01 = ax * (1 - ay), w10 = (1 - ax) * ay, w11 = ax * ay;
        const int64_t i00 = y0 * ws + x0;
        for (int64_t c = 0; c < C; ++c) {
          const float* Sc = Sb + c * plane;
          float acc = 0.f;
          if (ix0 && iy0) acc += w00 * Sc[i00];
          if (ix1 && iy0) acc += w01 * Sc[i00 + 1];
          if (ix0 && iy1) acc += w10 * Sc[i00 + ws];
          if (ix1 && iy1) acc += w11 * Sc[i00 + ws + 1];
          Ob[c * oplane + x] = acc;
        }
      }
    }
  });
  return {out, valid};
}
"""


def _best(fn, repeats: int) -> float:
    for _ in range(3):
        fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args(argv)
    import sys
    from pathlib import Path

    from torch.utils.cpp_extension import load_inline

    sys.path.insert(0, str(Path(__file__).resolve().parent))  # run as a script: bench/ itself
    from warp import _inputs
    from featrecon.geometry import inverse_warp, sampling_grid
    from featrecon.runtime import keep_freed_memory

    keep_freed_memory()
    t0 = time.time()
    ext = load_inline("featrecon_warp_kernels_experiment", _CPP, functions=["geometry_out", "fused"],
                      extra_cflags=["-O3", "-march=native", "-fopenmp-simd"], verbose=False)
    print(f"C++ kernels built/loaded in {time.time() - t0:.0f} s")
    src, depth, T, K = _inputs(3, torch.device("cpu"))
    B, _, h, w = depth.shape
    N = torch.tensor([[2.0 / (w - 1), 0, -1], [0, 2.0 / (h - 1), -1], [0, 0, 1]])
    Kinv = torch.linalg.inv(K)
    M, t = N @ K @ T[:, :3, :3] @ Kinv, (N @ K @ T[:, :3, 3:])[..., 0].contiguous()
    Mpix, tpix = (K @ T[:, :3, :3] @ Kinv).contiguous(), (K @ T[:, :3, 3:])[..., 0].contiguous()
    compiled = torch.compile(sampling_grid, dynamic=False)
    grid_buf, valid_buf = torch.empty(B, h, w, 2), torch.empty(B, 1, h, w, dtype=torch.bool)
    res = {}
    with torch.no_grad():
        ref, ref_valid = inverse_warp(src, depth, T, K)
        grid = sampling_grid(depth, T, K)[0].contiguous()
        ext.geometry_out(depth, M.contiguous(), t, grid_buf, valid_buf, 1e-6, 1 + 1e-5)
        fused_out, fused_valid = ext.fused(src, depth, Mpix, tpix, 1e-6)
        agree = ref_valid & fused_valid
        checks = {"C++ geometry grid": (grid_buf - grid).abs().max().item(),
                  "C++ fused output (valid pixels)": ((fused_out - ref).abs() * agree).max().item(),
                  "inductor grid": (compiled(depth, T, K)[0] - grid).abs().max().item()}
        for name, diff in checks.items():
            print(f"max |{name} - eager| = {diff:.2e}")

        def cpp_geometry():
            ext.geometry_out(depth, M, t, grid_buf, valid_buf, 1e-6, 1 + 1e-5)
            return F.grid_sample(src, grid_buf, mode="bilinear", padding_mode="zeros", align_corners=True)

        timed = {
            "floor: grid_sample on a ready grid": lambda: F.grid_sample(src, grid, align_corners=True),
            "eager inverse_warp (shipped)": lambda: inverse_warp(src, depth, T, K),
            "inductor geometry + grid_sample": lambda: F.grid_sample(src, compiled(depth, T, K)[0],
                                                                     align_corners=True),
            "C++ geometry + grid_sample": cpp_geometry,
            "  of which C++ geometry alone": lambda: ext.geometry_out(depth, M, t, grid_buf, valid_buf, 1e-6,
                                                                      1 + 1e-5),
            "C++ fused geometry + bilinear (scalar)": lambda: ext.fused(src, depth, Mpix, tpix, 1e-6),
        }
        for name, fn in timed.items():
            res[name] = _best(fn, args.repeats)
    floor = res["floor: grid_sample on a ready grid"]
    print(f"C=3 warp kernels at B=4, 160x608 ({torch.get_num_threads()} threads, best of {args.repeats})")
    print("| variant | ms | / floor |")
    print("|---|---|---|")
    for name, ms in res.items():
        print(f"| {name} | {ms:.2f} | {ms / floor:.2f}x |")
    return {"warp_kernels": res}


if __name__ == "__main__":
    main()
