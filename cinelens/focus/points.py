"""The points the focus stage splats: samples on the working raster, or the points of their motion paths.

:class:`Points` is the one container inside the focus stage below the :class:`~cinelens.samples.SampleBuffer`
it is made from (:mod:`.processor`): a table of the points' fields, N first, built by keyword, or a *view*
of some of its rows moved onto another grid (:meth:`Points.view`): a layer of a frame's points is a view,
gathered a chunk at a time where it is used, never copied whole.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

#: The per-point fields, in the order :meth:`Points.select` and :meth:`Points.cat` go through them.
FIELDS = ("x", "y", "rgb", "depth", "weight", "alpha", "footprint", "surface_id", "hidden")


@dataclass(frozen=True, kw_only=True)
class Points:
    """Points for the splat and the composite, N first.

    Attributes
    ----------
    x, y : (N,) raster position, px.
    rgb : (N, 3) scene-linear intensity, premultiplied by ``alpha``.
    depth : (N,) mm.
    weight : (N,) film area each point stands for, px^2.
    alpha : (N,) opacity in [0, 1], or None (opaque).
    footprint : (N, 4) the film area's quadrant squares, px (:func:`~.footprints.footprint_cells`), or None
        (a centred box of area ``weight``).
    surface_id : (N,) int, or None (the composite needs it: which points are one surface).
    hidden : (N,) bool, or None (none): a sample behind the first hit of its ray or pixel
        (``SampleBuffer.layer > 0``).
    rows : (n,) int tensor, or None
        A view: only these rows of the arrays, gathered when used (:meth:`take`, :meth:`span`).
    shift : (dx, dy), px
        Added to every position of the view (another grid's origin).
    """

    x: torch.Tensor
    y: torch.Tensor
    rgb: torch.Tensor
    depth: torch.Tensor
    weight: torch.Tensor
    alpha: torch.Tensor | None = None
    footprint: torch.Tensor | None = None
    surface_id: torch.Tensor | None = None
    hidden: torch.Tensor | None = None
    rows: torch.Tensor | None = None
    shift: tuple[float, float] = (0.0, 0.0)

    def __len__(self) -> int:
        return int(self.depth.shape[0] if self.rows is None else self.rows.shape[0])

    @property
    def device(self) -> torch.device:
        return self.depth.device

    def view(self, rows: torch.Tensor | None = None, shift=(0.0, 0.0)) -> Points:
        """These points' rows ``rows`` (indices into this view; None: all), moved by ``shift`` (dx, dy) px
        more: a view of the same arrays, no copy."""
        if rows is not None and self.rows is not None:
            rows = self.rows.index_select(0, rows)
        elif rows is None:
            rows = self.rows
        dx, dy = self.shift[0] + float(shift[0]), self.shift[1] + float(shift[1])
        return Points(**{f: getattr(self, f) for f in FIELDS}, rows=rows, shift=(dx, dy))

    # -- gathering a view's rows ----------------------------------------------------------------------------

    def take(self, t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Rows ``idx`` (of this view's points) of one of its arrays."""
        return t.index_select(0, idx if self.rows is None else self.rows.index_select(0, idx))

    def span(self, t: torch.Tensor, a: int, b: int) -> torch.Tensor:
        """This view's points ``a .. b - 1`` of one of its arrays."""
        return t[a:b] if self.rows is None else t.index_select(0, self.rows[a:b])

    def positions(self, get, *args):
        """``(x, y, footprint)`` of some of the points, moved by the view's shift, ``get`` being
        :meth:`take` or :meth:`span` (and ``args`` its arguments); a missing footprint is the centred box
        of the point's weight."""
        dx, dy = self.shift
        x, y = get(self.x, *args), get(self.y, *args)
        if dx:
            x = x + dx
        if dy:
            y = y + dy
        return x, y, self.footprints(get, *args)

    def footprints(self, get, *args):
        """The footprints (n, 4) px of some of the points (as :meth:`positions`, without gathering their
        positions)."""
        if self.footprint is None:
            return (
                get(self.weight, *args).to(torch.float32).clamp_min(0).sqrt().mul_(0.5)[:, None].expand(-1, 4)
            )
        return get(self.footprint, *args)

    # -- materialised tables --------------------------------------------------------------------------------

    def select(self, which: torch.Tensor) -> Points:
        """A table (no view) of the points ``which`` (a (N,) bool mask or indices into this view), moved by
        the view's shift."""
        return self._gathered(which if self.rows is None else self.rows[which])

    def chunk(self, a: int, b: int) -> Points:
        """A table (no view) of this view's points ``a .. b - 1``, moved by its shift."""
        return self._gathered(slice(a, b) if self.rows is None else self.rows[a:b])

    def cat(self, other: Points) -> Points:
        """The points of two tables (no views) in one, in the first one's dtypes."""
        if self.rows is not None or other.rows is not None:
            raise ValueError("Points.cat joins tables, not views")
        out = {}
        for f in FIELDS:
            a, b = getattr(self, f), getattr(other, f)
            if (a is None) != (b is None):
                raise ValueError(f"Points.cat: {f!r} is set in one table only")
            out[f] = None if a is None else torch.cat([a, b.to(a.dtype)])
        return Points(**out)

    def _gathered(self, rows) -> Points:
        """A table of rows ``rows`` (indices, a mask or a slice) of the arrays, moved by the view's shift."""
        if isinstance(rows, torch.Tensor):  # a mask's rows found once, not once per field
            idx = torch.nonzero(rows).squeeze(1) if rows.dtype == torch.bool else rows.long()
            out = {
                f: None if getattr(self, f) is None else getattr(self, f).index_select(0, idx) for f in FIELDS
            }
        else:
            out = {f: None if getattr(self, f) is None else getattr(self, f)[rows] for f in FIELDS}
        return Points(**self._moved(out))

    def _moved(self, out: dict) -> dict:
        dx, dy = self.shift
        if dx:
            out["x"] = out["x"] + dx
        if dy:
            out["y"] = out["y"] + dy
        return out
