"""Fractional opacity as film coverage: what the layered composite reads a layer's alpha from.

A sample stands for a film area (its ``weight``); the layered composite takes a layer's alpha from the area
its opaque samples cover and complements the rest with transparent film. A sample of opacity ``0 < a < 1``
(a renderer's antialiased silhouette against an empty sky, a veil, a deep sample) is the same light as
opaque film of area ``w a`` with its straight colour and open film of area ``w (1 - a)``: so it is split,
as :mod:`cinelens.samples.deep_input` does with a deep image's samples. Kept whole, its open part would be
counted twice (the layer's alpha came out ``a / (2 - a)``: 1/3 for a pixel at 50 %).
"""

from __future__ import annotations

from dataclasses import replace

import torch

from cinelens.samples.buffer import CHANNELS, SampleBuffer

#: Opacities below this are left as they are (their straight colour would be a premultiplied colour over a
#: vanishing alpha; what they leave open differs from their whole area by less than this).
MIN_COVERAGE_ALPHA: float = 1e-6


def alpha_as_coverage(samples: SampleBuffer) -> SampleBuffer:
    """``samples`` with each of opacity ``0 < a < 1`` (at least :data:`MIN_COVERAGE_ALPHA`) as two: opaque
    film of weight ``w a`` with the straight colour ``rgb / a`` (the same light), in its place, and a
    transparent sample (alpha 0, no light, surface id -1) of weight ``w (1 - a)`` with the same position,
    footprint, depths, motion and layer, appended. The buffer itself where no sample is fractional."""
    a = samples.alpha
    part = torch.nonzero((a >= MIN_COVERAGE_ALPHA) & (a < 1.0)).squeeze(1)
    if part.numel() == 0:
        return samples
    ap = a.index_select(0, part)
    opaque = {name: getattr(samples, name) for name in CHANNELS}
    for name in ("rgb", "alpha", "weight"):  # (the others stay as they are)
        opaque[name] = opaque[name].clone()
    opaque["rgb"][part] = samples.rgb.index_select(0, part) / ap[:, None]
    opaque["alpha"][part] = 1.0
    opaque["weight"][part] = samples.weight.index_select(0, part) * ap
    open_film = {name: getattr(samples, name).index_select(0, part) for name in CHANNELS}
    open_film["rgb"] = torch.zeros_like(open_film["rgb"])
    open_film["alpha"] = torch.zeros_like(ap)
    open_film["weight"] = open_film["weight"] * (1.0 - ap)
    open_film["surface_id"] = torch.full_like(open_film["surface_id"], -1)
    return replace(samples, **{name: torch.cat([opaque[name], open_film[name]]) for name in CHANNELS})
