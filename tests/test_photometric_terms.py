"""The photometric loss-term plugins (ssim_l1, min_reprojection, automask) against independent truths."""
import numpy as np
import pytest
import torch
from kornia.metrics import ssim as kornia_ssim

from featrecon.config import load_config
from featrecon.errors import ConfigError
from featrecon.objective import Objective, StepData, View
from featrecon.plugins import load_plugins
from featrecon_plugins.photometric import photometric_error, ssim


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
    ({"error": "l2"}, "loss.options.automask.error: expected one of ssim_l1, l1"),
    ({"alpha": 2}, "loss.options.automask.alpha: expected a number in [0, 1]"),
    ({"window": "huge"}, "loss.options.automask.window"),
    ({"scales": 4}, "loss.options.automask.scales: unknown option"),
])
def test_bad_options_name_the_key(terms, options, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        _objective(terms, {"automask": 1.0}, {"automask": options})
