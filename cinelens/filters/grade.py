"""Exposure, fades and cross-dissolves in scene-linear light (P&C 1981 §1: "fade in, fade out").

All three are linear in the light, applied to scene-linear (B, C, H, W) tensors; a per-frame parameter may
be a float or a (B,) tensor (one value per image of the batch).

Colour is premultiplied by alpha (the OpenEXR convention: R, G, B are the light a pixel sends, A its
coverage). Exposure and fades act on premultiplied R, G, B and leave A as it is (Porter & Duff 1984,
"Compositing Digital Images", the unary *darken* operator ``(φr, φg, φb, α)``); a cross-dissolve mixes R, G,
B and A alike (their *dissolve* ``(δr, δg, δb, δα)`` of each frame, summed with *plus*).

* exposure: ``I · 2^stops`` (of premultiplied colour: exposure is linear, so this is the straight
  colour's exposure, premultiplied).
* fade: ``a · I + (1 - a) · α · colour`` with ``a`` the fade amount (1 = the picture, 0 = the fade colour,
  black by default) and ``α`` the image's alpha (1 without one). Where ``α > 0`` this is exactly
  un-premultiplying, fading the straight colour ``I / α`` and premultiplying again; the fade colour covers
  what the picture covers, so transparent film stays transparent and an opaque frame stays opaque; light
  with no coverage (additive glare over ``α = 0``) is scaled by ``a`` like the rest of the picture, so a
  full fade to black is black everywhere. The end points are exact: ``a = 1`` returns the image bit for
  bit, ``a = 0`` the colour times alpha exactly (``0.0`` for black), whatever the image holds (even
  inf / NaN).
* cross-dissolve: ``(1 - t) · A + t · B`` of every channel (RGBA: premultiplied colour and alpha mixed
  alike); ``t = 0`` is exactly A, ``t = 1`` exactly B.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from cinelens.errors import InputError, OptionError
from cinelens.filters.convolve import check_image


def _per_image(name: str, value, image: torch.Tensor, lo: float | None, hi: float | None) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.float64)
    if t.ndim > 1 or (t.ndim == 1 and t.shape[0] not in (1, image.shape[0])):
        raise OptionError(name, tuple(t.shape), f"a number or one value per image ({image.shape[0]})")
    if not bool(torch.isfinite(t).all()):
        raise OptionError(name, value, "a finite number")
    if (lo is not None and bool((t < lo).any())) or (hi is not None and bool((t > hi).any())):
        raise OptionError(name, value, f"a number in [{lo}, {hi}]")
    return t.reshape(-1, 1, 1, 1).to(device=image.device, dtype=image.dtype)


def exposure(image: torch.Tensor, stops) -> torch.Tensor:
    """Scale the light by ``2 ** stops`` (the camera's ``exposure`` attribute, in stops).

    Shape: (B, C, H, W) in and out; ``stops`` a float or (B,).
    """
    check_image(image)
    s = _per_image("exposure", stops, image, None, None)
    return image * torch.exp2(s)


def _colour(colour, image: torch.Tensor) -> torch.Tensor:
    c = torch.as_tensor(colour if colour is not None else 0.0, dtype=torch.float64)
    if c.ndim == 0:
        c = c.expand(image.shape[1])
    if c.ndim != 1 or c.shape[0] not in (1, image.shape[1]):
        raise OptionError(
            "fade colour",
            tuple(c.tolist()) if c.ndim == 1 else c,
            f"one number or {image.shape[1]} numbers (one per channel)",
        )
    if not bool(torch.isfinite(c).all()):
        raise OptionError("fade colour", c.tolist(), "finite numbers")
    return c.reshape(1, -1, 1, 1).to(device=image.device, dtype=image.dtype).expand(1, image.shape[1], 1, 1)


def fade(
    image: torch.Tensor,
    amount,
    colour: float | Sequence[float] | None = None,
    *,
    alpha: torch.Tensor | None = None,
) -> torch.Tensor:
    """Fade to (or from) a colour: ``amount · I + (1 - amount) · alpha · colour`` in scene-linear light.

    Parameters
    ----------
    image : torch.Tensor, (B, C, H, W)
        Colour premultiplied by ``alpha``.
    amount : float or (B,) tensor
        1 = the picture unchanged (exactly), 0 = the fade colour (exactly); in [0, 1].
    colour : float or sequence of C floats, optional
        The colour faded to, scene-linear, straight (it covers what the picture covers); black by default.
    alpha : torch.Tensor, (B, 1, H, W), optional
        The image's alpha (coverage), left as it is; none is alpha 1 (an opaque image).

    Returns
    -------
    torch.Tensor, (B, C, H, W)
        Premultiplied by ``alpha``: where ``alpha > 0`` the straight colour ``I / alpha`` faded and
        premultiplied again (module notes).
    """
    check_image(image)
    a = _per_image("fade", amount, image, 0.0, 1.0)
    c = _colour(colour, image)
    a = a.expand(image.shape[0], 1, 1, 1)
    if alpha is not None:
        b, _, h, w = image.shape
        if alpha.ndim != 4 or alpha.shape[0] not in (1, b) or alpha.shape[1:] != (1, h, w):
            raise InputError(f"fade: alpha is {tuple(alpha.shape)}; expected ({b}, 1, {h}, {w})")
        c = c * alpha.to(image.device, image.dtype)
    mixed = image * a + c * (1.0 - a)
    out = torch.where(a == 1.0, image, mixed)
    return torch.where(a == 0.0, c.expand_as(image), out)


def fade_amount(
    frame: float, start: float, end: float, direction: str = "in", curve: str = "linear"
) -> float:
    """The fade amount at ``frame`` for a fade running from ``start`` to ``end`` (inclusive frame numbers).

    ``direction="in"`` goes from 0 (colour) at ``start`` to 1 (picture) at ``end``; ``"out"`` the other way.
    ``curve="linear"`` or ``"smooth"`` (smoothstep ``3t² - 2t³``). Clamped outside the range.
    """
    if direction not in ("in", "out"):
        raise OptionError("fade direction", direction, "in or out")
    if curve not in ("linear", "smooth"):
        raise OptionError("fade curve", curve, "linear or smooth")
    if not end > start:
        raise OptionError("fade range", (start, end), "an end frame after the start frame")
    t = min(1.0, max(0.0, (float(frame) - start) / (end - start)))
    if curve == "smooth":
        t = t * t * (3.0 - 2.0 * t)
    return t if direction == "in" else 1.0 - t


def cross_dissolve(a: torch.Tensor, b: torch.Tensor, t) -> torch.Tensor:
    """Mix two images: ``(1 - t) · a + t · b``; exactly ``a`` at ``t = 0`` and exactly ``b`` at ``t = 1``.

    Every channel is mixed: premultiplied R, G, B and A alike (a dissolve of RGBA frames is the linear
    mix of RGBA, what a compositor's dissolve does).
    Shape: ``a`` and ``b`` (B, C, H, W), equal; ``t`` a float or (B,) in [0, 1].
    """
    check_image(a, "first image")
    check_image(b, "second image")
    if a.shape != b.shape:
        raise InputError(f"cross-dissolve: the images differ in shape: {tuple(a.shape)} and {tuple(b.shape)}")
    w = _per_image("mix", t, a, 0.0, 1.0).expand(a.shape[0], 1, 1, 1)
    mixed = a * (1.0 - w) + b.to(a.device, a.dtype) * w
    out = torch.where(w == 0.0, a, mixed)
    return torch.where(w == 1.0, b.to(a.device, a.dtype), out)


def dissolve_plan(n_a: int, n_b: int, overlap: int) -> list[tuple[int | None, int | None, float]]:
    """Frames of a cross-dissolve between a sequence of ``n_a`` and one of ``n_b`` frames.

    The last ``overlap`` frames of A dissolve into the first ``overlap`` of B; the result has
    ``n_a + n_b - overlap`` frames. Each entry is ``(index in A or None, index in B or None, t)`` with the
    mix ``t = (k + 1) / (overlap + 1)`` on the ``k``-th overlapping frame (so neither end of the dissolve
    is a pure copy), 0 before it and 1 after it.
    """
    if n_a < 1 or n_b < 1:
        raise InputError(f"cross-dissolve: both sequences need frames (got {n_a} and {n_b})")
    if not (0 <= overlap <= min(n_a, n_b)):
        raise OptionError("overlap", overlap, f"a number of frames from 0 to {min(n_a, n_b)}")
    plan: list[tuple[int | None, int | None, float]] = [(i, None, 0.0) for i in range(n_a - overlap)]
    for k in range(overlap):
        plan.append((n_a - overlap + k, k, (k + 1) / (overlap + 1)))
    plan += [(None, j, 1.0) for j in range(overlap, n_b)]
    return plan
