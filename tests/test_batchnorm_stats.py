"""BatchNorm running statistics as Caffe's BatchNorm layer accumulates them (model.bn_stats=caffe),
checked against Caffe's own update written out (a <- f a + x, s <- f s + 1, used as a / s), and
PyTorch's exponential average as the other reading."""
import pytest
import torch

from featrecon.config import load_config
from featrecon.errors import ConfigError
from featrecon.models.batchnorm import CaffeBatchNorm2d, caffe_weight, use_running_stats
from featrecon.models.depth_net import DepthNet


def _batches(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    # statistics that drift from batch to batch, so an average over a different window differs
    return [torch.randn(4, 3, 5, 5, generator=g) * (1 + 0.2 * i) + 0.5 * i for i in range(n)]


def _caffe_reference(batches, f):
    """Caffe's BatchNorm accumulators: mean, unbiased variance (m / (m - 1)), scale factor."""
    c = batches[0].shape[1]
    a_mean, a_var, s = torch.zeros(c), torch.zeros(c), 0.0
    for x in batches:
        m = x.numel() / x.shape[1]
        a_mean = f * a_mean + x.mean((0, 2, 3))
        a_var = f * a_var + x.var((0, 2, 3), unbiased=False) * m / (m - 1)
        s = f * s + 1.0
    return a_mean / s, a_var / s


@pytest.mark.parametrize("fraction", [0.999, 0.9])
def test_caffe_statistics_equal_caffes_accumulators(fraction):
    bn = torch.nn.BatchNorm2d(3)
    assert use_running_stats(bn, "caffe", fraction) == 1
    batches = _batches(40)
    bn.train()
    for x in batches:
        bn(x)
    mean, var = _caffe_reference(batches, fraction)
    torch.testing.assert_close(bn.running_mean, mean, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(bn.running_var, var, rtol=1e-5, atol=1e-5)


def test_the_first_batch_replaces_the_initial_values_and_torch_keeps_them():
    x = _batches(1)[0] + 3.0
    caffe, torch_bn = torch.nn.BatchNorm2d(3), torch.nn.BatchNorm2d(3)
    use_running_stats(caffe, "caffe")
    assert use_running_stats(torch_bn, "torch") == 1 and type(torch_bn) is torch.nn.BatchNorm2d
    caffe.train(), torch_bn.train()
    caffe(x), torch_bn(x)
    torch.testing.assert_close(caffe.running_mean, x.mean((0, 2, 3)))
    torch.testing.assert_close(torch_bn.running_mean, 0.1 * x.mean((0, 2, 3)))  # 0.9 * 0 + 0.1 * x


def test_a_reloaded_layer_continues_the_average():
    batches = _batches(30)
    whole = torch.nn.BatchNorm2d(3)
    use_running_stats(whole, "caffe")
    whole.train()
    for x in batches:
        whole(x)
    first = torch.nn.BatchNorm2d(3)
    use_running_stats(first, "caffe")
    first.train()
    for x in batches[:12]:
        first(x)
    resumed = torch.nn.BatchNorm2d(3)
    resumed.load_state_dict(first.state_dict())  # the count comes with the state dict
    use_running_stats(resumed, "caffe")
    resumed.train()
    for x in batches[12:]:
        resumed(x)
    torch.testing.assert_close(resumed.running_mean, whole.running_mean)
    torch.testing.assert_close(resumed.running_var, whole.running_var)


def test_eval_mode_leaves_the_statistics_alone():
    bn = torch.nn.BatchNorm2d(3)
    use_running_stats(bn, "caffe")
    bn.train()
    bn(_batches(1)[0])
    before = bn.running_mean.clone()
    bn.eval()
    bn(_batches(2)[1])
    torch.testing.assert_close(bn.running_mean, before)
    assert int(bn.num_batches_tracked) == 1


def test_weight_formula_and_bad_arguments():
    assert float(caffe_weight(torch.tensor(1))) == 1.0  # the first batch replaces the initial values
    assert float(caffe_weight(torch.tensor(10**6))) == pytest.approx(0.001, rel=1e-4)
    class Frozen(torch.nn.BatchNorm2d):  # someone else's subclass: not ours to change
        pass

    net = torch.nn.Sequential(torch.nn.BatchNorm2d(3), Frozen(3))
    assert use_running_stats(net, "caffe") == 1 and type(net[0]) is CaffeBatchNorm2d and type(net[1]) is Frozen
    assert use_running_stats(net, "torch") == 1 and type(net[0]) is torch.nn.BatchNorm2d
    assert "fraction" not in vars(net[0])
    with pytest.raises(ValueError, match="expected one of caffe, torch"):
        use_running_stats(torch.nn.BatchNorm2d(3), "keras")
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        use_running_stats(torch.nn.BatchNorm2d(3), "caffe", 1.0)


def test_training_outputs_and_gradients_are_pytorchs():
    """Only the running statistics differ: a training step normalises with its own batch either way."""
    torch.manual_seed(0)
    plain = torch.nn.BatchNorm2d(3)
    torch.nn.init.uniform_(plain.weight), torch.nn.init.uniform_(plain.bias)
    caffe = torch.nn.BatchNorm2d(3)
    caffe.load_state_dict(plain.state_dict())
    use_running_stats(caffe, "caffe")
    for x in _batches(3):
        xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
        ya, yb = plain(xa), caffe(xb)
        torch.testing.assert_close(ya, yb)
        (ya ** 2).sum().backward(), (yb ** 2).sum().backward()
        torch.testing.assert_close(xa.grad, xb.grad)
    torch.testing.assert_close(plain.weight.grad, caffe.weight.grad)
    assert set(plain.state_dict()) == set(caffe.state_dict())


def test_compiled_training_does_not_recompile_per_step():
    from torch._dynamo.utils import counters

    torch._dynamo.reset()
    counters.clear()
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4))
    use_running_stats(net, "caffe")
    compiled = torch.compile(net, backend="aot_eager")
    batches = _batches(6)
    for x in batches:
        compiled(x).sum().backward()
    assert int(net[1].num_batches_tracked) == 6
    assert counters["stats"]["unique_graphs"] <= 2, dict(counters["recompiles"])
    feats = [net[0](x).detach() for x in batches]  # no optimiser: the conv is what the compiled run saw
    mean, var = _caffe_reference(feats, 0.999)
    torch.testing.assert_close(net[1].running_mean, mean, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(net[1].running_var, var, rtol=1e-4, atol=1e-5)


def test_depth_net_encoder_follows_the_config():
    assert load_config().model.bn_stats == "torch"  # featrecon's default (docs/differences.md)
    assert load_config(overrides=["model.bn_stats=caffe"]).model.bn_stats == "caffe"
    net = DepthNet(encoder="resnet18", bn_stats="caffe")
    layers = [m for m in net.encoder.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert layers and all(type(m) is CaffeBatchNorm2d and m.fraction == 0.999 for m in layers)
    plain = DepthNet(encoder="resnet18")
    assert all(type(m) is torch.nn.BatchNorm2d for m in plain.encoder.modules() if isinstance(m, torch.nn.BatchNorm2d))
    plain.load_state_dict(net.state_dict())  # one state dict for both readings
    with pytest.raises(ConfigError, match="model.bn_stats"):
        load_config(overrides=["model.bn_stats=keras"])
