"""The three coordinate frames of the layered composite, named: the frame, the working grid, a layer's window.

* The **frame**: the output raster, ``height x width`` px; a point's position ``(x, y)`` is in frame px.
* The **working grid**: the frame and ``pad`` px around it (as far as any light that reaches the frame
  comes from); grid pixel ``(i, j)`` is frame pixel ``(i - pad, j - pad)``.
* A layer's **window**: the rows ``y0 .. y1 - 1`` and columns ``x0 .. x1 - 1`` of the working grid that
  hold the layer's samples, continuation and complement, and the **reach** of the window's light: the
  frame rows ``oy0 .. oy1 - 1`` and columns ``ox0 .. ox1 - 1`` it can add to. Outside them the layer adds
  nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from cinelens.focus.points import Points


@dataclass(frozen=True)
class WorkingGrid:
    """The frame (``height x width`` px) and ``pad`` px around it."""

    height: int
    width: int
    pad: int

    @property
    def rows(self) -> int:
        return self.height + 2 * self.pad

    @property
    def cols(self) -> int:
        return self.width + 2 * self.pad

    def frame_part(self, t: torch.Tensor) -> torch.Tensor:
        """The frame's part of a (..., rows, cols) grid image (a view)."""
        p = self.pad
        return t[..., p : p + self.height, p : p + self.width]


@dataclass(frozen=True)
class Window:
    """A layer's window on the working grid and the part of the frame its light reaches (half-open)."""

    grid: WorkingGrid
    y0: int
    y1: int
    x0: int
    x1: int
    oy0: int
    oy1: int
    ox0: int
    ox1: int

    @staticmethod
    def around(points: Points, grid: WorkingGrid, margin: int, light_px: int) -> Window | None:
        """The window of the grid holding every pixel the ``points``' footprints touch grown by ``margin``
        px (positions in frame px; a view's rows, not moved), reaching ``light_px`` px of the frame beyond
        it; None where it is empty or reaches no part of the frame."""
        n = len(points)
        ext = float(points.span(points.footprint, 0, n).max()) if n else 0.0
        y_lo, y_hi = torch.aminmax(points.span(points.y, 0, n))
        x_lo, x_hi = torch.aminmax(points.span(points.x, 0, n))
        g = int(math.ceil(ext)) + 1 + int(margin)
        pad = grid.pad
        y0 = max(int(math.floor(float(y_lo))) + pad - g, 0)
        y1 = min(int(math.floor(float(y_hi))) + pad + g + 1, grid.rows)
        x0 = max(int(math.floor(float(x_lo))) + pad - g, 0)
        x1 = min(int(math.floor(float(x_hi))) + pad + g + 1, grid.cols)
        oy0, oy1 = max(y0 - pad - light_px - 1, 0), min(y1 - pad + light_px + 1, grid.height)
        ox0, ox1 = max(x0 - pad - light_px - 1, 0), min(x1 - pad + light_px + 1, grid.width)
        if y0 >= y1 or x0 >= x1 or oy0 >= oy1 or ox0 >= ox1:
            return None
        return Window(grid, y0, y1, x0, x1, oy0, oy1, ox0, ox1)

    @property
    def shape(self) -> tuple[int, int]:
        """The window's rows and columns."""
        return self.y1 - self.y0, self.x1 - self.x0

    @property
    def reach_shape(self) -> tuple[int, int]:
        """The rows and columns of the part of the frame the window's light reaches."""
        return self.oy1 - self.oy0, self.ox1 - self.ox0

    @property
    def origin(self) -> tuple[int, int]:
        """The window's first pixel ``(y, x)`` in frame px."""
        return self.y0 - self.grid.pad, self.x0 - self.grid.pad

    def on_grid(self, t: torch.Tensor) -> torch.Tensor:
        """The window's part of a (..., rows, cols) working-grid image (a view)."""
        return t[..., self.y0 : self.y1, self.x0 : self.x1]

    def on_frame(self, t: torch.Tensor) -> torch.Tensor:
        """The part of a (..., height, width) frame image the window's light reaches (a view)."""
        return t[..., self.oy0 : self.oy1, self.ox0 : self.ox1]

    def frame_to_window(self) -> tuple[float, float]:
        """The shift ``(dx, dy)`` px that moves frame positions onto the window."""
        fy, fx = self.origin
        return float(-fx), float(-fy)

    def frame_to_reach(self) -> tuple[float, float]:
        """The shift ``(dx, dy)`` px that moves frame positions onto the part of the frame reached."""
        return float(-self.ox0), float(-self.oy0)

    def window_to_reach(self) -> tuple[float, float]:
        """The shift ``(dx, dy)`` px that moves window positions onto the part of the frame reached."""
        fy, fx = self.origin
        return float(fx - self.ox0), float(fy - self.oy0)
