"""Checkpoints: written atomically, loaded safely, enough to rebuild the models alone.

A low floor of the package: it needs only the config, the errors and atomic file writes, so
trainers, evaluation, model loading (:mod:`featrecon.models.loading`) and plugins all build on it.

A checkpoint is a dict of plain types and tensors only, so it loads with
``torch.load(weights_only=True)`` (a pickle that would execute code is refused):

    {"format": "featrecon-checkpoint", "version": 1, "kind": "depth_vo" (featrecon train) | a plugin trainer's,
     "step": int, "config": <featrecon.config.to_dict(cfg)>, "models": {name: state_dict},
     "optimizer": state_dict, "scheduler": state_dict, "rng": {...}, "sampler": {...},
     "metrics": {...}, "featrecon_version": str}
"""
from __future__ import annotations

import io
import os
import pickle
import random
import re
import warnings
from pathlib import Path

import numpy as np
import torch

from featrecon import __version__
from featrecon.config import Config, from_dict
from featrecon.errors import CheckpointError, ConfigError
from featrecon.io import atomic_write_bytes

FORMAT = "featrecon-checkpoint"
#: 2 (2026-12-21): the stored config holds every field of its time, so a field it lacks takes today's
#: default; version-1 checkpoints (earlier) get the rules of :func:`_migrate_config` first.
VERSION = 2
LATEST = "latest.pt"


def save_checkpoint(path: str | os.PathLike, state: dict) -> None:
    """Serialise ``state`` to memory, then replace ``path`` atomically (temp + fsync + rename)."""
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "version": VERSION, "featrecon_version": __version__, **state}, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | os.PathLike, kind: str | None = None, map_location="cpu") -> dict:
    """Load a featrecon checkpoint with ``weights_only=True``; one-line CheckpointError otherwise."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        with warnings.catch_warnings():  # e.g. "Detected pickle protocol 4": the error below says enough
            warnings.simplefilter("ignore")
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(f"{path}: refused to load: not a plain-data checkpoint "
                              f"({' '.join(_unpickling_reason(exc).split())}); {_expected(kind)}") from None
    except Exception as exc:  # truncated zip, garbage bytes, ...
        detail = " ".join(str(exc).split())
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {detail}); "
                              f"{_expected(kind)}") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a featrecon checkpoint (no 'format: {FORMAT}' entry); {_expected(kind)}")
    if kind is not None and ckpt.get("kind") != kind:
        raise CheckpointError(f"{path}: expected a {kind!r} checkpoint, got {ckpt.get('kind')!r}")
    return ckpt


def _expected(kind: str | None) -> str:
    what = f"a {kind!r} checkpoint" if kind else "a checkpoint"
    return f"expected {what} written by featrecon (torch.save of a dict with 'format: {FORMAT}', e.g. latest.pt)"


def _unpickling_reason(exc: Exception) -> str:
    """The informative line of torch's multi-line weights_only refusal (what it would have run)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    named = [ln for ln in lines if "GLOBAL" in ln or "Unsupported" in ln]
    if named:  # e.g. "WeightsUnpickler error: Unsupported global: GLOBAL posix.system was not an allowed ..."
        return named[0].replace("WeightsUnpickler error: ", "").split(" Please use")[0]
    boiler = ("Weights only load failed", "Please file an", "Check the documentation")
    return next((ln for ln in lines if not ln.startswith(boiler)), lines[0] if lines else type(exc).__name__)


def _migrate_config(stored: dict, version: int = 1) -> dict:
    """The stored config of a checkpoint of format ``version`` -> the current keys (checkpoints stay
    loadable). Version 2 needs nothing; a version-1 checkpoint was written while these changed:

    * ``loss.mask`` (bool) became ``loss.out_of_view``: true -> ``ignore``, false -> ``zeros``.
    * configs without ``model.bilinear_upsample`` / ``model.depth_activation`` were trained with the
      earlier decoders: bilinear interpolation without the released code's x2 gains
      (``bilinear_gain=1``, plain ReLU) and a ReLU head on the learnable decoder (``relu``).
    * configs without ``model.vo_input`` fed the VO net ImageNet-normalised images (``imagenet``).
    """
    if version >= 2:
        return stored
    model = stored.get("model")
    if isinstance(model, dict) and "bilinear_upsample" not in model:
        stored = {**stored, "model": {**model, "bilinear_upsample": "interpolate", "bilinear_activation": "relu",
                                      "bilinear_gain": 1.0,
                                      "depth_activation": model.get("depth_activation", "relu")}}
    model = stored.get("model")
    if isinstance(model, dict) and "vo_input" not in model:
        stored = {**stored, "model": {**model, "vo_input": "imagenet"}}
    loss = stored.get("loss")
    if isinstance(loss, dict) and "mask" in loss and "out_of_view" not in loss:
        stored = {**stored, "loss": {k: v for k, v in loss.items() if k != "mask"}}
        stored["loss"]["out_of_view"] = "ignore" if loss["mask"] else "zeros"
    return stored


def checkpoint_config(ckpt: dict, path: str | os.PathLike = "checkpoint") -> Config:
    try:
        return from_dict(_migrate_config(ckpt["config"], int(ckpt.get("version", 1))),
                         where=f"{path}: stored config: ")
    except (KeyError, ConfigError) as exc:
        raise CheckpointError(f"{path}: stored config is unusable ({exc})") from None


def load_state(module: torch.nn.Module, state: dict, what: str, path: str | os.PathLike,
               may_lack: tuple = ()) -> list[str]:
    """Strict ``load_state_dict``; a mismatch names the checkpoint and the first keys.

    ``may_lack``: key prefixes the state may lack (those parameters keep their initialisation,
    as Caffe's ``--weights`` copies layers by name); the keys that did are returned.
    """
    state = {k[7:] if k.startswith("module.") else k: v for k, v in state.items()}
    try:
        result = module.load_state_dict(state, strict=False)
    except RuntimeError as exc:  # size mismatch
        msg = " ".join(str(exc).split())
        raise CheckpointError(f"{path}: {what} weights do not fit this model ({msg[:200]})") from None
    parts = []
    lacking = [k for k in result.missing_keys if k.startswith(tuple(may_lack))] if may_lack else []
    missing = [k for k in result.missing_keys if k not in lacking]
    if missing:
        parts.append(f"missing {', '.join(missing[:3])}")
    if result.unexpected_keys:
        parts.append(f"unexpected {', '.join(result.unexpected_keys[:3])}")
    if parts:
        raise CheckpointError(f"{path}: {what} weights do not fit this model ({'; '.join(parts)})")
    return lacking


# ------------------------------------------------------------------ RNG states

def seed_all(seed: int) -> None:
    """Seed torch, numpy and Python's ``random`` with ``seed``: every trainer starts the same way."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def rng_state() -> dict:
    """Torch, numpy and Python RNG states as plain types / tensors."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "gauss": float(np_state[4])},
        "python": {"version": py_state[0], "state": list(py_state[1]), "gauss": py_state[2]},
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))

