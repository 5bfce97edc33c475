"""A camera: lens, filmback, shutter and placement; pinhole rays and projection (P&C 1981, §2.1).

Camera space is USD's: right-handed, +y up, looking down -z. ``world_from_camera`` maps camera
space to world space in the column-vector convention, ``p_world = M @ [p_cam, 1]`` (USD's
``Gf.Matrix4d`` is row-vector; ``shot/`` transposes). All lengths are millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from cinelens.camera.filmback import Filmback
from cinelens.camera.lens import Lens
from cinelens.camera.shutter import Shutter


@dataclass(frozen=True)
class Camera:
    """Immutable camera value.

    Attributes
    ----------
    lens : Lens
    filmback : Filmback
    shutter : Shutter
    world_from_camera : numpy.ndarray, shape (4, 4), float64
        Camera-to-world transform (column vectors), millimetres.
    exposure : float
        Exposure compensation, stops (USD ``exposure``).
    clipping_range_mm : tuple[float, float]
        Near / far clipping distances along the view axis, mm.
    """

    lens: Lens
    filmback: Filmback
    shutter: Shutter = field(default_factory=Shutter)
    world_from_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    exposure: float = 0.0
    clipping_range_mm: tuple[float, float] = (1.0, 1.0e9)

    @property
    def camera_from_world(self) -> np.ndarray:
        return np.linalg.inv(self.world_from_camera)

    @property
    def position_mm(self) -> np.ndarray:
        """Centre of projection in world space, mm, shape (3,)."""
        return np.asarray(self.world_from_camera)[:3, 3].copy()

    def pinhole_rays(self, x_px: torch.Tensor, y_px: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World-space pinhole rays through raster positions.

        Parameters
        ----------
        x_px, y_px : torch.Tensor, shape (N,)
            Raster positions, pixels (may lie outside the frame: overscan).

        Returns
        -------
        origins : torch.Tensor, shape (N, 3)
            The centre of projection (mm), repeated.
        directions : torch.Tensor, shape (N, 3)
            Unit world-space directions.
        """
        x_mm, y_mm = self.filmback.raster_to_film(x_px, y_px)
        d_cam = torch.stack([x_mm, y_mm, torch.full_like(x_mm, -self.lens.focal_length_mm)], dim=-1)
        M = torch.as_tensor(self.world_from_camera, dtype=d_cam.dtype, device=d_cam.device)
        d = d_cam @ M[:3, :3].T
        d = d / torch.linalg.norm(d, dim=-1, keepdim=True)
        o = M[:3, 3].expand_as(d)
        return o, d

    def project(self, points_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Project world points onto the raster with the pinhole model.

        Parameters
        ----------
        points_world : torch.Tensor, shape (N, 3), mm

        Returns
        -------
        x_px, y_px : torch.Tensor, shape (N,)
            Raster positions, pixels.
        depth_mm : torch.Tensor, shape (N,)
            Axial distance in front of the lens (-z in camera space), mm.
        """
        M = torch.as_tensor(self.camera_from_world, dtype=points_world.dtype, device=points_world.device)
        p = points_world @ M[:3, :3].T + M[:3, 3]
        depth = -p[:, 2]
        F = self.lens.focal_length_mm
        x_mm = F * p[:, 0] / depth
        y_mm = F * p[:, 1] / depth
        x_px, y_px = self.filmback.film_to_raster(x_mm, y_mm)
        return x_px, y_px, depth
