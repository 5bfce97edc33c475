"""The film gate: its size in millimetres, its raster in pixels, and the mm <-> px mapping.

Raster convention: pixel (i, j) covers [j, j+1) x [i, i+1); raster (0, 0) is the
top-left corner of the frame and +y points down. Film coordinates are millimetres on the film
plane, centred on the optical axis (plus the gate offset), +y up, as in USD camera space.
"""

from __future__ import annotations

from dataclasses import dataclass

from cinelens.errors import OptionError


@dataclass(frozen=True)
class FilmFormat:
    """A named film / sensor format.

    Attributes
    ----------
    name : str
        Preset name (:func:`film_format`; the CLI's ``--format``).
    width_mm, height_mm : float
        Gate (image area) size in millimetres.
    coc_mm : float
        The conventional acceptable circle-of-confusion diameter on the film, in mm.
    source : str
        Where the gate size and CoC come from.
    """

    name: str
    width_mm: float
    height_mm: float
    coc_mm: float
    source: str


#: Film-format presets. The CoC values follow two published conventions:
#: the American Society of Cinematographers' *American Cinematographer Manual* (ASC, 10th ed.,
#: depth-of-field tables: 0.001 in = 0.025 mm for 35 mm motion-picture film, 0.0006 in =
#: 0.015 mm for 16 mm), and the still-photography "diagonal / 1500" rule used by Kodak, Canon
#: and Nikon depth-of-field scales (Ray, *Applied Photographic Optics*, 3rd ed., §10.4), which
#: gives 0.029 -> 0.030 mm for 36x24 and 0.019 -> 0.020 mm for APS-C.
FILM_FORMATS: dict[str, FilmFormat] = {
    f.name: f
    for f in (
        FilmFormat(
            "paper-30mm",
            30.0,
            30.0,
            0.028,
            "Potmesil & Chakravarty 1981, section 4 (30x30 mm gate); c = diagonal/1500",
        ),
        FilmFormat("full-frame", 36.0, 24.0, 0.030, "135 still format; c = diagonal/1500 (0.029) rounded"),
        FilmFormat("super35", 24.89, 18.66, 0.025, "Super 35 (4-perf full aperture); ASC Manual: 0.001 in"),
        FilmFormat("aps-c", 23.6, 15.6, 0.020, "APS-C (Nikon DX); c = diagonal/1500 (0.019) rounded"),
        FilmFormat("16mm", 10.26, 7.49, 0.015, "Standard 16 mm camera aperture; ASC Manual: 0.0006 in"),
        FilmFormat("imax-65", 70.41, 52.63, 0.059, "IMAX 15/70 camera aperture; c = diagonal/1500"),
    )
}

#: The format ``cinelens dof`` uses with ``--criterion coc`` when none is given.
DEFAULT_FORMAT = "full-frame"


def film_format(name: str) -> FilmFormat:
    """Look up a film format preset by name; raise :class:`OptionError` listing the presets."""
    key = str(name).strip().lower()
    if key not in FILM_FORMATS:
        raise OptionError("format", name, "one of " + ", ".join(FILM_FORMATS))
    return FILM_FORMATS[key]


@dataclass(frozen=True)
class Filmback:
    """A film gate and the raster laid on it.

    Attributes
    ----------
    width_mm, height_mm : float
        Gate size on the film plane, millimetres.
    width_px, height_px : int
        Raster size in pixels.
    offset_x_mm, offset_y_mm : float
        Gate offset from the optical axis (USD ``horizontalApertureOffset`` /
        ``verticalApertureOffset``), millimetres, +y up.
    """

    width_mm: float
    height_mm: float
    width_px: int
    height_px: int
    offset_x_mm: float = 0.0
    offset_y_mm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width_mm", "height_mm"):
            if not getattr(self, name) > 0:
                raise OptionError(name, getattr(self, name), "a gate size > 0 mm")
        for name in ("width_px", "height_px"):
            if int(getattr(self, name)) < 1:
                raise OptionError(name, getattr(self, name), "a resolution >= 1 px")

    @classmethod
    def from_format(cls, name: str, width_px: int, height_px: int | None = None) -> Filmback:
        """A filmback with a preset gate; ``height_px`` defaults to the gate's aspect ratio."""
        f = film_format(name)
        if height_px is None:
            height_px = max(1, round(width_px * f.height_mm / f.width_mm))
        return cls(f.width_mm, f.height_mm, int(width_px), int(height_px))

    @property
    def pixel_pitch_x_mm(self) -> float:
        """Width of one pixel on the film, mm."""
        return self.width_mm / self.width_px

    @property
    def pixel_pitch_y_mm(self) -> float:
        """Height of one pixel on the film, mm."""
        return self.height_mm / self.height_px

    @property
    def pixel_pitch_mm(self) -> float:
        """Geometric mean pixel pitch, mm (the two agree for square pixels)."""
        return (self.pixel_pitch_x_mm * self.pixel_pitch_y_mm) ** 0.5

    def mm_to_px(self, length_mm):
        """Convert a length on the film (mm) to pixels (float, array or tensor)."""
        return length_mm / self.pixel_pitch_mm

    def raster_to_film(self, x_px, y_px):
        """Raster position (px, origin top-left, +y down) to film position (mm, +y up)."""
        x_mm = (x_px / self.width_px - 0.5) * self.width_mm + self.offset_x_mm
        y_mm = (0.5 - y_px / self.height_px) * self.height_mm + self.offset_y_mm
        return x_mm, y_mm

    def film_to_raster(self, x_mm, y_mm):
        """Film position (mm, +y up) to raster position (px, origin top-left, +y down)."""
        x_px = ((x_mm - self.offset_x_mm) / self.width_mm + 0.5) * self.width_px
        y_px = (0.5 - (y_mm - self.offset_y_mm) / self.height_mm) * self.height_px
        return x_px, y_px
