"""The photometric loss-term plugins (ssim_l1, min_reprojection, automask) against independent truths."""
import numpy as np
import pytest
import torch
from kornia.metrics import ssim as kornia_ssim

from featrecon.config import load_config
from featrecon.errors import ConfigError
from featrecon.objective import Objective, StepData, View
from featrecon.plugins import load_plugins
from featrecon_plugins.photometric.terms import photometric_error, ssim


@pytest.fixture(scope="module")
def terms():
    return load_plugins(warn=False).loss_terms


def _step(ref, synths, lives=None, masks=None):
    B, _, H, W = ref.shape
    eye = torch.eye(4).expand(B, 4, 4)
    K = torch.eye(3).expand(B, 3, 3)
    views = []
    for i, synth in enumerate(synths):
        live = lives[i] if lives else synth
        mask = masks[i] if masks else None
        views.append(View(f"v{i}", live, eye, K, K, synth, torch.ones(B, 1, H, W, dtype=torch.bool), synth, mask))
    return StepData(batch={}, ref=ref, outputs={}, views=views, warp=None, out_of_view="mean")


def _objective(registry, terms, options=None, reduction="sum"):
    cfg = load_config(overrides=[f"loss.reduction={reduction}"])
    cfg.loss.terms = dict(terms)
    cfg.loss.options = dict(options or {})
    return Objective(registry, cfg)


def test_gaussian_ssim_is_kornias():
    torch.manual_seed(0)
    a, b = torch.rand(2, 3, 9, 11, dtype=torch.float64), torch.rand(2, 3, 9, 11, dtype=torch.float64)
    b = 0.5 * a + 0.5 * b  # correlated, so SSIM is not near 0
    torch.testing.assert_close(ssim(a, b, "gaussian"), kornia_ssim(a, b, 3, eps=0.0), rtol=1e-9, atol=1e-10)


def test_box_ssim_by_hand():
    """3x3 box window, reflected borders, written out with numpy loops."""
    rng = np.random.default_rng(1)
    a, b = rng.random((5, 6)), rng.random((5, 6))
    pa, pb = np.pad(a, 1, mode="reflect"), np.pad(b, 1, mode="reflect")
    want = np.zeros_like(a)
    for y in range(5):
        for x in range(6):
            wa, wb = pa[y:y + 3, x:x + 3], pb[y:y + 3, x:x + 3]
            ma, mb = wa.mean(), wb.mean()
            va, vb = (wa * wa).mean() - ma * ma, (wb * wb).mean() - mb * mb
            cov = (wa * wb).mean() - ma * mb
            c1, c2 = 0.01 ** 2, 0.03 ** 2
            want[y, x] = (2 * ma * mb + c1) * (2 * cov + c2) / ((ma ** 2 + mb ** 2 + c1) * (va + vb + c2))
    got = ssim(torch.tensor(a)[None, None], torch.tensor(b)[None, None], "box")[0, 0].numpy()
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    same = torch.rand(1, 3, 5, 6, dtype=torch.float64)
    torch.testing.assert_close(photometric_error(same, same), torch.zeros(1, 1, 5, 6, dtype=torch.float64))


@pytest.mark.parametrize("reduction", ["sum", "mean"])
def test_ssim_l1_with_alpha_zero_is_the_papers_ir(terms, reduction):
    torch.manual_seed(2)
    ref = torch.rand(2, 3, 8, 10)
    step = _step(ref, [torch.rand(2, 3, 8, 10), torch.rand(2, 3, 8, 10)])
    _, ir = _objective(terms, {"ir": 1.0}, reduction=reduction)(step)
    _, ours = _objective(terms, {"ssim_l1": 1.0}, {"ssim_l1": {"alpha": 0}}, reduction)(step)
    torch.testing.assert_close(ours["ssim_l1"], ir["ir"])
    torch.testing.assert_close(ours["ssim_l1_v0"], ir["ir_v0"])
    _, full = _objective(terms, {"ssim_l1": 1.0}, reduction=reduction)(step)
    assert 0 < float(full["ssim_l1"]) and not torch.isclose(full["ssim_l1"], ir["ir"])


def test_min_reprojection_takes_the_view_that_explains_each_pixel(terms):
    """View 0 is right on the left half only, view 1 on the right half only: the minimum is 0
    everywhere, the sum is not."""
    torch.manual_seed(3)
    ref = torch.rand(1, 3, 6, 8)
    wrong = torch.rand(1, 3, 6, 8)
    v0, v1 = ref.clone(), ref.clone()
    v0[..., 4:] = wrong[..., 4:]
    v1[..., :4] = wrong[..., :4]
    step = _step(ref, [v0, v1])
    total, parts = _objective(terms, {"min_reprojection": 1.0}, {"min_reprojection": {"error": "l1"}})(step)
    assert float(parts["min_reprojection"]) == 0.0 and float(total) == 0.0
    _, s = _objective(terms, {"ir": 1.0})(step)
    assert float(s["ir"]) > 1.0
    # with only view 0 the right half counts: exactly its L1 sum
    _, one = _objective(terms, {"min_reprojection": 1.0}, {"min_reprojection": {"error": "l1"}})(_step(ref, [v0]))
    torch.testing.assert_close(one["min_reprojection"], (ref - v0).abs().sum())


def test_automask_masks_exactly_the_static_pixels(terms):
    """Columns 0-2 do not move (live == reference there) while the warp gets them wrong: those
    pixels take the identity error (0, no gradient); elsewhere the warp is right."""
    torch.manual_seed(4)
    ref = torch.rand(1, 3, 5, 10)
    synth = ref.clone()
    synth[..., :3] += 0.3  # the warp is wrong on the static columns
    live = ref + 0.6
    live[..., :3] = ref[..., :3]  # the static columns: not moving explains them
    step = _step(ref, [synth], lives=[live])
    _, parts = _objective(terms, {"automask": 1.0}, {"automask": {"error": "l1"}})(step)
    assert float(parts["automask_frac"]) == pytest.approx(3 / 10)
    assert float(parts["automask"]) == pytest.approx(0.0, abs=1e-6)
    _, plain = _objective(terms, {"min_reprojection": 1.0}, {"min_reprojection": {"error": "l1"}})(step)
    assert float(plain["min_reprojection"]) == pytest.approx(0.3 * 3 * 5 * 3, rel=1e-5)  # 0.3 x 3 ch x 15 px


def test_masked_taps_never_win_the_minimum(terms):
    ref = torch.zeros(1, 3, 2, 2)
    good, bad = torch.zeros(1, 3, 2, 2), torch.ones(1, 3, 2, 2)
    mask_good = torch.tensor([[[[True, False], [True, True]]]])
    step = _step(ref, [good, bad], masks=[mask_good, torch.ones(1, 1, 2, 2, dtype=torch.bool)])
    _, parts = _objective(terms, {"min_reprojection": 1.0}, {"min_reprojection": {"error": "l1"}})(step)
    assert float(parts["min_reprojection"]) == pytest.approx(3.0)  # the masked pixel takes view 1's error


@pytest.mark.parametrize("options, message", [
    ({"error": "l2"}, "loss.options.automask.error: must be one of ssim_l1, l1"),
    ({"alpha": 2}, "loss.options.automask.alpha: expected a number in [0, 1]"),
    ({"window": "huge"}, "loss.options.automask.window"),
    ({"scales": 4}, "loss.options.automask.scales: unknown option"),
])
def test_bad_options_name_the_key(terms, options, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        _objective(terms, {"automask": 1.0}, {"automask": options})


def test_learnable_decoder_gives_coarser_outputs():
    from featrecon.models import DepthNet

    net = DepthNet(encoder="resnet18", decoder="learnable", scales=4).eval()
    with torch.no_grad():
        out = net(torch.rand(1, 3, 64, 128))
    shapes = [tuple(x.shape[-2:]) for x in out["inv_depth_scales"]]
    assert shapes == [(64, 128), (32, 64), (16, 32), (8, 16)]
    assert out["inv_depth_scales"][0] is out["inv_depth"]
    assert "inv_depth_scales" not in DepthNet(encoder="resnet18", decoder="learnable")(torch.rand(1, 3, 64, 128))
    with pytest.raises(ValueError, match="learnable"):
        DepthNet(encoder="resnet18", decoder="bilinear", scales=2)
    with pytest.raises(ConfigError, match="model.scales=2: needs model.decoder=learnable"):
        load_config(overrides=["model.scales=2", "model.decoder=bilinear"])


def test_multiscale_of_a_constant_depth_is_the_full_resolution_term(terms):
    """A constant inverse depth is the same at every scale, so every coarser scale, upsampled and
    warped again, gives exactly the full-resolution minimum-reprojection error."""
    from featrecon.training.system import DepthVOSystem

    torch.manual_seed(5)
    B, H, W = 2, 24, 40
    ref, live_a, live_b = torch.rand(B, 3, H, W), torch.rand(B, 3, H, W), torch.rand(B, 3, H, W)
    K = torch.tensor([[30.0, 0, 20], [0, 30, 12], [0, 0, 1]]).expand(B, 3, 3)
    T = torch.eye(4).repeat(B, 1, 1)
    T[:, 0, 3] = -0.5
    inv = torch.full((B, 1, H, W), 0.2)
    depth = 1.0 / (inv + 1e-4)
    warp = DepthVOSystem._warp
    views = []
    for name, live in (("stereo", live_a), ("temporal", live_b)):
        warped, valid = warp(live, depth, T, K, K, None)
        views.append(View(name, live, T, K, K, warped, valid, warped, None))
    coarse = [inv] + [torch.full((B, 1, H // s, W // s), 0.2) for s in (2, 4, 8)]
    step = StepData(batch={}, ref=ref, outputs={"inv_depth": inv, "depth": depth, "inv_depth_scales": coarse},
                    views=views, warp=warp, out_of_view="zeros")
    cfg_overrides = {"min_reprojection": {"error": "l1"}, "multiscale": {"error": "l1"}}
    cfg = load_config(overrides=["model.decoder=learnable", "model.scales=4"])
    cfg.loss.terms, cfg.loss.options = {"min_reprojection": 1.0, "multiscale": 1.0}, cfg_overrides
    _, parts = Objective(terms, cfg)(step)
    for k in (1, 2, 3):
        torch.testing.assert_close(parts[f"multiscale_s{k}"], parts["min_reprojection"], rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(parts["multiscale"], parts["min_reprojection"], rtol=1e-5, atol=1e-4)
    cfg1 = load_config()
    cfg1.loss.terms, cfg1.loss.options = {"multiscale": 1.0}, {}
    with pytest.raises(ConfigError, match="needs model.scales=2..4"):
        Objective(terms, cfg1)


@pytest.mark.slow
def test_training_with_the_later_methods_objective(tmp_path):
    """Two steps with {ir: 0, automask: 1, multiscale: 1} at 4 scales: every part logged and finite."""
    import json

    from featrecon.data.kitti.odometry import KittiOdometry
    from featrecon.data.synthetic import render_dataset
    from featrecon.training.trainer import Trainer

    root = render_dataset(tmp_path / "kitti", sequences=1, frames=4, width=128, height=40)
    cfg = load_config(overrides=["data.width=128", "data.height=40", "train.batch_size=1", "data.num_workers=0",
                                 "train.log_every=1", "train.val_every=0", "train.panel_every=0",
                                 "train.ckpt_every=1000", "model.encoder=resnet18", "train.steps=2",
                                 "model.decoder=learnable", "model.scales=4", "loss.terms.ir=0",
                                 "loss.terms.automask=1", "loss.terms.multiscale=1"])
    Trainer(cfg, tmp_path / "run", quiet=True, datasets=(KittiOdometry(root, ["00"], 128, 40, depth_gt=False), None)).run()
    recs = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    for r in recs:
        for key in ("automask", "automask_frac", "multiscale", "multiscale_s1", "multiscale_s3", "ds"):
            assert key in r and r[key] is not None and np.isfinite(r[key]), key
        assert r["loss"] == pytest.approx(r["automask"] + r["multiscale"] + 10 * r["ds"], rel=1e-5)


def test_feature_term_minimum_takes_the_view_that_explains_each_pixel(terms):
    """``loss.options.fr.combine=min`` on the rgb feature, identity poses (the warp returns the live
    view): view 0 is right on the left half, view 1 on the right half -> minimum 0, sum > 0; with
    one view the minimum is that view's L1, in both reductions."""
    from featrecon.geometry import inverse_warp
    from featrecon.objective import TermContext
    from featrecon_plugins.rgb.feature import RGBFeature

    torch.manual_seed(5)
    B, H, W = 1, 6, 8
    ref, wrong = torch.rand(B, 3, H, W), torch.rand(B, 3, H, W)
    v0, v1 = ref.clone(), ref.clone()
    v0[..., 4:] = wrong[..., 4:]
    v1[..., :4] = wrong[..., :4]
    K = torch.tensor([[8.0, 0, 3.5], [0, 8.0, 2.5], [0, 0, 1]])[None].repeat(B, 1, 1)
    depth = torch.full((B, 1, H, W), 5.0)

    def step(lives):
        views = [View(f"v{i}", live, torch.eye(4)[None].repeat(B, 1, 1), K, K, live, None, live, None)
                 for i, live in enumerate(lives)]
        return StepData(batch={}, ref=ref, outputs={"depth": depth, "inv_depth": 1 / depth}, views=views,
                        warp=lambda src, d, T, Kr, Ks, fill=None: inverse_warp(src, d, T, Kr, Ks, fill=fill),
                        out_of_view="mean")

    def fr(combine, lives, reduction="sum"):
        cfg = load_config(overrides=[f"loss.reduction={reduction}"])
        term = terms.get("fr").factory({"combine": combine}, TermContext(config=cfg, feature=RGBFeature()))
        return term(step(lives))

    assert float(fr("min", [v0, v1])["fr"]) == pytest.approx(0.0, abs=1e-5)
    both = fr("sum", [v0, v1])
    assert float(both["fr"]) > 1.0 and set(both) == {"fr", "fr_v0", "fr_v1"}
    for reduction, want in (("sum", (ref - v0).abs().sum()), ("mean", (ref - v0).abs().mean())):
        torch.testing.assert_close(fr("min", [v0], reduction)["fr"], want, rtol=1e-5, atol=1e-5)
    with pytest.raises(ConfigError, match="loss.options.fr.combine: must be one of sum, min"):
        terms.get("fr").factory({"combine": "max"}, TermContext(config=load_config(), feature=RGBFeature()))
