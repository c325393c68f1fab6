"""featrecon/feature_cache.py: a frozen extractor's maps computed once per distinct image."""
import pytest
import torch

from featrecon.feature_cache import FeatureCache


class Counting(torch.nn.Module):
    """A fixed conv that records the batch size of every call."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.conv = torch.nn.Conv2d(3, 4, 3, padding=1)
        self.calls = []

    @torch.no_grad()
    def forward(self, x):
        self.calls.append(x.shape[0])
        return self.conv(x)


def test_maps_equal_the_extractor_and_repeats_are_not_recomputed():
    fx, cache = Counting(), FeatureCache(2 ** 20)
    a = torch.rand(4, 3, 6, 8)
    torch.testing.assert_close(cache(fx, a), fx.conv(a))
    b = torch.cat([a[2:], torch.rand(2, 3, 6, 8)])  # two seen, two new
    torch.testing.assert_close(cache(fx, b), fx.conv(b))
    assert fx.calls == [4, 2] and (cache.hits, cache.misses) == (2, 6) and len(cache) == 6


def test_an_image_twice_in_one_batch_is_computed_once():
    fx, cache = Counting(), FeatureCache(2 ** 20)
    x = torch.rand(1, 3, 6, 8)
    out = cache(fx, torch.cat([x, x, torch.rand(1, 3, 6, 8)]))
    assert fx.calls == [2] and torch.equal(out[0], out[1])


def test_a_changed_pixel_is_a_miss():
    fx, cache = Counting(), FeatureCache(2 ** 20)
    x = torch.rand(1, 3, 6, 8)
    cache(fx, x)
    y = x.clone()
    y[0, 1, 2, 3] += 1e-6
    torch.testing.assert_close(cache(fx, y), fx.conv(y))
    assert fx.calls == [1, 1] and cache.misses == 2


def test_least_recently_used_maps_go_beyond_the_limit():
    fx = Counting()
    one = 4 * 6 * 8 * 4  # bytes of one (4, 6, 8) float32 map
    cache = FeatureCache(2 * one)
    x = torch.rand(3, 3, 6, 8)
    cache(fx, x[:1]), cache(fx, x[1:2]), cache(fx, x[:1])  # x0 used last
    cache(fx, x[2:3])  # evicts x1
    assert len(cache) == 2 and cache.nbytes == 2 * one
    cache(fx, x[:1])
    assert fx.calls == [1, 1, 1]  # x0 still held
    cache(fx, x[1:2])
    assert fx.calls == [1, 1, 1, 1]  # x1 recomputed
    with pytest.raises(ValueError, match="max_bytes"):
        FeatureCache(0)
