"""The paper film's breathing as the frame focused on larger pixels, then magnified about the optical axis.

With the film at the focused image distance ``V_U`` (``film="paper"``) the image is ``m = V_U / F`` times
larger about the optical axis than on a film at ``F`` (eq. (1)). The reference
(:func:`~.raster.raster_positions`) magnifies every sample's position and footprint by ``m`` onto the output
raster: the samples leave the pixel lattice, each footprint ``m`` px wide is cut into up to nine cell pieces
on four table phases, and a frame costs about three times the fixed film's.

The same optics on a raster of as many pixels, each ``m`` times larger (a gate ``m`` times the size,
:func:`working_filmback`: the samples keep their lattice, a CoC is ``r / m`` of these pixels, the diffraction
pattern the same in mm), gives the frame the film records at ``1 / m`` of its resolution; it is then magnified
by ``m`` about the optical axis (:func:`magnify_about_axis`) as a conservative remap: each working pixel's
mean is spread over the pixel by a linear profile whose slope is the smaller of the differences to its two
neighbours, 0 where they differ in sign (the minmod-limited reconstruction of van Leer's MUSCL scheme, J.
Comput. Phys. 32, 1979), and an output pixel takes that profile's mean over its square, ``1 / m`` of a working
pixel on a side. Where the coverage changes (a matte's edge) the profile is flat, so that the straight colour
stays a weighted mean of the input colours. The remap keeps every pixel's light (each working pixel's integral
is spread over exactly the output area it magnifies to), stays within the range of neighbouring pixels (never
negative, nothing overshoots a step), keeps a step between flat regions as sharp as the reference's ``m``-px
boxes and follows a smooth blur more closely than boxes do.

What it cannot give back is detail finer than a working pixel: samples that stand for less than a pixel of the
film (a supersampled or adaptively refined input) are averaged over the working pixel first. So
``breathing_by="auto"`` (:func:`prefers_image`) takes this path only in the layered mode (eq. (20) over all
samples divides by a denominator that varies at depth steps, and its ratio magnified is not the ratio of the
magnified sums: 0.1-0.6 dB below the reference at four of five flat settings) and only where at most
:data:`FINE_AREA_SHARE` of the film area is in such samples (a renderer's flat image, one sample per pixel),
and the reference otherwise. docs/focus.md ("The paper film's breathing") has the figures against ray-traced
truth. The reference also makes the layers of a deep output, a frame whose optical axis is off the raster (the
output would need working pixels beyond it) and a frame focused with tables given to the processor.
"""

from __future__ import annotations

import torch

from cinelens.camera import Filmback

#: ``breathing_by="auto"`` focuses on the working raster and magnifies only when samples smaller than a
#: working pixel hold at most this share of the film area (layer 0): a flat image holds none but its
#: split edge pixels (under 0.1 % on the paper's scene), a traced frame ~6 %, a 4 x 4 supersampled input all.
FINE_AREA_SHARE: float = 0.01
#: A pixel's profile has a slope only where the coverage of it and its two neighbours differs by at most this.
COVERAGE_TOLERANCE: float = 1e-6


def working_filmback(filmback: Filmback, magnification: float) -> Filmback:
    """The raster the frame is focused on before it is magnified: the same pixels on a gate (and offset)
    ``magnification`` times the size, so the optical axis falls on the same raster position."""
    m = float(magnification)
    fb = filmback
    return Filmback(
        fb.width_mm * m,
        fb.height_mm * m,
        int(fb.width_px),
        int(fb.height_px),
        fb.offset_x_mm * m,
        fb.offset_y_mm * m,
    )


def axis_on_raster(filmback: Filmback) -> bool:
    """Whether the optical axis lies on the raster (then every output pixel's square in the working raster
    lies on it too, for any magnification >= 1)."""
    cx, cy = filmback.film_to_raster(0.0, 0.0)
    return 0.0 <= cx <= filmback.width_px and 0.0 <= cy <= filmback.height_px


def prefers_image(samples, filmback: Filmback) -> bool:
    """``breathing_by="auto"``'s choice: whether samples smaller than a pixel of ``filmback``'s raster hold
    at most :data:`FINE_AREA_SHARE` of the first layer's film area (their weights: px² of their raster)."""
    first = samples.layer == 0
    if not bool(first.any()):
        return True
    to_raster = (filmback.width_px / samples.width_px) * (filmback.height_px / samples.height_px)
    area = samples.weight[first].double() * to_raster
    fine = area < 1.0 - 1e-6
    total = float(area.sum())
    return total <= 0 or float(area[fine].sum()) <= FINE_AREA_SHARE * total


def axis_pieces(n: int, centre_px: float, magnification: float, device=None):
    """The parts of the working pixels each output pixel of one axis takes, magnified by ``m`` about
    ``centre_px``.

    Output pixel ``j`` spans ``[j, j + 1]``; on the working raster that is ``[a_j, a_j + 1 / m]`` with
    ``a_j = (j - c) / m + c``, which meets at most two working pixels, ``k0 = floor(a_j)`` and ``k0 + 1``.

    Returns
    -------
    k0, k1 : (n,) LongTensor
        The working pixels (``k1 = k0 + 1``, clamped to the raster; its share 0 where the square lies in
        ``k0``).
    w0, w1 : (n,) float64 tensors
        Their shares of the output pixel (the part of its square in each, times ``m``): >= 0, sum 1.
    c0, c1 : (n,) float64 tensors
        Where each part's midpoint lies from its working pixel's centre, working px (in ``[-1/2, 1/2]``).
    """
    m = float(magnification)
    c = float(centre_px)
    j = torch.arange(n, dtype=torch.float64, device=device)
    a = (j - c) / m + c
    b = (j + 1.0 - c) / m + c
    k0 = torch.floor(a).clamp(0, n - 1)
    k1 = (k0 + 1.0).clamp(max=n - 1)
    within = b <= k0 + 1.0  # the square lies in k0 alone
    e = torch.where(within, b, k0 + 1.0)  # where the square leaves k0
    w0 = torch.where(within, torch.ones_like(a), ((e - a) * m).clamp(0.0, 1.0))
    w1 = 1.0 - w0
    c0 = (a + e) / 2 - (k0 + 0.5)
    c1 = torch.where(within, torch.zeros_like(w1), (e + b) / 2 - (k1 + 0.5))
    return k0.long(), k1.long(), w0, w1, c0, c1


def limited_slopes(g: torch.Tensor, dim: int, flat: torch.Tensor) -> torch.Tensor:
    """Per pixel of one channel ``g`` along ``dim``, the minmod of the differences to its two neighbours
    (0 at the ends, where they differ in sign, and where ``flat`` is False): the slope, per working px, of
    its linear profile."""
    d = torch.diff(g, dim=dim)
    zero = torch.zeros_like(g.narrow(dim, 0, 1))
    left = torch.cat([zero, d], dim)
    right = torch.cat([d, zero], dim)
    del d
    use = (left * right > 0) & flat
    slope = torch.minimum(left.abs(), right.abs()).copysign_(left)
    return slope.masked_fill_(~use, 0.0)


def coverage_flat(coverage: torch.Tensor, dim: int) -> torch.Tensor:
    """Where the coverage of a pixel and of its two neighbours along ``dim`` differ by at most
    :data:`COVERAGE_TOLERANCE`: the pixels whose profile may have a slope. With the coverage constant
    wherever a slope is used, a channel's profile over a pixel is the coverage times a colour within the
    range of its neighbours', so the output's straight colour stays a weighted mean of the input's."""
    dc = torch.diff(coverage, dim=dim).abs_() <= COVERAGE_TOLERANCE
    edge = torch.ones_like(dc.narrow(dim, 0, 1))
    return torch.cat([edge, dc], dim) & torch.cat([dc, edge], dim)


def magnify_about_axis(rgba: torch.Tensor, magnification: float, filmback: Filmback) -> torch.Tensor:
    """``rgba`` (C, H, W) on the working raster, its last channel the coverage (alpha), magnified by
    ``magnification`` (>= 1) about the optical axis onto the output raster of ``filmback``, one axis and
    one channel at a time (the module docstring; in ``rgba``'s dtype); the same shape and dtype."""
    H, W = int(filmback.height_px), int(filmback.width_px)
    cx, cy = filmback.film_to_raster(0.0, 0.0)
    out = rgba
    for dim, n, c in ((-1, W, cx), (-2, H, cy)):
        flat = coverage_flat(out[-1], dim)
        k0, k1, w0, w1, c0, c1 = axis_pieces(n, c, magnification, rgba.device)
        shape = (n, 1) if dim == -2 else (n,)
        w0, w1, c0, c1 = (t.to(rgba.dtype).reshape(shape) for t in (w0, w1, c0, c1))
        nxt = torch.empty_like(out)
        for ch in range(out.shape[0]):
            g = out[ch]
            slope = limited_slopes(g, dim, flat)
            part = g.index_select(dim, k0).addcmul_(slope.index_select(dim, k0), c0).mul_(w0)
            part += g.index_select(dim, k1).addcmul_(slope.index_select(dim, k1), c1).mul_(w1)
            nxt[ch] = part
            del slope, part
        out = nxt
    return out
