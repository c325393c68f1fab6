"""Benchmark: one full training step against the networks' forward+backward alone.

At 608x160, batch 4 on the machine it runs on (CPU by default): the Temporal objective with the
``rgb`` feature loss (stereo + temporal warps, image and feature L1, smoothness) versus
the depth and VO networks' forward+backward on the same inputs with a trivial loss.
``overhead = full / networks - 1`` is the cost of everything that is not the networks
(warps, losses, features, NaN handling, and the training-health numbers of
:mod:`featrecon.training.health`, computed here at every step although the trainer reads
them at log steps only); target <= 25 %. The step is the trainer's own
code (:class:`~featrecon.training.trainer.Trainer` built from the config, its
``_apply_step_sync_free`` or checked ``_apply_step``). Variants are measured in the same
run, each in its own process, and reported as images/s with their ratio to the first row,
"before": the step as it was before this speed work (foreach Adam with a host check for
NaN/Inf every step, glibc malloc's defaults, NCHW tensors). Each following row adds one
change: fused Adam with non-finite steps skipped on the device, malloc keeping freed memory
(featrecon/runtime.py), channels_last (the default now); then autocast (--amp) and
torch.compile (--compile) on top of the default.

    python bench/train_step.py [--device cpu|cuda] [--batch 4] [--repeats 5] [--compile] [--amp bf16]
    python -m bench.objectives [--batch 2] [--repeats 3]

``python -m bench.objectives`` prints what each objective option and feature costs: the step time
relative to the paper's objective (:mod:`bench.objectives`).
"""
from __future__ import annotations

import argparse
import time

import torch

from featrecon.config import load_config
from featrecon.features import FeatureContext, build_feature
from featrecon.models.loading import build_networks
from featrecon.plugins import plugin_context
from featrecon.training.health import training_health
from featrecon.training.system import DepthVOSystem, autocast_context


def make_batch(B, H, W, device, channels_last=False):
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[721.5 * W / 1242, 0, 609.6 * W / 1242], [0, 721.5 * H / 375, 172.9 * H / 375], [0, 0, 1]])
    T = torch.eye(4).repeat(B, 1, 1)
    T[:, 0, 3] = -0.54
    batch = {k: torch.rand(B, 3, H, W, generator=g) for k in ("ref", "live_stereo", "live_temporal")}
    batch.update(K=K.expand(B, 3, 3).clone(), K_stereo=K.expand(B, 3, 3).clone(), T_ref_to_stereo=T)
    mf = torch.channels_last if channels_last else torch.contiguous_format
    return {k: (v.to(device).contiguous(memory_format=mf) if v.dim() == 4 else v.to(device)) for k, v in batch.items()}


def build(device, feature="rgb", channels_last=False, compile_nets=False, overrides=()):
    cfg = load_config(None, [f"feature.name={feature}", *overrides])
    depth_net, vo_net = build_networks(cfg)
    plugins = plugin_context()
    fx = build_feature(plugins.features, feature, {"weights": ""}, FeatureContext(depth_net=depth_net))
    system = DepthVOSystem(cfg, depth_net, vo_net, fx).to(device)
    if channels_last:
        system.to(memory_format=torch.channels_last)
    if compile_nets:
        system.depth_net = torch.compile(system.depth_net)
        system.vo_net = torch.compile(system.vo_net)
    return system


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def time_fn(fn, device, repeats):
    fn()
    fn()  # warm-up (allocator, compile)
    best = float("inf")
    for _ in range(repeats):
        _sync(device)
        t0 = time.perf_counter()
        fn()
        _sync(device)
        best = min(best, time.perf_counter() - t0)
    return best


def trainer_for(device, overrides=()):
    """A real :class:`Trainer` (Temporal + rgb, 608x160 defaults) whose step code the bench times."""
    import tempfile

    from featrecon.training.trainer import Trainer

    cfg = load_config(None, ["feature.name=rgb", f"train.device={device}", *overrides])
    return Trainer(cfg, tempfile.mkdtemp(prefix="featrecon_bench_"), datasets=(None, None), quiet=True)


def variant(name, device, B, H, W, repeats, overrides=(), health=True):
    """Time the trainer's own step (forward, backward, NaN handling, Adam) and the networks alone."""
    tr = trainer_for(device, overrides)
    system, cl = tr.system, tr.cfg.train.channels_last
    system.train()
    batch = make_batch(B, H, W, device, cl)
    amp = tr.cfg.train.amp

    def full():
        with autocast_context(device, amp):
            total, terms, out = tr.model(batch)
        if tr.sync_free:
            tr._apply_step_sync_free(total)
        else:
            tr._apply_step(total, terms)
        if health:  # the trainer reads these at log steps only; here at every step (an upper bound)
            training_health(batch, out, system.depth_net)

    def nets_only():
        with autocast_context(device, amp):
            out = system.depth_net(batch["ref"])
            T = system.vo_net(batch["live_temporal"], batch["ref"])["T"]
            loss = out["inv_depth"].float().mean() + T.float().sum()
        tr.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        tr.optimizer.step()

    t_full = time_fn(full, device, repeats)
    t_nets = time_fn(nets_only, device, repeats)
    res = {"variant": name, "full_s": t_full, "nets_s": t_nets, "overhead": t_full / t_nets - 1,
           "images_per_s": B / t_full, "sync_free": tr.sync_free}
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
        full()
        _sync(device)
        res["peak_gpu_mib"] = torch.cuda.max_memory_allocated() / 2**20
    return res


def _run_variant_in_child(name, overrides, env_extra, args) -> dict:
    """One variant in a fresh process (its own allocator state and settings) -> result dict."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[1])
    cmd = [sys.executable, "-m", "bench.train_step", "--child", json.dumps([name, overrides]),
           "--device", args.device, "--batch", str(args.batch), "--width", str(args.width),
           "--height", str(args.height), "--repeats", str(args.repeats)]
    env = {**os.environ, **env_extra, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=root)
    lines = [x for x in proc.stdout.splitlines() if x.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"variant": name, "error": tail[:120]}
    return json.loads(lines[-1])


def main(argv=None) -> dict:
    import json

    from featrecon.runtime import keep_freed_memory

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--width", type=int, default=608)
    ap.add_argument("--height", type=int, default=160)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--compile", action="store_true", help="also measure torch.compile'd networks")
    ap.add_argument("--amp", default=None, help="also measure autocast in this dtype (bf16|fp16; CUDA)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)  # internal: one variant, JSON out
    args = ap.parse_args(argv)
    device = torch.device(args.device)
    B, H, W = args.batch, args.height, args.width
    if args.child:
        name, overrides = json.loads(args.child)
        tuned = keep_freed_memory()  # as the CLI does (a no-op under FEATRECON_MALLOC=system)
        res = variant(name, device, B, H, W, args.repeats, overrides)
        res["malloc_tuned"] = tuned
        print(json.dumps(res))
        return res
    # each variant runs in its own process. "before" is the step as it was before the speed
    # work: foreach Adam with a host check for NaN every step, glibc malloc's defaults
    system, nchw = {"FEATRECON_MALLOC": "system"}, "train.channels_last=false"
    variants = [("before: foreach Adam, host NaN checks, system malloc, NCHW",
                 ["train.fused_adam=false", nchw], system),
                ("+ fused Adam, sync-free step", [nchw], system),
                ("+ malloc keeps freed memory", [nchw], {}),
                ("default: + channels_last", [], {})]
    if args.amp:
        variants.append((f"default + {args.amp} autocast", [f"train.amp={args.amp}"], {}))
    if args.compile:
        variants.append(("compiled", ["train.compile=true"], {}))
        if args.amp:
            variants.append((f"compiled + {args.amp}", ["train.compile=true", f"train.amp={args.amp}"], {}))
    rows = [_run_variant_in_child(name, over, env, args) for name, over, env in variants]
    ok = [r for r in rows if "error" not in r]
    base = rows[0].get("images_per_s") or (ok[0]["images_per_s"] if ok else float("nan"))
    print(f"training step, Temporal + rgb feature, {W}x{H} batch {B} on {device} (best of {args.repeats}; "
          "each variant in its own process)")
    print("| variant | full step s | networks fwd+bwd+Adam s | non-network overhead | images/s | vs before |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['variant']} | unsupported: {r['error']} | | | | |")
            continue
        r["speedup"] = r["images_per_s"] / base
        print(f"| {r['variant']} | {r['full_s']:.3f} | {r['nets_s']:.3f} | {100 * r['overhead']:.1f} % | "
              f"{r['images_per_s']:.2f} | {r['speedup']:.2f}x |")
    print("target: non-network overhead <= 25 %")
    return {"train_step": rows}


if __name__ == "__main__":
    main()
