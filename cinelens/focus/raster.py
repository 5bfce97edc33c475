"""Samples onto the focus processor's raster: resolution, sub-pixel evaluation and film breathing.

The samples' film positions (px of their own raster) are scaled to the camera's filmback, magnified by
``m = V_U / F`` about the optical axis when the film sits at the focused image distance (``film="paper"``:
the frame breathes with focus) and multiplied by ``subpixel`` for the paper's evaluation of eq. (20) on
``s x s`` squares per pixel. Motion vectors follow the same scales.
"""

from __future__ import annotations

import torch

from cinelens.camera import Filmback


def raster_positions(samples, filmback: Filmback, *, subpixel: int, magnification: float, with_motion: bool):
    """Sample positions and motion on the ``subpixel``-times raster of ``filmback``.

    Parameters
    ----------
    samples : SampleBuffer
    filmback : Filmback
        The output raster (``width_px`` x ``height_px``).
    subpixel : int
        ``s``: positions are on the ``s``-times finer raster.
    magnification : float
        Film magnification ``V_U / F`` about the optical axis (1: none).
    with_motion : bool
        Whether the motion vectors are used (an exposure interval): off, they are returned as they are.

    Returns
    -------
    x, y : (N,) tensors, px of the ``s``-times raster (the samples' own float32 positions when nothing
        scales them; float64 otherwise).
    motion : (N, 2) tensor, px of the ``s``-times raster.
    area : float
        The film area factor each sample now stands for (``m^2``; 1 without magnification).
    """
    H, W = int(filmback.height_px), int(filmback.width_px)
    s = int(subpixel)
    m = magnification
    sx, sy = W / samples.width_px, H / samples.height_px
    breathe = m != 1.0
    if sx == 1 and sy == 1 and s == 1 and not breathe:
        x, y = samples.film_xy[:, 0], samples.film_xy[:, 1]  # as they are (the lattice snaps in float64)
    else:
        x = samples.film_xy[:, 0].double().mul_(sx)
        y = samples.film_xy[:, 1].double().mul_(sy)
    if with_motion:
        mv = samples.motion.double() * torch.tensor([sx, sy], dtype=torch.float64, device=samples.device)
    else:  # no exposure interval: the paths are not used
        mv = samples.motion
    if breathe:
        # Film at V_U instead of F: the image is V_U / F larger about the optical axis.
        cx, cy = filmback.film_to_raster(0.0, 0.0)
        x, y, mv = x.sub_(cx).mul_(m).add_(cx), y.sub_(cy).mul_(m).add_(cy), mv * m
        area = m * m  # each sample now stands for m^2 times the film area
    else:
        area = 1.0
    if s > 1:
        x, y, mv = x.mul_(s), y.mul_(s), mv * s
    return x, y, mv, area


def subpixel_filmback(filmback: Filmback, subpixel: int) -> Filmback:
    """The same gate with ``subpixel`` times the raster in each direction."""
    s = int(subpixel)
    fb = filmback
    W, H = int(fb.width_px), int(fb.height_px)
    return Filmback(fb.width_mm, fb.height_mm, W * s, H * s, fb.offset_x_mm, fb.offset_y_mm)
