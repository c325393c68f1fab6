"""``featrecon export``: TorchScript and ONNX copies of a checkpoint's depth and VO nets.

The checkpoints are built here (``build_networks`` at 128x40 with resnet18, every weight moved
off its initialisation so that the outputs depend on the input, then saved in the format
``featrecon train`` writes). The exports are compared with the eager networks at batch sizes
other than the one traced, loaded without featrecon (TorchScript in a fresh interpreter, ONNX
in onnxruntime), and every bad input must give one ``error:`` line and exit 2 without
touching an existing output file.
"""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import featrecon.export as fexport
from featrecon.checkpoint import save_checkpoint
from featrecon.cli import main
from featrecon.config import Config, to_dict
from featrecon.models.loading import build_networks, load_trained

H, W = 40, 128
TOL = dict(rtol=1e-4, atol=1e-4)


def _perturb(net, seed):
    """Every float parameter and buffer moved by 20% of its spread (zero-initialised ones by 0.01)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in list(net.named_parameters()) + list(net.named_buffers()):
            if not t.is_floating_point():
                continue
            spread = float(t.std()) if t.numel() > 1 else 0.0
            t.add_(0.2 * (spread if spread > 0 else 0.05) * torch.randn(t.shape, generator=gen))
            if "running_var" in name:
                t.abs_().add_(0.1)


def _checkpoint(path, decoder="learnable", temporal=True, height=H, width=W, **model):
    cfg = Config()
    cfg.model.encoder, cfg.model.decoder = "resnet18", decoder
    for k, v in model.items():
        setattr(cfg.model, k, v)
    cfg.data.height, cfg.data.width = height, width
    cfg.loss.temporal = temporal
    with torch.random.fork_rng():  # the initialisation too: the same checkpoint every run
        torch.manual_seed(0)
        depth_net, vo_net = build_networks(cfg)
    _perturb(depth_net, 1)
    with torch.no_grad():
        if decoder == "bilinear":  # inverse depth ~0.08 (12 m), not the ReLU's 0 (1e4 m, where 1/x amplifies rounding)
            depth_net.decoder.top.bias.fill_(0.5)
        else:  # depth that varies over the image (2 to 25 m), not 10 m everywhere
            depth_net.decoder.head.weight.mul_(1000)
    models = {"depth_net": depth_net.state_dict()}
    if vo_net is not None:
        _perturb(vo_net, 2)
        models["vo_net"] = vo_net.state_dict()
    save_checkpoint(path, {"kind": "depth_vo", "step": 0, "config": to_dict(cfg), "models": models})
    return path


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    d = tmp_path_factory.mktemp("export_ckpts")
    out = {
        "learnable": _checkpoint(d / "learnable.pt"),
        "bilinear": _checkpoint(d / "bilinear.pt", decoder="bilinear"),
        "deconv": _checkpoint(d / "deconv.pt", decoder="bilinear", bilinear_upsample="deconv"),
        "stereo_only": _checkpoint(d / "stereo_only.pt", decoder="bilinear", temporal=False),
    }
    data = out["learnable"].read_bytes()
    (d / "truncated.pt").write_bytes(data[: len(data) // 2])
    out["truncated"] = d / "truncated.pt"
    save_checkpoint(d / "descriptor.pt", {"kind": "descriptor", "step": 0, "config": {}, "models": {}})
    out["descriptor"] = d / "descriptor.pt"
    out["missing"] = d / "missing.pt"
    return out


def _inputs(network, batch, seed=10, height=H, width=W):
    gen = torch.Generator().manual_seed(seed)
    n = 1 if network == "depth" else 2
    return tuple(torch.rand(batch, 3, height, width, generator=gen) for _ in range(n))


def _eager(ckpt, network, inputs):
    trained = load_trained(ckpt)
    with torch.no_grad():
        if network == "depth":
            return (trained.depth_net(*inputs)["depth"],)
        out = trained.vo_net(*inputs)
        return out["T"], out["pose_vec"]


def _one_line(text, name):
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and str(name) in lines[0], text
    return lines[0]


def _export(capsys, ckpt, fmt, out, network, *extra):
    argv = ["export", "--checkpoint", str(ckpt), "--format", fmt, "--out", str(out), *extra]
    if network == "vo":
        argv.append("--vo")
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert captured.err == ""
    line = _one_line(captured.out, out)
    assert line.startswith(f"exported {network} net ({fmt}) to {out}; ")
    assert f"1x3x{H}x{W} RGB in [0, 1]" in line and "batch size dynamic" in line
    assert "(batch 2)" in line and "(batch 3)" in line
    assert f"(tolerance {fexport.PARITY_TOL:g})" in line
    return line


def _max_diffs(line):
    text = line.split("max abs difference vs eager: ", 1)[1].split(";")[0]
    return [float(part.split(" (batch")[0]) for part in text.split(", ")]


CASES = [("learnable", "depth"), ("bilinear", "depth"), ("deconv", "depth"), ("learnable", "vo")]


@pytest.mark.slow
@pytest.mark.parametrize("which,network", CASES)
@pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:FutureWarning")
def test_torchscript_matches_eager(ckpts, capsys, tmp_path, which, network):
    out = tmp_path / "new" / "folder" / f"{network}.pt"  # the folder is created
    line = _export(capsys, ckpts[which], "torchscript", out, network)
    assert all(d <= 1e-4 for d in _max_diffs(line)), line
    module = torch.jit.load(str(out))
    for batch in (1, 3):
        inputs = _inputs(network, batch)
        with torch.no_grad():
            got = module(*inputs)
        got = got if isinstance(got, tuple) else (got,)
        want = _eager(ckpts[which], network, inputs)
        assert [g.shape for g in got] == [w.shape for w in want]
        for g, w in zip(got, want):
            torch.testing.assert_close(g, w, **TOL)


_FRESH = """
import json, sys
import torch
module = torch.jit.load(sys.argv[1])
inputs = torch.load(sys.argv[2])
with torch.no_grad():
    out = module(*inputs)
out = out if isinstance(out, tuple) else (out,)
torch.save(out, sys.argv[3])
print(json.dumps({"featrecon": any(m.split(".")[0] == "featrecon" for m in sys.modules)}))
"""


@pytest.mark.slow
@pytest.mark.parametrize("network", ["depth", "vo"])
def test_torchscript_runs_without_featrecon(ckpts, capsys, tmp_path, network):
    """The file alone is the model: a fresh interpreter that never imports featrecon runs it."""
    out = tmp_path / f"{network}.pt"
    _export(capsys, ckpts["learnable"], "torchscript", out, network)
    inputs = _inputs(network, 1, seed=5)
    torch.save(inputs, tmp_path / "inputs.pt")
    r = subprocess.run([sys.executable, "-c", _FRESH, str(out), str(tmp_path / "inputs.pt"), str(tmp_path / "got.pt")],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"featrecon": False}
    got = torch.load(tmp_path / "got.pt")
    for g, w in zip(got, _eager(ckpts["learnable"], network, inputs), strict=True):
        torch.testing.assert_close(g, w, **TOL)


@pytest.mark.slow
@pytest.mark.parametrize("which,network", CASES)
def test_onnx_matches_eager(ckpts, capsys, tmp_path, which, network):
    import onnx  # featrecon[onnx]
    import onnxruntime as ort
    out = tmp_path / f"{network}.onnx"
    line = _export(capsys, ckpts[which], "onnx", out, network)
    assert all(d <= 1e-2 for d in _max_diffs(line)), line  # metres, at depths of 1 to 300 m
    model = onnx.load(str(out))
    assert model.opset_import[0].version == fexport.DEFAULT_OPSET
    in_names, out_names = (["image"], ["depth"]) if network == "depth" else (["live", "ref"], ["T", "pose_vec"])
    assert [i.name for i in model.graph.input] == in_names
    assert [o.name for o in model.graph.output] == out_names
    for value in list(model.graph.input) + list(model.graph.output):
        assert value.type.tensor_type.shape.dim[0].dim_param == "batch", value
    ort_model = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    for batch in (1, 3):
        inputs = _inputs(network, batch)
        got = ort_model.run(out_names, {n: x.numpy() for n, x in zip(in_names, inputs)})
        want = _eager(ckpts[which], network, inputs)
        for g, w in zip(got, want, strict=True):
            torch.testing.assert_close(torch.from_numpy(g), w, **TOL)


@pytest.mark.slow
def test_vo_at_the_paper_size_needs_no_resampling(tmp_path):
    """At 160x608 the last conv map is the FC grid (3x10): the export pools nothing."""
    ckpt = _checkpoint(tmp_path / "paper.pt", height=160, width=608)
    trained = load_trained(ckpt)
    assert not fexport.VOExport(trained.vo_net, 160, 608).resample
    assert fexport.VOExport(trained.vo_net, H, W).resample
    report = fexport.export_model(ckpt, "onnx", tmp_path / "vo.onnx", vo=True, opset=13)
    assert report["network"] == "vo" and report["input_size"] == [160, 608] and report["opset"] == 13
    assert report["parity_checked"] and [p["batch"] for p in report["parity"]] == list(fexport.PARITY_BATCHES)
    assert report["max_abs_diff"] <= 1e-4


@pytest.mark.slow
def test_report(ckpts, tmp_path):
    report = fexport.export_model(ckpts["learnable"], "torchscript", tmp_path / "d.pt")
    assert {k: report[k] for k in ("format", "file", "network", "input_size", "parity_checked", "opset")} == {
        "format": "torchscript", "file": str(tmp_path / "d.pt"), "network": "depth", "input_size": [H, W],
        "parity_checked": True, "opset": None}
    assert [p["batch"] for p in report["parity"]] == [2, 3]
    assert report["max_abs_diff"] == max(p["max_abs_diff"] for p in report["parity"]) <= 1e-4
    assert report["max_checked_diff"] <= 1e-4 and report["tolerance"] == fexport.PARITY_TOL
    assert report["bytes"] == (tmp_path / "d.pt").stat().st_size
    json.dumps(report)


@pytest.mark.slow
def test_without_onnxruntime_the_file_is_written_unchecked(ckpts, capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import fails as if not installed
    out = tmp_path / "d.onnx"
    rc = main(["export", "--checkpoint", str(ckpts["learnable"]), "--format", "onnx", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0 and captured.err == ""
    line = _one_line(captured.out, out)
    assert line.endswith("; onnxruntime not installed: parity not checked (pip install featrecon[onnx])")
    assert out.stat().st_size > 0


def test_without_onnx_the_error_names_the_package(ckpts, capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnx", None)
    out = tmp_path / "d.onnx"
    assert main(["export", "--checkpoint", str(ckpts["learnable"]), "--format", "onnx", "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err, "'onnx'")
    assert line.startswith("error: ") and "featrecon[onnx]" in line
    assert not out.exists()


def _bad_cases(ckpts, tmp_path):
    good, d = str(ckpts["learnable"]), tmp_path
    return {
        "missing": (["--checkpoint", str(ckpts["missing"])], ckpts["missing"]),
        "truncated": (["--checkpoint", str(ckpts["truncated"])], ckpts["truncated"]),
        "descriptor": (["--checkpoint", str(ckpts["descriptor"])], ckpts["descriptor"]),
        "stereo_only_vo": (["--checkpoint", str(ckpts["stereo_only"]), "--vo"], ckpts["stereo_only"]),
        "format": (["--checkpoint", good, "--format", "tflite"], "tflite"),
        "out_folder": (["--checkpoint", good, "--out", str(d)], d),
        "set": (["--checkpoint", good, "--set", "model.encoder=resnet50"], "model.encoder=resnet50"),
        "opset_torchscript": (["--checkpoint", good, "--opset", "13"], "--opset"),
        "opset_range": (["--checkpoint", good, "--format", "onnx", "--opset", "99"], "--opset 99"),
        "device": (["--checkpoint", good, "--device", "nonsense"], "nonsense"),
    }


BAD = ["missing", "truncated", "descriptor", "stereo_only_vo", "format", "out_folder", "set", "opset_torchscript",
       "opset_range", "device"]


@pytest.mark.parametrize("case", BAD)
def test_bad_input_is_one_error_line(ckpts, capsys, tmp_path, case):
    extra, name = _bad_cases(ckpts, tmp_path)[case]
    out = tmp_path / "model.pt"
    argv = ["export", "--format", "torchscript", "--out", str(out)]
    for flag in ("--format", "--out"):  # the case's own value replaces the default
        if flag in extra:
            i = argv.index(flag)
            del argv[i:i + 2]
    rc = main(argv + extra)
    captured = capsys.readouterr()
    assert rc == 2 and captured.out == ""
    line = _one_line(captured.err, name)
    assert line.startswith("error: ")
    if case == "stereo_only_vo":
        assert "no VO network" in line
    assert not out.exists()


def _no_temp_files(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp")) == []


@pytest.mark.slow
def test_failed_export_keeps_the_existing_file(ckpts, capfd, tmp_path, monkeypatch):
    """An exporter that fails (here: the eager VO forward, whose adaptive pooling at 40x128 the ONNX exporter
    cannot write) leaves the old file, one error line and nothing on stdout, not even torch's C++ log."""
    out = tmp_path / "vo.onnx"
    out.write_bytes(b"the good old model")
    monkeypatch.setattr(fexport.VOExport, "forward",
                        lambda self, live, ref: (self.net(live, ref)["T"], self.net(live, ref)["pose_vec"]))
    rc = main(["export", "--checkpoint", str(ckpts["learnable"]), "--format", "onnx", "--out", str(out), "--vo"])
    captured = capfd.readouterr()
    assert rc == 2 and captured.out == ""
    line = _one_line(captured.err, out)
    assert "onnx export of the vo net" in line and "not written" in line
    assert out.read_bytes() == b"the good old model" and _no_temp_files(tmp_path)


@pytest.mark.slow
def test_failed_check_keeps_the_existing_file(ckpts, capsys, tmp_path, monkeypatch):
    """An export that runs but differs from the eager net is refused before anything is written."""
    out = tmp_path / "depth.pt"
    out.write_bytes(b"the good old model")
    original = fexport.DepthExport.forward
    monkeypatch.setattr(fexport.DepthExport, "forward", lambda self, image: 1.05 * original(self, image))
    rc = main(["export", "--checkpoint", str(ckpts["learnable"]), "--format", "torchscript", "--out", str(out)])
    assert rc == 2
    line = _one_line(capsys.readouterr().err, out)
    assert "differs from the eager one at batch size 2" in line
    assert out.read_bytes() == b"the good old model" and _no_temp_files(tmp_path)


def test_pool_matrix_is_adaptive_average_pooling():
    x = torch.rand(2, 4, 5, 7, dtype=torch.float64)
    for h_out, w_out in [(3, 10), (2, 3), (5, 7), (1, 1)]:
        rows = fexport._pool_matrix(5, h_out).t()
        cols = fexport._pool_matrix(7, w_out)
        torch.testing.assert_close(rows @ x @ cols, torch.nn.functional.adaptive_avg_pool2d(x, (h_out, w_out)))


def test_depth_export_keeps_the_callers_net_and_its_forward(ckpts):
    trained = load_trained(ckpts["learnable"])
    wrapper = fexport.DepthExport(trained.depth_net)
    assert trained.depth_net.decoder.activation == "sigmoid_st"  # the copy changed, not the caller's net
    assert wrapper.net.decoder.activation == "sigmoid"
    x = _inputs("depth", 1)[0]
    with torch.no_grad():
        np.testing.assert_array_equal(wrapper(x).numpy(), trained.depth_net(x)["depth"].numpy())
