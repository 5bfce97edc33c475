"""The splat called on plain arrays, as the tests build their points: one keyword per field."""

from __future__ import annotations

import torch

from cinelens.focus.points import Points
from cinelens.focus.splat import SplatOptions, splat


def points_of(x, y, rgb, depth, weight, alpha=None, footprint=None) -> Points:
    """A table of points from arrays (positions px, rgb (N, 3), depth mm, weight px^2, optional opacity
    and footprint)."""
    x = torch.as_tensor(x)

    def t(v):
        return None if v is None else torch.as_tensor(v, device=x.device)

    return Points(
        x=x, y=t(y), rgb=t(rgb), depth=t(depth), weight=t(weight), alpha=t(alpha), footprint=t(footprint)
    )


def splat_arrays(
    x,
    y,
    rgb,
    depth,
    weight,
    bank,
    height,
    width,
    *,
    alpha=None,
    footprint=None,
    rows=None,
    shift=(0.0, 0.0),
    more=(),
    last="coverage",
    **options,
) -> torch.Tensor:
    """:func:`cinelens.focus.splat.splat` of the points of these arrays (their rows ``rows``, moved by
    ``shift``), with the points ``more``; ``last`` the fifth channel, ``options`` :class:`SplatOptions`'s."""
    pts = points_of(x, y, rgb, depth, weight, alpha, footprint)
    if rows is not None or tuple(shift) != (0.0, 0.0):
        pts = pts.view(None if rows is None else torch.as_tensor(rows), shift)
    return splat(pts, bank, height, width, SplatOptions(fifth=last, **options), more=more)
