"""The lens: focal length, f-number, focus distance and aperture shape (immutable values)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cinelens.errors import LensError


@dataclass(frozen=True)
class ApertureShape:
    """The shape of the iris.

    Attributes
    ----------
    blades : int
        Number of straight iris blades; 0 means a circular aperture (the paper's).
    rotation_deg : float
        Rotation of the polygon, degrees counter-clockwise from +x.
    curvature : float
        Blade curvature in [0, 1]: 0 straight blades, 1 a circle.
    """

    blades: int = 0
    rotation_deg: float = 0.0
    curvature: float = 0.0

    def __post_init__(self) -> None:
        if self.blades != 0 and self.blades < 3:
            raise LensError(f"aperture blades: invalid value {self.blades}: expected 0 (circle) or >= 3")
        if not 0.0 <= self.curvature <= 1.0:
            raise LensError(f"aperture curvature: invalid value {self.curvature}: expected 0..1")

    @property
    def is_circular(self) -> bool:
        return self.blades == 0 or self.curvature >= 1.0


@dataclass(frozen=True)
class Lens:
    """A thin lens focused at a distance.

    Attributes
    ----------
    focal_length_mm : float
        Focal length F, mm (> 0).
    f_number : float
        Aperture number n (the f-stop). 0 means a pinhole: no depth of field (as in USD).
    focus_distance_mm : float
        Object-side distance U of the plane in focus, mm. Must exceed F unless a pinhole.
    aperture : ApertureShape
        Iris shape (circular by default).
    """

    focal_length_mm: float
    f_number: float
    focus_distance_mm: float
    aperture: ApertureShape = field(default_factory=ApertureShape)

    def __post_init__(self) -> None:
        F, n, U = self.focal_length_mm, self.f_number, self.focus_distance_mm
        if not (math.isfinite(F) and F > 0):
            raise LensError(f"focal length: invalid value {F} mm: expected a number > 0")
        if not (math.isfinite(n) and n >= 0):
            raise LensError(f"f-stop: invalid value {n}: expected a number > 0 (or 0 for a pinhole)")
        if n > 0 and not (U > F):
            raise LensError(
                f"focus distance: invalid value {U} mm: expected more than the focal length {F} mm"
            )

    @property
    def is_pinhole(self) -> bool:
        return self.f_number == 0

    @property
    def aperture_diameter_mm(self) -> float:
        """Effective lens (entrance pupil) diameter d = F/n, mm; 0 for a pinhole."""
        return 0.0 if self.is_pinhole else self.focal_length_mm / self.f_number

    @property
    def focused_image_distance_mm(self) -> float:
        """Image distance V_U of the plane in focus, eq. (1): V = F U / (U - F), mm."""
        return self.focal_length_mm * self.focus_distance_mm / (self.focus_distance_mm - self.focal_length_mm)
