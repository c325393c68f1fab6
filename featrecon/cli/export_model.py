"""``featrecon export``: the trained depth net (or VO net) of a checkpoint as TorchScript or ONNX.

``featrecon export --checkpoint CKPT --format torchscript|onnx --out FILE [--vo] [--device cpu] [--opset N]``

The export takes the checkpoint's training size (``data.height`` x ``data.width``) with a free
batch size; RGB in [0, 1] goes in (normalisation is inside the graph). Depth: ``image`` ->
``depth`` (metres); ``--vo``: ``live``, ``ref`` -> ``T`` (4x4, T_ref_to_live), ``pose_vec``.
Before the file is written the export is loaded back and compared with the eager network
at two batch sizes (ONNX: in onnxruntime, when installed); the one line printed gives the
largest differences. A failed export or check leaves an existing ``--out`` untouched.
Exit 0, or 2 on bad input (:mod:`featrecon.export`).
"""
from __future__ import annotations

from featrecon.commands import positive_int
from featrecon.errors import ConfigError

NAME = "export"
HELP = "export the depth net (or --vo the VO net) of a checkpoint as TorchScript or ONNX, checked against eager"
EXAMPLE = "featrecon export --checkpoint runs/baseline/latest.pt --format onnx --out deploy/depth.onnx"
SET_HELP = "not used: export takes no config overrides (the networks come from the checkpoint)"


def add_arguments(parser) -> None:
    parser.add_argument("--checkpoint", required=True, metavar="CKPT", help="a featrecon training checkpoint (.pt)")
    parser.add_argument("--format", required=True, metavar="FMT",
                        help="torchscript (torch.jit.load) or onnx (needs the onnx package; featrecon[onnx])")
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="file to write (its folder is created if missing; an existing file is replaced "
                             "only once the export has passed its check)")
    parser.add_argument("--vo", action="store_true",
                        help="export the VO net (live, ref -> T, pose_vec) instead of the depth net")
    parser.add_argument("--device", default="cpu",
                        help="cpu | cuda | cuda:N: where the export is traced and checked (default cpu)")
    parser.add_argument("--opset", type=positive_int, metavar="N", help="ONNX opset (default 17; --format onnx only)")


def run(args) -> int:
    if args.overrides:
        raise ConfigError(f"--set {args.overrides[0]}: export takes no config overrides "
                          "(the networks come from the checkpoint)")
    # lazy: keeps featrecon --help free of torch
    from featrecon.export import export_model, parity_line

    report = export_model(args.checkpoint, args.format, args.out, vo=args.vo, device=args.device, opset=args.opset)
    print(parity_line(report))
    return 0
