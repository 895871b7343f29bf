"""A model's background: a bounded sample of objects it has seen, unlabelled for any new word.

A new colour's refit (:func:`gal_ppl.learning.generative.background_evidence`) labels these
objects by a mixture with the word's tight class, so that an object nearer an unnamed
neighbour kind than the word is a negative the lessons never showed. The sample is kept on the
classifier bank (``bank.background_``: ``{channel: (n, D) raw features}``, at most
``MAX_BACKGROUND`` rows a channel), so that ``gal serve``'s undo copy of the model copies it and
reset restores the one the server started with; a model folder writes it as the tensors
``background.<channel>`` of its tensor file (:mod:`gal_ppl.model_files`). A bootstrapped model
(:func:`gal_ppl.bootstrap.bootstrap`) keeps its bootstrap scenes' objects (:func:`keep_background`);
``gal train`` passes its initial model's on.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from gal_ppl.errors import GalError

__all__ = ["BACKGROUND_ATTR", "BACKGROUND_CHANNELS", "MAX_BACKGROUND", "background_sample", "backgrounds",
           "keep_background", "set_background"]

DT = torch.float64

#: the channels whose objects a bootstrapped model keeps as its background (the mixture's
#: ``"hue"`` summary needs the 64 colour features; the shape channel has no background)
BACKGROUND_CHANNELS = ("color",)
#: the most background objects a model keeps per channel (a model folder holds them)
MAX_BACKGROUND = 1024
#: the bank attribute the background lives on (so undo's copy of the model copies it, and a
#: model folder writes it: ``background.<channel>`` in its tensor file, :mod:`gal_ppl.model_files`)
BACKGROUND_ATTR = "background_"


def backgrounds(model_or_bank: Any) -> dict[str, torch.Tensor]:
    """``{channel: (n, D) raw features}``: the background kept by :func:`set_background` (on the
    model's bank; a model or a bank may be given), empty when none."""
    bank = getattr(model_or_bank, "bank", model_or_bank)
    return getattr(bank, BACKGROUND_ATTR, None) or {}


def set_background(model: Any, channel: str, features: Any) -> None:
    """Keep ``features`` (raw ``(n, D)`` features of ``channel``: objects the model has seen, e.g.
    its bootstrap scenes', unlabelled for any new word; at most ``MAX_BACKGROUND`` rows) as the
    background of a new classifier's refit on that channel (:func:`background_evidence`);
    ``None`` removes it. It is kept on the model's bank (``bank.background_``)."""
    bank = getattr(model, "bank", model)
    store = dict(backgrounds(bank))
    if features is None:
        store.pop(channel, None)
    else:
        x = torch.as_tensor(features, dtype=DT)
        d = bank.dims_.get(channel)
        if x.ndim != 2 or d is None or x.shape[1] != d or not len(x) or not bool(torch.isfinite(x).all()):
            raise GalError(f"background of channel {channel!r}: finite (n, {d}) features, got shape {tuple(x.shape)}")
        if len(x) > MAX_BACKGROUND:
            raise GalError(f"background of channel {channel!r}: at most {MAX_BACKGROUND} objects, got {len(x)} "
                           "(background_sample draws a bounded sample)")
        store[channel] = x.clone()
    setattr(bank, BACKGROUND_ATTR, store)


def background_sample(features: Any, cap: int = MAX_BACKGROUND, seed: int = 0) -> torch.Tensor:
    """The distinct rows of ``features`` (``(n, D)``, in :func:`torch.unique`'s sorted order), at
    most ``cap`` of them: past ``cap`` a uniform draw without replacement, seeded by ``seed``,
    kept in that order."""
    x = torch.unique(torch.as_tensor(features, dtype=DT), dim=0)
    if cap < 1:
        raise GalError(f"a background sample needs cap >= 1, got {cap}")
    if len(x) > cap:
        keep = torch.randperm(len(x), generator=torch.Generator().manual_seed(int(seed)))[:cap]
        x = x[keep.sort().values]
    return x


def keep_background(model: Any, scenes: Any, channels: Sequence[str] | None = None,
                    cap: int = MAX_BACKGROUND, seed: int = 0) -> dict[str, int]:
    """Give ``model`` the objects of ``scenes`` (featurised scenes) as its background on each of
    ``channels`` (default ``BACKGROUND_CHANNELS``, those of them the bank has with 64 features):
    :func:`background_sample` of their raw features. What :func:`gal_ppl.bootstrap.bootstrap`
    does with the scenes it was trained on. Returns ``{channel: objects kept}``."""
    bank = model.bank
    if channels is None:   # the default channels where the bank has the 64 colour features
        chans = [c for c in BACKGROUND_CHANNELS if bank.dims_.get(c) == 64]
    else:
        chans = [c for c in channels if c in bank.dims_]
    out = {}
    for ch in chans:
        rows = [torch.as_tensor(o.features[ch], dtype=DT).reshape(-1) for s in scenes for o in s.objects
                if o.features and ch in o.features]
        if not rows:
            continue
        x = background_sample(torch.stack(rows), cap, seed)
        set_background(model, ch, x)
        out[ch] = len(x)
    return out
