"""Occlusion that depends on where a ray crosses the lens: the layered composite per sector of the lens.

The layered composite weights a farther layer's blurred light by the fraction of the whole lens that the
nearer layers leave open (front-to-back "over"). Where a blurred surface lies over another blurred
surface that is not the thin-lens ray integral: the rays that pass a blurred occluder's rim cross the lens
on one side of it and see the part of the farther surface next to the occluder, not the part behind it
(docs/focus.md, "Hidden samples"; docs/validation.md measures the gap). The thin-lens image is the sum,
over any partition of the lens into parts, of the image through each part (each ray crosses the lens at
one point). So the lens is cut into ``n`` equal sectors about its centre, one layered composite is made
through each sector — its occlusion then only has to hold within the sector, and the sectors' images are
averaged (equal areas carry equal light).

The image of a point through one sector: a ray through lens point ``ℓ`` (unit disc) lands on the film at
the pin-hole position plus ``s(z) ℓ``, ``s(z)`` the signed CoC radius (eq. (8) / 2: positive in front of
the focus plane, negative behind it, where the image is inverted), so the point's light through sector
``k`` is the part of its PSF table over the film offsets ``d`` with ``d / s(z)`` in sector ``k``. Each
table is split that way, pixel by pixel, by the fraction of each pixel (supersampled) whose offsets fall
in the sector, and renormalised; the sectors extend beyond the lens's rim, so a diffraction tail is split
with the rim it belongs to and the sectors' tables add up to the table. An in-focus table (radius below
half a pixel) is every sector's.
"""

from __future__ import annotations

import math

import torch

from cinelens.errors import OptionError
from cinelens.focus.psf_bank import PsfBank
from cinelens.focus.tables import LazyTables

#: Subsamples per pixel side of the sector split.
SUPERSAMPLE = 8
#: Largest number of sectors.
MAX_SECTORS = 64
#: Tables whose CoC radius is below this, px, are not split (every sector sees the whole point).
IN_FOCUS_PX = 0.5
#: More working memory per pixel when the composite runs through aperture sectors: once, and per sector
#: past the first (an upper estimate: the stacked sectors' peak grew by 98, 276 and 696 B/px over one
#: sector's with 2, 4 and 8 sectors on the 1920 x 1080 paper scene, f/5.6), bytes.
SECTORS_BYTES_PER_PX: int = 50
SECTOR_BYTES_PER_PX: int = 100

_CACHE: dict = {}


def check_sectors(n) -> int:
    """``n`` as a sector count 1..:data:`MAX_SECTORS`, else an :class:`OptionError`."""
    if (
        isinstance(n, bool)
        or not isinstance(n, (int, float))
        or int(n) != n
        or not 1 <= int(n) <= MAX_SECTORS
    ):
        raise OptionError("aperture sectors", n, f"an integer 1..{MAX_SECTORS}")
    return int(n)


def sector_shares(offset_y, offset_x, size: int, signed_radius_px: float, sectors: int) -> torch.Tensor:
    """The share of each pixel of a ``size`` x ``size`` table that each lens sector lights, (n, S, S).

    Pixel ``(a, b)`` of the table is the pixel ``(a - S // 2, b - S // 2)`` away from the sample's, which
    sits at ``(offset_x, offset_y)`` px in its own pixel. A film offset ``d`` from the sample comes from lens
    point ``d / s`` (``s`` the signed CoC radius); sector ``k`` holds the angles ``[2 pi k / n,
    2 pi (k + 1) / n)``. Each pixel is split by :data:`SUPERSAMPLE`² subsamples; the shares of a pixel add
    up to 1.
    """
    n = int(sectors)
    S = int(size)
    R = S // 2
    sub = (torch.arange(SUPERSAMPLE, dtype=torch.float64) + 0.5) / SUPERSAMPLE
    a = torch.arange(S, dtype=torch.float64) - R
    py = (a[:, None] + sub[None, :] - float(offset_y)).reshape(-1)  # (S * SS,)
    px = (a[:, None] + sub[None, :] - float(offset_x)).reshape(-1)
    sign = 1.0 if signed_radius_px >= 0 else -1.0  # behind the focus plane the lens point is mirrored
    ang = torch.atan2(sign * py[:, None], sign * px[None, :]) % (2.0 * math.pi)  # (S SS, S SS)
    k = torch.clamp((ang * (n / (2.0 * math.pi))).long(), max=n - 1)
    # Subsamples per (pixel, sector), counted: the pixel of subsample i is i // SUPERSAMPLE on each axis.
    pix = torch.arange(S).repeat_interleave(SUPERSAMPLE)  # (S SS,)
    idx = (pix[:, None] * S + pix[None, :]) * n + k
    counts = torch.bincount(idx.reshape(-1), minlength=S * S * n).to(torch.float64)
    shares = counts.view(S, S, n) / (SUPERSAMPLE * SUPERSAMPLE)  # (S, S, n)
    return shares.permute(2, 0, 1).contiguous()


def sector_banks(bank: PsfBank, focus_distance_mm: float, sectors: int) -> list[PsfBank]:
    """``bank`` split into ``sectors`` banks, one per equal sector of the lens (module docstring).

    Each table ``(C, G, G, S, S)`` becomes ``n`` tables of the same shape, each summing to 1, whose mean is
    the table wherever every sector lights part of it. ``bank.coc_radius_px`` and the depths are kept (a
    sector's light spreads as far as the lens's). Each table is split when first used; cached per bank
    (the last few). The tables are channels of :func:`stacked_sectors`' (views).
    """
    return _split(bank, focus_distance_mm, sectors)[0]


def stacked_sectors(bank: PsfBank, focus_distance_mm: float, sectors: int) -> PsfBank:
    """The ``sectors`` banks of :func:`sector_banks` as one bank whose tables hold them as channels,
    ``(n C, G, G, S, S)``: sector ``s`` is channels ``s C .. (s + 1) C - 1``. One splat through it makes
    the points' impulses and their transforms once for every sector (:func:`unstack`)."""
    return _split(bank, focus_distance_mm, sectors)[1]


def unstack(acc: torch.Tensor, sectors: int) -> list[torch.Tensor]:
    """A splat's accumulation through :func:`stacked_sectors`, ``(5, n C, H, W)``, as the ``n`` sectors'
    accumulations ``(5, C, H, W)`` (views)."""
    n = int(sectors)
    B, nC, H, W = acc.shape
    return list(acc.view(B, n, nC // n, H, W).unbind(1))


def sectors_mean(acc: torch.Tensor, sectors: int) -> torch.Tensor:
    """The mean of :func:`unstack`'s accumulations, ``(5, C, H, W)``: the same points through the whole lens
    (the thin-lens image is the sum of its sectors', each with its equal share of the light)."""
    n = int(sectors)
    B, nC, H, W = acc.shape
    return acc.view(B, n, nC // n, H, W).mean(dim=1)


def _split(bank: PsfBank, focus_distance_mm: float, sectors: int):
    """``(sector banks, stacked bank)`` of ``bank`` (cached: the last few)."""
    n = check_sectors(sectors)
    if n == 1:
        return [bank], bank
    key = (id(bank), n, float(focus_distance_mm))
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is bank:
        return hit[1], hit[2]
    U = float(focus_distance_mm)
    offs = bank.offsets.double().tolist()

    def stacked(k: int) -> torch.Tensor:  # table k split into its n sectors, as channels
        t = bank.tables[k]
        r = float(bank.coc_radius_px[k])
        z = float(bank.depths_mm[k])
        S = int(t.shape[-1])
        if r < IN_FOCUS_PX or S == 1:
            return t.repeat((n,) + (1,) * (t.dim() - 1))
        signed = r if z < U else -r
        t64 = t.double()
        parts = torch.empty((n,) + tuple(t.shape), dtype=torch.float64, device=t.device)
        for iy, oy in enumerate(offs):
            for ix, ox in enumerate(offs):
                sh = sector_shares(oy, ox, S, signed, n).to(t.device)  # (n, S, S)
                parts[:, :, iy, ix] = t64[None, :, iy, ix] * sh[:, None]
        total = parts.sum(dim=(-1, -2), keepdim=True)
        parts = torch.where(total > 0, parts / torch.where(total > 0, total, 1.0), t64[None])
        return parts.flatten(0, 1).to(t.dtype).contiguous()

    # (a frame uses the few tables its depths fall between: the others are never split)
    K = len(bank.tables)
    C = int(bank.tables[0].shape[0]) if K else 1
    whole = LazyTables(K, stacked)
    split = [LazyTables(K, lambda k, s=s: whole[k][s * C : (s + 1) * C]) for s in range(n)]
    params = dict(bank.params)
    params.pop("floor", None)  # a sector's share of a floored table is floored again, at its own peak
    out = []
    for s in range(n):
        p = dict(params, aperture_sector=[s, n])
        p["cache_key"] = f"{params.get('cache_key', id(bank))}-sector{s}of{n}"
        out.append(
            PsfBank(bank.depths_mm, bank.coc_radius_px, bank.offsets, split[s], bank.model, bank.film, p)
        )
    p = dict(params, aperture_sectors_stacked=n)
    p["cache_key"] = f"{params.get('cache_key', id(bank))}-sectors{n}"
    both = PsfBank(bank.depths_mm, bank.coc_radius_px, bank.offsets, whole, bank.model, bank.film, p)
    if len(_CACHE) > 4:
        _CACHE.clear()
    _CACHE[key] = (bank, out, both)
    return out, both
