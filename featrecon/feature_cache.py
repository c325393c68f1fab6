"""Content-keyed cache of a frozen feature extractor's maps (``loss.options.fr.cache_mb``).

Without augmentation (the paper trains without any) the feature loss sees the same frames over
and over, and a frozen extractor maps each to the same features: ``FeatureCache(max_bytes)``
computes each image's map once and serves it again while it fits. Keys are the image's bytes
(a 128-bit BLAKE2b digest with its shape and dtype), so any change of an image (an augmentation,
a new frame) is a miss, never a stale map. Least recently used maps are dropped beyond
``max_bytes``, held where the maps are computed (GPU memory for a run on a GPU). Only for
extractors whose output depends on the image alone: not trainable, in eval mode (the caller
checks ``trainable``).
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict

import torch

__all__ = ["FeatureCache"]


def image_keys(images: torch.Tensor) -> list[tuple]:
    """(N, C, H, W) images -> N keys of their content, shape and dtype (one copy to the host)."""
    raw = images.detach().cpu().contiguous().reshape(len(images), -1).view(torch.uint8).numpy()
    shape, dtype = tuple(images.shape[1:]), str(images.dtype)
    return [(shape, dtype, hashlib.blake2b(row.tobytes(), digest_size=16).digest()) for row in raw]


class FeatureCache:
    """``cache(extractor, images)``: ``(N, 3, H, W)`` -> ``(N, C, h, w)`` = ``extractor(images)``,
    each image's map computed only when its key is not held (the missing ones in one batch).

    ``hits`` / ``misses`` count images served from the cache / computed; ``nbytes`` is what it holds.
    """

    def __init__(self, max_bytes: int) -> None:
        if max_bytes <= 0:
            raise ValueError(f"max_bytes must be > 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._maps: OrderedDict[tuple, torch.Tensor] = OrderedDict()
        self.nbytes = self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._maps)

    @torch.no_grad()
    def __call__(self, extractor, images: torch.Tensor) -> torch.Tensor:
        keys = image_keys(images)
        fresh: dict[tuple, torch.Tensor] = {}
        todo, queued = [], set()  # each missing image once, even if the batch holds it twice
        for i, k in enumerate(keys):
            if k not in self._maps and k not in queued:
                todo.append(i)
                queued.add(k)
        if todo:
            computed = extractor(images[todo])
            for i, fmap in zip(todo, computed):
                fresh[keys[i]] = fmap.clone()
        out = []
        for k in keys:
            if k in fresh:
                out.append(fresh[k])
            else:
                self._maps.move_to_end(k)
                out.append(self._maps[k])
        self.hits += len(keys) - len(todo)
        self.misses += len(todo)
        for k, fmap in fresh.items():
            self._store(k, fmap)
        return torch.stack(out, 0)

    def _store(self, key: tuple, fmap: torch.Tensor) -> None:
        size = fmap.numel() * fmap.element_size()
        if size > self.max_bytes:
            return  # one map larger than the whole cache: never held
        self._maps[key] = fmap
        self.nbytes += size
        while self.nbytes > self.max_bytes:
            _, old = self._maps.popitem(last=False)
            self.nbytes -= old.numel() * old.element_size()
