"""Benchmark: the feature loss's extractor time per step, with and without ``loss.options.fr.cache_mb``.

The ``make demo`` pattern without its data: a randomly initialised Weerasekera descriptor (the
demo's feature, same cost as a trained one) on ``--frames`` random left/right 256x80 frames per
sequence, ``--steps`` steps of batch 4, each sample's reference (left, t+1), temporal live view
(left, t) and stereo live view (right, t+1), the 12 images one call. Times the extractor alone,
every step (as the released code) and through the cache, in one run; prints the ratio.
Run: ``python bench/feature_cache.py [--steps 500] [--frames 600]``.
"""
from __future__ import annotations

import argparse
import time

import torch


def step_images(left, right, g, batch):
    """(12, 3, H, W) for ``batch`` random samples: references, temporal lives, stereo lives."""
    i = torch.randint(0, left.shape[0] - 1, (batch,), generator=g)
    return torch.cat([left[i + 1], left[i], right[i + 1]])


def run(extractor, left, right, steps, batch, cache=None) -> float:
    g = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            images = step_images(left, right, g, batch)
            extractor(images) if cache is None else cache(extractor, images)
    return time.perf_counter() - t0


def main(argv=None) -> dict:
    from featrecon.feature_cache import FeatureCache
    from featrecon_plugins.weerasekera.network import WeerasekeraDescriptor

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--frames", type=int, default=600, help="frames per camera (the demo: 4 x 150)")
    ap.add_argument("--batch", type=int, default=4)
    args = ap.parse_args(argv)
    torch.manual_seed(0)
    extractor = WeerasekeraDescriptor().eval()
    left, right = torch.rand(2, args.frames, 3, 80, 256).unbind(0)
    every = run(extractor, left, right, args.steps, args.batch)
    cache = FeatureCache(8 * 2 ** 30)
    cached = run(extractor, left, right, args.steps, args.batch, cache)
    out = {"steps": args.steps, "frames": args.frames, "threads": torch.get_num_threads(),
           "seconds_every_step": every, "seconds_cached": cached, "speedup": every / cached,
           "hits": cache.hits, "misses": cache.misses, "cache_mib": cache.nbytes / 2 ** 20}
    print(f"feature extractor over {args.steps} steps of {3 * args.batch} images at 256x80, "
          f"{args.frames} frames per camera, {out['threads']} torch threads")
    print("| what | seconds | per step |")
    print("|---|---|---|")
    print(f"| every step | {every:.1f} | {every / args.steps:.3f} |")
    print(f"| cached ({cache.misses} computed, {cache.hits} served, {out['cache_mib']:.0f} MiB) | {cached:.1f} | "
          f"{cached / args.steps:.3f} |")
    print(f"every step / cached: {out['speedup']:.2f}")
    return {"feature_cache": out}


if __name__ == "__main__":
    main()
