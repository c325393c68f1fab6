"""``python -m bench [--device cpu|cuda] [--quick]``: every benchmark of the project, one summary table.

Runs bench/warp.py, bench/loader.py, bench/train_step.py, bench/memory.py, bench/eval_vo.py,
bench/feature_cache.py and bench/render.py in this
process, each measuring its own ratios within one run, then prints one table of the
headline ratios and writes ``bench_results.json`` (or ``--json PATH``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from featrecon.io import atomic_write_text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", help="cpu | cuda (GPU variants of warp and train step)")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--json", default="bench_results.json")
    args = ap.parse_args(argv)
    reps = "2" if args.quick else "5"
    from bench import eval_vo, feature_cache, loader, memory, render, train_step, warp

    results, rows = {}, []
    t0 = time.time()
    print("== warp", flush=True)
    results.update(warp.main(["--device", args.device, "--repeats", reps]))
    for r in results["warp"]:
        rows.append((f"inverse_warp fwd C={r['C']}: kornia / ours", r["fwd_speedup_vs_kornia"],
                     ">= 3" if r["C"] == 3 else ">= 1.5"))
        rows.append((f"inverse_warp fwd C={r['C']}: ours / grid_sample floor", r["fwd_over_floor"], "<= 1.3"))
    print("\n== train step", flush=True)
    extra = ["--amp", "bf16", "--compile"] if args.device.startswith("cuda") else []
    results.update(train_step.main(["--device", args.device, "--repeats", reps, *extra]))
    ts = [r for r in results["train_step"] if "error" not in r]
    default = next((r for r in ts if r["variant"].startswith("default")), ts[0])
    rows.append(("train step 608x160 b4: non-network overhead (default)", default["overhead"], "<= 0.25"))
    for r in ts[1:]:
        rows.append((f"train step images/s: {r['variant']} / before", r["speedup"], "> 1"))
    if args.device == "cpu":
        print("\n== loader", flush=True)
        results.update(loader.main(["--epochs", "2" if args.quick else "3"]))
        rows.append(("loader 2 workers / CPU training step rate", results["loader"]["ratio_2_workers_over_train"],
                     ">= 2"))
    print("\n== memory", flush=True)
    results.update(memory.main(["--device", args.device, "--batches", *(["1", "4"] if args.quick else ["1", "2", "4", "8"])]))
    print("\n== eval_vo", flush=True)
    results["eval_vo"] = eval_vo.main(2 if args.quick else 3)
    rows.append(("kitti_odometry_errors 4541 frames: loop / vectorised", results["eval_vo"]["speedup"], ">= 20"))
    print("\n== feature cache", flush=True)
    results.update(feature_cache.main(["--steps", "200" if args.quick else "500"]))
    rows.append(("feature loss extractor, demo pattern: every step / loss.options.fr.cache_mb",
                 results["feature_cache"]["speedup"], "> 2"))
    if args.device == "cpu":
        print("\n== render", flush=True)
        results.update(render.main(["--frames", "100" if args.quick else "200"]))
        rows.append((f"synthetic render {results['render']['frames']} stereo frames 256x80, 2 workers: s / 60 s",
                     results["render"]["seconds_2_workers"] / 60.0, "< 1 (well under)"))
    print(f"\n== summary ({args.device}, {time.time() - t0:.0f} s)")
    print("| measurement | ratio | target |")
    print("|---|---|---|")
    for name, value, target in rows:
        print(f"| {name} | {value:.2f} | {target} |" if value is not None else f"| {name} | n/a | {target} |")
    atomic_write_text(args.json, json.dumps(results, indent=2, default=str) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
