"""The ``cinelens:`` camera settings: one table of names, types, units, defaults and ranges, and
:class:`ShotSettings`, the typed value a frame carries (one field per row of the table).

cinelens reads standard ``UsdGeom.Camera`` attributes first; :data:`SETTINGS` lists only what USD
has no standard attribute for. ``docs/shots.md`` documents the same table (a test keeps the two in
step). No ``pxr`` here: ``filters/``, ``render.py``, the CLI and the docs read this table too;
:mod:`cinelens.shot.attributes` reads the values from USD.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM, WAVELENGTH_RANGE_NM
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS

#: Prefix a mapping's keys may carry (``"cinelens:fade_amount"``), see :meth:`ShotSettings.from_mapping`.
PREFIX = "cinelens:"


@dataclass(frozen=True)
class Setting:
    """One ``cinelens:`` camera attribute.

    Attributes
    ----------
    usd_name : str
        Attribute name on the camera prim, e.g. ``cinelens:fade:amount``.
    key : str
        Field of :class:`ShotSettings` (``Frame.settings``) and key of :meth:`ShotSettings.as_dict`.
    sdf_type : str
        USD value type as written in ``.usda`` (``float``, ``int``, ``token``, ``color3f``, ``bool``).
    default : object
        Value when the attribute is not authored.
    unit : str
        Unit of the value ("" when unitless).
    doc : str
        What it does.
    example : str
        A line of ``.usda``.
    lo, hi : float or None
        Inclusive numeric range (None: unbounded).
    choices : tuple of str
        Allowed tokens (tokens and ints with a fixed set).
    """

    usd_name: str
    key: str
    sdf_type: str
    default: Any
    unit: str
    doc: str
    example: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()

    def check(self, value: Any) -> str | None:
        """Return why ``value`` is invalid for this setting, or None if it is valid."""
        if self.sdf_type == "token":
            if value not in self.choices:
                return f"invalid value {value!r}: expected one of {', '.join(self.choices)}"
            return None
        if self.sdf_type == "bool":
            return None
        vals = list(value) if self.sdf_type == "color3f" else [value]
        for v in vals:
            if not math.isfinite(float(v)):
                return f"invalid value {value!r}: expected a finite number"
            if self.lo is not None and v < self.lo or self.hi is not None and v > self.hi:
                return f"invalid value {value!r}: expected {_range_text(self)}"
        if self.choices and value not in self.choices:
            return f"invalid value {value!r}: expected one of {', '.join(map(str, self.choices))}"
        return None


def _range_text(s: Setting) -> str:
    if s.lo is not None and s.hi is not None:
        return f"{s.lo:g}..{s.hi:g}"
    if s.lo is not None:
        return f">= {s.lo:g}"
    return f"<= {s.hi:g}"


#: Every ``cinelens:`` camera attribute, in documentation order.
SETTINGS: tuple[Setting, ...] = (
    Setting(
        "cinelens:fade:amount",
        "fade_amount",
        "float",
        0.0,
        "",
        "How far the frame is faded towards `cinelens:fade:color`: 0 shows the image, 1 shows only "
        "the colour. Applied in scene-linear light: out = (1 - a) * image + a * colour. Animate it "
        "1 -> 0 for a fade in, 0 -> 1 for a fade out.",
        "float cinelens:fade:amount.timeSamples = { 1: 1, 12: 0 }",
        0.0,
        1.0,
    ),
    Setting(
        "cinelens:fade:color",
        "fade_color",
        "color3f",
        (0.0, 0.0, 0.0),
        "scene-linear RGB",
        "The colour faded to or from: (0, 0, 0) fades to black, (1, 1, 1) to white.",
        "color3f cinelens:fade:color = (1, 1, 1)",
        0.0,
        None,
    ),
    Setting(
        "cinelens:aperture:blades",
        "aperture_blades",
        "int",
        0,
        "",
        "Number of straight iris blades; 0 is a circular iris (the paper's). Also fills "
        "`Lens.aperture.blades`.",
        "int cinelens:aperture:blades = 6",
        0,
        64,
    ),
    Setting(
        "cinelens:aperture:rotation",
        "aperture_rotation_deg",
        "float",
        0.0,
        "degrees",
        "Rotation of the iris polygon, counter-clockwise from +x on the film. Also fills "
        "`Lens.aperture.rotation_deg`.",
        "float cinelens:aperture:rotation = 15",
        -360.0,
        360.0,
    ),
    Setting(
        "cinelens:aperture:curvature",
        "aperture_curvature",
        "float",
        0.0,
        "",
        "Blade curvature: 0 straight blades, 1 a circle. Also fills `Lens.aperture.curvature`.",
        "float cinelens:aperture:curvature = 0.3",
        0.0,
        1.0,
    ),
    Setting(
        "cinelens:psf:model",
        "psf_model",
        "token",
        "lommel",
        "",
        "Point-spread function inside each circle of confusion: `lommel` (the paper's diffraction "
        "model, eqs. 13-19), `disk` (uniform geometric CoC), `gaussian`, `polygon` (the iris "
        "polygon of `cinelens:aperture:*`).",
        'token cinelens:psf:model = "disk"',
        choices=("lommel", "disk", "gaussian", "polygon"),
    ),
    Setting(
        "cinelens:psf:wavelength",
        "wavelength_nm",
        "float",
        DEFAULT_WAVELENGTH_NM,
        "nm",
        "Wavelength used for the monochromatic diffraction PSF (eq. 15).",
        "float cinelens:psf:wavelength = 550",
        *WAVELENGTH_RANGE_NM,
    ),
    Setting(
        "cinelens:film",
        "film",
        "token",
        DEFAULT_FILM,
        "",
        "Film convention: `fixed-fov` (film at the focal length, as USD cameras and ray tracers; "
        "the frame does not breathe) or `paper` (eq. 8 literally: film at the focused image distance).",
        'token cinelens:film = "paper"',
        choices=FILMS,
    ),
    Setting(
        "cinelens:compositing",
        "compositing",
        "token",
        "default",
        "",
        "How the focus processor combines samples: `paper` (eq. 20's normalised sum), `layered` "
        "(depth layers front to back), or `default` (the renderer's default).",
        'token cinelens:compositing = "layered"',
        choices=("default", "paper", "layered"),
    ),
    Setting(
        "cinelens:layers",
        "layers",
        "int",
        0,
        "",
        "Surfaces the tracer keeps per primary ray: 1 first hits only, N also up to N - 1 hidden "
        "surfaces behind them where the lens can uncover them; 0 the renderer's default. "
        "`shot render --layers` overrides it.",
        "int cinelens:layers = 1",
        0,
        16,
    ),
    Setting(
        "cinelens:filter:star:points",
        "star_points",
        "int",
        0,
        "",
        "Cross-screen star filter: number of points (0 = no star filter; 4, 6 or 8).",
        "int cinelens:filter:star:points = 6",
        choices=(0, 4, 6, 8),
    ),
    Setting(
        "cinelens:filter:star:strength",
        "star_strength",
        "float",
        0.0,
        "",
        "Fraction of the light the star filter diffracts into its spikes.",
        "float cinelens:filter:star:strength = 0.2",
        0.0,
        1.0,
    ),
    Setting(
        "cinelens:filter:star:rotation",
        "star_rotation_deg",
        "float",
        0.0,
        "degrees",
        "Rotation of the star filter's grating, counter-clockwise from +x.",
        "float cinelens:filter:star:rotation = 15",
        -360.0,
        360.0,
    ),
    Setting(
        "cinelens:filter:star:length",
        "star_length_px",
        "float",
        0.0,
        "px",
        "Length of the star filter's spikes; 0 lets the filter choose (a fraction of the image width).",
        "float cinelens:filter:star:length = 80",
        0.0,
        float(2**16),
    ),
    Setting(
        "cinelens:filter:star:falloff",
        "star_falloff_px",
        "float",
        0.0,
        "px",
        "Artistic fade of the star filter's spikes, exp(-r / falloff); 0 keeps the physical envelope.",
        "float cinelens:filter:star:falloff = 40",
        0.0,
        float(2**16),
    ),
    Setting(
        "cinelens:filter:star:spacing",
        "star_spacing_px",
        "float",
        0.0,
        "px",
        "Spacing of the diffraction orders along a spike; 0 lets the filter choose (length / 25).",
        "float cinelens:filter:star:spacing = 3",
        0.0,
        float(2**16),
    ),
    Setting(
        "cinelens:filter:star:threshold",
        "star_threshold",
        "float",
        0.0,
        "scene-linear luminance",
        "Artistic threshold: light below this luminance is left out of the star filter (0 = all light, "
        "the physical filter).",
        "float cinelens:filter:star:threshold = 2",
        0.0,
        None,
    ),
    Setting(
        "cinelens:filter:diffraction:strength",
        "diffraction_strength",
        "float",
        0.0,
        "",
        "Fraction of the light spread by the aperture's diffraction filter (0 = off).",
        "float cinelens:filter:diffraction:strength = 0.05",
        0.0,
        1.0,
    ),
    Setting(
        "cinelens:distortion:k1",
        "distortion_k1",
        "float",
        0.0,
        "",
        "Brown-Conrady radial coefficient k1 (normalised film radius; 0 = none).",
        "float cinelens:distortion:k1 = -0.05",
        -10.0,
        10.0,
    ),
    Setting(
        "cinelens:distortion:k2",
        "distortion_k2",
        "float",
        0.0,
        "",
        "Brown-Conrady radial coefficient k2.",
        "float cinelens:distortion:k2 = 0.01",
        -10.0,
        10.0,
    ),
    Setting(
        "cinelens:distortion:k3",
        "distortion_k3",
        "float",
        0.0,
        "",
        "Brown-Conrady radial coefficient k3.",
        "float cinelens:distortion:k3 = 0",
        -10.0,
        10.0,
    ),
    Setting(
        "cinelens:distortion:p1",
        "distortion_p1",
        "float",
        0.0,
        "",
        "Brown-Conrady tangential coefficient p1.",
        "float cinelens:distortion:p1 = 0.001",
        -1.0,
        1.0,
    ),
    Setting(
        "cinelens:distortion:p2",
        "distortion_p2",
        "float",
        0.0,
        "",
        "Brown-Conrady tangential coefficient p2.",
        "float cinelens:distortion:p2 = 0",
        -1.0,
        1.0,
    ),
    Setting(
        "cinelens:vignetting",
        "vignetting",
        "bool",
        False,
        "",
        "Natural (cos^4) vignetting on or off.",
        "bool cinelens:vignetting = 1",
    ),
)

SETTINGS_BY_KEY: dict[str, Setting] = {s.key: s for s in SETTINGS}

#: The Python type of each USD value type in :data:`SETTINGS`.
_PY_TYPES: dict[str, Any] = {
    "float": float,
    "int": int,
    "bool": bool,
    "token": str,
    "color3f": tuple[float, float, float],
}


class _SettingsMethods:
    """What :class:`ShotSettings` adds to its fields (which :data:`SETTINGS` defines)."""

    __slots__ = ()

    def __getitem__(self, key: str) -> Any:
        """The value of the setting whose ``key`` is ``key`` (``settings["film"] == settings.film``)."""
        if key not in SETTINGS_BY_KEY:
            raise KeyError(key)
        return getattr(self, key)

    def as_dict(self) -> dict[str, Any]:
        """``{key: value}`` for every setting, in :data:`SETTINGS` order."""
        return {s.key: getattr(self, s.key) for s in SETTINGS}

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None) -> ShotSettings:
        """Settings from a plain mapping keyed by ``key`` (or ``"cinelens:" + key``).

        A key without the prefix wins over the same key with it; a setting the mapping does not
        name keeps its default; other keys are ignored. Values are taken as they are.
        """
        values = values or {}
        given = {}
        for s in SETTINGS:
            if s.key in values:
                given[s.key] = values[s.key]
            elif PREFIX + s.key in values:
                given[s.key] = values[PREFIX + s.key]
        return cls(**given)


ShotSettings = dataclasses.make_dataclass(
    "ShotSettings",
    [(s.key, _PY_TYPES[s.sdf_type], dataclasses.field(default=s.default)) for s in SETTINGS],
    bases=(_SettingsMethods,),
    frozen=True,
)
ShotSettings.__module__ = __name__
ShotSettings.__doc__ = """The camera's ``cinelens:`` settings at one time, one frozen field per setting.

Each field is named by the row's ``key`` and defaults to its ``default`` (``ShotSettings()`` is a
camera with no ``cinelens:`` attributes); ``settings.film``, ``settings.aperture_blades`` ... Read
by key too (``settings["film"]``); :meth:`as_dict` gives the plain dict, :meth:`from_mapping`
builds one from a dict.
"""
