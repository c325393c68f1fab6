"""Deployable copies of a trained checkpoint's networks: TorchScript or ONNX, checked against eager.

:func:`export_model` loads a ``featrecon train`` checkpoint (:func:`featrecon.models.loading.load_trained`),
wraps its depth net (or, with ``vo=True``, its VO net) in a module with plain tensor inputs and
outputs, exports it, loads the export back and compares it with the eager network on random
images of the checkpoint's own input size (``data.height`` x ``data.width``) at two batch sizes,
the one the export was traced with and another, so a batch dimension frozen into the graph is
caught. Only then is the file written, atomically (:mod:`featrecon.io`): a failed export or check
never replaces an existing file.

The exported graphs (normalisation included, as in the networks):

* depth (:class:`DepthExport`): ``image`` ``(B, 3, H, W)`` RGB in [0, 1] -> ``depth`` ``(B, 1, H, W)`` metres;
* VO (:class:`VOExport`): ``live``, ``ref`` ``(B, 3, H, W)`` RGB in [0, 1] -> ``T`` ``(B, 4, 4)``
  (T_ref_to_live) and ``pose_vec`` ``(B, 6)``.

``B`` is free; ``H, W`` are the checkpoint's training size (the VO net's pooling onto its FC grid
is baked in for that size).

Formats:

* ``torchscript``: :func:`torch.jit.trace` of the wrapper, :func:`torch.jit.save`; loads with
  ``torch.jit.load`` alone (no featrecon needed). Traced on ``device``, it runs there (the graph
  holds a few constants made on that device, e.g. in the pose exponential).
* ``onnx``: torch's TorchScript-based exporter (``torch.onnx.export(..., dynamo=False)``, which
  needs the ``onnx`` package but not ``onnxscript``) with a dynamic batch axis, opset
  :data:`DEFAULT_OPSET` unless told. The check runs the file in ``onnxruntime`` (CPU) when it is
  installed; without it the file is still written and the report says the check was skipped.
"""
from __future__ import annotations

import contextlib
import copy
import ctypes
import io
import os
import sys
import time
import warnings
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from featrecon.errors import CheckpointError, ConfigError
from featrecon.geometry import pose_vec_to_mat
from featrecon.io import atomic_write_bytes
from featrecon.models.depth_net import BilinearDecoder, DepthNet, LearnableDecoder
from featrecon.models.loading import load_trained
from featrecon.models.vo_net import VONet
from featrecon.runtime import torch_device

__all__ = ["DepthExport", "VOExport", "export_model", "FORMATS", "DEFAULT_OPSET", "PARITY_BATCHES",
           "ONNX_INSTALL_HINT", "parity_line"]

FORMATS = ("torchscript", "onnx")
#: ONNX opset when none is asked for: old enough for most runtimes, new enough for every op used here
DEFAULT_OPSET = 17
#: the batch size the export is traced with, then another one the check also runs
PARITY_BATCHES = (2, 3)
PARITY_SEED = 0
#: the check fails where max |export - eager| > PARITY_TOL x max |eager| for an output (for the depth
#: net on 1/depth, :func:`_compare`). float32 rounding gives ~1e-6; a wrong graph is off by the
#: size of the values
PARITY_TOL = 1e-3
_SCALE_FLOOR = 1e-6  # an output that is ~0 everywhere (an untrained VO net: exactly 0) is compared absolutely
#: what the check compares, as the report and the printed line name it
_CHECKED = {"depth": "on 1/depth, max |diff| / max |value|", "vo": "max |diff| / max |value|"}
ONNX_INSTALL_HINT = "pip install featrecon[onnx]"

#: straight-through / floored-gradient activations -> the plain one with the same forward pass
_SAME_FORWARD = {"relu_st": "relu", "sigmoid_st": "sigmoid"}

IO_NAMES = {"depth": (("image",), ("depth",)), "vo": (("live", "ref"), ("T", "pose_vec"))}


def _frozen_copy(net: nn.Module) -> nn.Module:
    """An eval-mode copy of ``net`` without gradients (the caller's network is left as it is)."""
    net = copy.deepcopy(net).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net


class DepthExport(nn.Module):
    """``image`` ``(B, 3, H, W)`` RGB in [0, 1] -> ``depth`` ``(B, 1, H, W)`` metres, as ``depth_net(image)["depth"]``.

    Holds a copy of the net whose training-only gradient tricks (the straight-through ReLU, the
    floored sigmoid, a custom autograd function that tracing cannot serialise) are swapped for
    the plain activation with the identical forward pass; encoder checkpointing is off.
    """

    def __init__(self, depth_net: DepthNet) -> None:
        super().__init__()
        net = _frozen_copy(depth_net)
        decoder = net.decoder
        if isinstance(decoder, (BilinearDecoder, LearnableDecoder)) and decoder.activation in _SAME_FORWARD:
            decoder.activation = _SAME_FORWARD[decoder.activation]
        net.encoder.use_checkpoint = False
        self.net = net

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net(image)["depth"]


def _pool_matrix(n_in: int, n_out: int) -> torch.Tensor:
    """``(n_in, n_out)`` weights: ``x @ M`` averages the last axis of ``x`` into ``n_out`` bins exactly
    as ``adaptive_avg_pool1d`` does (column ``i`` is ``1/|bin i|`` on bin ``i``)."""
    return F.adaptive_avg_pool1d(torch.eye(n_in, dtype=torch.float64).unsqueeze(0), n_out)[0]


class VOExport(nn.Module):
    """``live``, ``ref`` ``(B, 3, H, W)`` RGB in [0, 1] -> ``(T (B, 4, 4), pose_vec (B, 6))`` of ``vo_net(live, ref)``.

    The forward pass of :class:`~featrecon.models.vo_net.VONet` for the fixed input size
    ``height`` x ``width``: the adaptive average pooling of the last conv map onto the FC grid
    (``pool_size``) becomes two constant matrix products (the ONNX exporter cannot export an
    adaptive pooling whose bins do not divide the map), or nothing where the map already has
    that size (160x608 for the default grid).
    """

    def __init__(self, vo_net: VONet, height: int, width: int) -> None:
        super().__init__()
        net = _frozen_copy(vo_net)
        self.net = net
        p = next(net.parameters())
        with torch.no_grad():
            h, w = net.convs(torch.zeros(1, 6, int(height), int(width), dtype=p.dtype, device=p.device)).shape[-2:]
        ph, pw = net.pool_size
        self.resample = (h, w) != (ph, pw)
        self.register_buffer("pool_rows", _pool_matrix(h, ph).t().to(p.dtype).to(p.device).contiguous())  # (ph, h)
        self.register_buffer("pool_cols", _pool_matrix(w, pw).to(p.dtype).to(p.device).contiguous())  # (w, pw)

    def forward(self, live: torch.Tensor, ref: torch.Tensor):
        net = self.net
        x = net.convs(net.normalize(torch.cat([live, ref], 1)))
        if self.resample:
            x = torch.matmul(torch.matmul(self.pool_rows, x), self.pool_cols)
        x = x.flatten(1)
        x = F.relu(net.fc2(F.relu(net.fc1(x))))
        vec = net.fc3(x) * net.output_scale.to(x.dtype)
        return pose_vec_to_mat(vec, net.pose_convention), vec


# --- checks of the request --------------------------------------------------------------------------------------


def _check_format(fmt: str) -> str:
    name = str(fmt).lower()
    if name not in FORMATS:
        raise ConfigError(f"--format {fmt!r}: unknown export format; choose {' or '.join(FORMATS)}")
    return name


def _check_out(out) -> Path:
    out = Path(out)
    if out.is_dir():
        raise ConfigError(f"--out {out}: is a folder; give the file to write, e.g. {out / 'depth.pt'}")
    existing = out.parent  # the folder is created when the file is written, after the check
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"--out {out}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"--out {out}: cannot write in {existing} (permission denied)")
    return out


def _check_opset(fmt: str, opset) -> int | None:
    if fmt != "onnx":
        if opset is not None:
            raise ConfigError(f"--opset {opset}: only for --format onnx")
        return None
    if opset is None:
        return DEFAULT_OPSET
    lo, hi = _torchscript_exporter_opsets()
    if not lo <= int(opset) <= hi:
        raise ConfigError(f"--opset {opset}: torch {torch.__version__}'s ONNX exporter writes opsets {lo} to {hi}")
    return int(opset)


def _torchscript_exporter_opsets() -> tuple[int, int]:
    """The opsets torch's TorchScript-based ONNX exporter writes (torch 2.x: 9 to 20)."""
    try:
        from torch.onnx import _constants  # lazy: a private table of torch's; the fallback is torch 2.x's
    except ImportError:
        return 9, 20
    return (int(getattr(_constants, "ONNX_BASE_OPSET", 9)),
            int(getattr(_constants, "ONNX_TORCHSCRIPT_EXPORTER_MAX_OPSET", 20)))


def _require(module: str, why: str) -> None:
    try:
        __import__(module)
    except ImportError:
        raise ConfigError(f"{why} needs the {module!r} package, which is not installed ({ONNX_INSTALL_HINT})") from None


# --- export and check -------------------------------------------------------------------------------------------


def _flush_c_stdio() -> None:
    with contextlib.suppress(Exception):  # not every platform has a C library to ask
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def _native_stdout_silenced():
    """File descriptor 1 to /dev/null: torch's C++ ONNX log writes there (the whole graph, when an export fails)."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):
        yield
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 1)
        finally:
            os.close(devnull)
        yield
    finally:
        _flush_c_stdio()
        os.dup2(saved, 1)
        os.close(saved)


@contextlib.contextmanager
def _quiet():
    """No warnings (TracerWarning, the exporters' deprecation notes) and no stray output while exporting."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with _native_stdout_silenced(), contextlib.redirect_stdout(io.StringIO()):
            yield


def _inputs(network: str, batch: int, height: int, width: int, device: torch.device, seed: int) -> tuple:
    gen = torch.Generator().manual_seed(seed)
    n = 1 if network == "depth" else 2
    return tuple(torch.rand(batch, 3, height, width, generator=gen).to(device) for _ in range(n))


def _as_tuple(out) -> tuple:
    return tuple(out) if isinstance(out, (tuple, list)) else (out,)


def _eager(network: str, net: nn.Module, inputs: tuple) -> tuple:
    with torch.no_grad():
        out = net(*inputs)
    return (out["depth"],) if network == "depth" else (out["T"], out["pose_vec"])


def _compare(network: str, got: tuple, want: tuple) -> tuple[float, float]:
    """(max |got - want|, the checked difference) over all outputs; inf for a wrong shape, NaN propagates.

    Checked: ``max |g - w| / max |w|`` per output (rounding scales with the values), for the depth
    net on ``1 / depth`` (inverse depth + 1e-4): depth itself amplifies rounding where the net sees
    the sky (inverse depth ~0, depth ~1e4 m), where 1e-8 in inverse depth is a metre of depth.
    """
    worst, checked = 0.0, 0.0
    for g, w in zip(got, want, strict=True):
        g = torch.as_tensor(g).to(w.device, w.dtype)
        if g.shape != w.shape:
            return float("inf"), float("inf")
        if not w.numel():
            continue
        diff = (g - w).abs()
        if torch.isnan(diff).any():
            return float("nan"), float("nan")
        worst = max(worst, float(diff.max()))
        if network == "depth":
            g, w = 1.0 / g, 1.0 / w
        checked = max(checked, float((g - w).abs().max()) / max(float(w.abs().max()), _SCALE_FLOOR))
    return worst, checked


def _export_torchscript(wrapper: nn.Module, example: tuple) -> bytes:
    with torch.no_grad():
        traced = torch.jit.trace(wrapper, example, check_trace=False)
    buf = io.BytesIO()
    torch.jit.save(traced, buf)
    return buf.getvalue()


def _run_torchscript(data: bytes, device: torch.device):
    module = torch.jit.load(io.BytesIO(data), map_location=device)
    module.eval()

    def run(inputs):
        with torch.no_grad():
            return _as_tuple(module(*inputs))
    return run


def _export_onnx(wrapper: nn.Module, example: tuple, network: str, opset: int) -> bytes:
    in_names, out_names = IO_NAMES[network]
    axes = {name: {0: "batch"} for name in in_names + out_names}
    buf = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(wrapper, example, buf, dynamo=False, opset_version=opset, input_names=list(in_names),
                          output_names=list(out_names), dynamic_axes=axes, do_constant_folding=True)
    return buf.getvalue()


def _run_onnx(data: bytes, network: str):
    import onnxruntime  # lazy: optional (featrecon[onnx]); only the ONNX check needs it

    options = onnxruntime.SessionOptions()
    options.log_severity_level = 3  # errors only: no notes about initialisers on stderr
    ort_model = onnxruntime.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    in_names, out_names = IO_NAMES[network]

    def run(inputs):
        feeds = {name: x.detach().cpu().numpy() for name, x in zip(in_names, inputs)}
        return tuple(torch.from_numpy(o) for o in ort_model.run(list(out_names), feeds))
    return run


def _export(fmt: str, wrapper, example, network: str, opset, dev, what: str, out):
    """``(file bytes, a runner of the exported model or None, exporter name, note)``."""
    note = None
    try:
        with _quiet():
            if fmt == "torchscript":
                data = _export_torchscript(wrapper, example)
                return data, _run_torchscript(data, dev), "torch.jit.trace", note
            data = _export_onnx(wrapper, example, network, opset)
            exporter = "torch.onnx.export (TorchScript-based, dynamo=False)"
            try:
                import onnxruntime  # noqa: F401  # lazy: optional (featrecon[onnx]), checked for here
            except ImportError:
                return data, None, exporter, f"onnxruntime not installed: parity not checked ({ONNX_INSTALL_HINT})"
            return data, _run_onnx(data, network), exporter, note
    except ConfigError:
        raise
    except Exception as exc:  # the exporters raise many kinds; the message says which step failed
        detail = " ".join(str(exc).split())[:300] or type(exc).__name__
        raise CheckpointError(f"{what} failed ({type(exc).__name__}: {detail}); {out} not written") from exc


def _parity(runner, network: str, net, example, h: int, w: int, dev, what: str, out) -> list[dict]:
    """The exported model against the eager ``net`` at every batch size of :data:`PARITY_BATCHES`;
    a CheckpointError (``out`` not written) when it fails or differs by more than :data:`PARITY_TOL`."""
    parity = []
    for i, batch in enumerate(PARITY_BATCHES):
        inputs = example if i == 0 else _inputs(network, batch, h, w, dev, PARITY_SEED + i)
        want = _eager(network, net, inputs)
        try:
            with _quiet():
                got = runner(inputs)
        except Exception as exc:  # e.g. a batch size frozen into the graph
            detail = " ".join(str(exc).split())[:300] or type(exc).__name__
            raise CheckpointError(f"{what}: the exported model fails at batch size {batch} "
                                  f"({type(exc).__name__}: {detail}); {out} not written") from exc
        diff, checked = _compare(network, got, want)
        if not checked <= PARITY_TOL:  # NaN fails too
            raise CheckpointError(f"{what}: the exported model differs from the eager one at batch size {batch} "
                                  f"(max abs difference {diff:.3g}; checked {_CHECKED[network]}: {checked:.3g} > "
                                  f"{PARITY_TOL:g}); {out} not written")
        parity.append({"batch": batch, "max_abs_diff": diff, "max_checked_diff": checked})
    return parity


def export_model(ckpt, fmt: str, out, vo: bool = False, device="cpu", opset: int | None = None) -> dict:
    """Export the depth net (``vo=False``) or the VO net of checkpoint ``ckpt`` to ``out``; returns a report.

    ``fmt``: ``"torchscript"`` or ``"onnx"``; ``opset``: ONNX opset (default :data:`DEFAULT_OPSET`).
    The report: ``format``, ``file``, ``network`` (``"depth"`` | ``"vo"``), ``input_size`` ``[h, w]``,
    ``inputs``/``outputs`` (names), ``opset`` (ONNX; else None), ``exporter``, ``parity`` (one
    ``{"batch", "max_abs_diff", "max_checked_diff"}`` per batch size of :data:`PARITY_BATCHES`),
    ``max_abs_diff`` and ``max_checked_diff`` (the largest; None when unchecked), ``checked`` (what
    the checked difference is: ``max |diff| / max |eager|`` per output, on 1/depth for the depth net) and
    ``tolerance`` (:data:`PARITY_TOL`, its bound), ``parity_checked``, ``note`` (why not, else None),
    ``bytes``, ``seconds`` (export and check) and ``device``.

    One-line featrecon errors for a bad request (unknown format, ``out`` a folder, ``vo`` on a
    checkpoint without VO net, a missing package) or checkpoint (from ``load_trained``), and a
    CheckpointError when the export fails or does not match the eager network; ``out`` is then
    left as it was.
    """
    t0 = time.perf_counter()
    fmt = _check_format(fmt)
    out = _check_out(out)
    dev = torch_device(device, "--device")  # the check every command's --device goes through
    opset = _check_opset(fmt, opset)
    if fmt == "onnx":
        _require("onnx", "--format onnx (torch's ONNX exporter)")
    network = "vo" if vo else "depth"
    trained = load_trained(ckpt, device=dev)
    h, w = int(trained.cfg.data.height), int(trained.cfg.data.width)
    if vo:
        if trained.vo_net is None:
            raise ConfigError(f"{ckpt}: --vo: this checkpoint has no VO network (trained without the temporal loss, "
                              f"loss.temporal=false); export its depth net instead")
        net, wrapper = trained.vo_net, VOExport(trained.vo_net, h, w)
    else:
        net, wrapper = trained.depth_net, DepthExport(trained.depth_net)
    wrapper.eval()
    example = _inputs(network, PARITY_BATCHES[0], h, w, dev, PARITY_SEED)
    what = f"{fmt} export of the {network} net of {ckpt}"
    data, runner, exporter, note = _export(fmt, wrapper, example, network, opset, dev, what, out)
    parity = _parity(runner, network, net, example, h, w, dev, what, out) if runner is not None else []
    atomic_write_bytes(out, data)
    in_names, out_names = IO_NAMES[network]
    return {
        "format": fmt, "file": str(out), "network": network, "input_size": [h, w],
        "inputs": list(in_names), "outputs": list(out_names), "opset": opset, "exporter": exporter,
        "parity": parity, "max_abs_diff": max(p["max_abs_diff"] for p in parity) if parity else None,
        "max_checked_diff": max(p["max_checked_diff"] for p in parity) if parity else None,
        "checked": _CHECKED[network], "tolerance": PARITY_TOL,
        "parity_checked": bool(parity), "note": note, "bytes": len(data),
        "seconds": round(time.perf_counter() - t0, 3), "device": str(dev),
    }


def parity_line(report: dict) -> str:
    """The one line ``featrecon export`` prints for a report of :func:`export_model`."""
    h, w = report["input_size"]
    shape = f"1x3x{h}x{w} RGB in [0, 1]"
    inputs = f"input {shape}" if report["network"] == "depth" else f"inputs live, ref {shape} each"
    head = f"exported {report['network']} net ({report['format']}) to {report['file']}; {inputs}, batch size dynamic"
    if report["parity_checked"]:
        diffs = ", ".join(f"{p['max_abs_diff']:.2g} (batch {p['batch']})" for p in report["parity"])
        return (f"{head}; max abs difference vs eager: {diffs}; checked {report['checked']}: "
                f"{report['max_checked_diff']:.2g} (tolerance {report['tolerance']:g})")
    return f"{head}; {report['note']}"
