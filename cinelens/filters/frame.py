"""The per-shot entry point: the camera's ``cinelens:`` filter settings applied to one rendered frame.

The shot renderer (``cinelens/render.py``) calls :func:`apply_frame_filters` after the focus processor. The
settings it reads are the fields of :class:`cinelens.scene.settings.ShotSettings` (``Frame.settings``), listed
in docs/filters.md; camera values (exposure, lens, filmback) come from the :class:`cinelens.camera.Camera`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch

from cinelens.camera.lens import ApertureShape
from cinelens.errors import OptionError
from cinelens.filters.convolve import check_image
from cinelens.filters.distortion import BrownConrady, distort_image, vignette
from cinelens.filters.grade import exposure, fade
from cinelens.filters.kernels import KERNEL_CACHE, KernelCache
from cinelens.filters.star import diffraction_filter, star_filter
from cinelens.optics.aperture import pattern_scale_px
from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM
from cinelens.scene.settings import PREFIX, ShotSettings

#: The order of the effects: optics in front of the lens, the lens's geometry, the film, the grade.
ORDER = ("exposure", "star", "diffraction", "distortion", "vignetting", "fade")

#: Star spike length when the shot does not set ``star_length_px``: this fraction of the image width.
DEFAULT_STAR_LENGTH_FRACTION = 0.04
#: Orders per spike when the shot does not set ``star_spacing_px`` (spacing = length / this).
DEFAULT_STAR_ORDERS = 25.0
#: Largest side of the diffraction kernel of a shot, pixels (it is 120 pattern scales wide, odd, at least 3).
DEFAULT_DIFFRACTION_SIZE = 63


def _exposure_key(settings: ShotSettings | Mapping | None) -> float:
    """The key ``exposure`` (stops) of a plain mapping, read without a camera (``ShotSettings`` has none)."""
    if not isinstance(settings, Mapping):
        return 0.0
    return settings["exposure"] if "exposure" in settings else settings.get(PREFIX + "exposure", 0.0)


def _aperture(settings: ShotSettings, camera) -> ApertureShape:
    lens = getattr(camera, "lens", None)
    if lens is not None and getattr(lens, "aperture", None) is not None:
        return lens.aperture
    return ApertureShape(
        int(settings.aperture_blades or 0),
        float(settings.aperture_rotation_deg or 0.0),
        float(settings.aperture_curvature or 0.0),
    )


def _scale_px(camera, default: float) -> float:
    """``2 λ n / p`` at 550 nm from the camera, or ``default`` without one (or for a pinhole)."""
    lens, fb = getattr(camera, "lens", None), getattr(camera, "filmback", None)
    if lens is None or fb is None or not getattr(lens, "f_number", 0):
        return default
    return pattern_scale_px(DEFAULT_WAVELENGTH_NM, float(lens.f_number), float(fb.pixel_pitch_mm))


def apply_frame_filters(
    image: torch.Tensor,
    settings: ShotSettings | Mapping | None,
    *,
    camera=None,
    cache: KernelCache | None = KERNEL_CACHE,
) -> torch.Tensor:
    """Apply a frame's exposure, star / diffraction filters, distortion, vignetting and fade.

    Parameters
    ----------
    image : torch.Tensor, (B, C, H, W)
        Scene-linear; C = 3 (RGB, opaque) or 4 (RGBA, colour premultiplied by A). Exposure, the star and
        diffraction filters, vignetting and the fade act on the premultiplied RGB and leave A as it is (glare
        and vignetting add or take light, not coverage; the fade colour is premultiplied by A); distortion
        warps RGB and A together with one map and the same anti-ringing clamp, so the coverage moves with
        the image (A stays in [0, 1]).
    settings : ShotSettings or mapping
        ``Frame.settings``, or a plain mapping of the same keys (with or without the ``cinelens:`` prefix,
        see :meth:`ShotSettings.from_mapping`): ``fade_amount`` (0 the picture
        .. 1 the colour), ``fade_color``, ``aperture_*`` (used without a camera), ``star_points`` (0 off,
        4, 6, 8), ``star_strength``, ``star_rotation_deg``, optional ``star_length_px``,
        ``star_spacing_px``, ``star_threshold``, ``star_falloff_px``; ``diffraction_strength``;
        ``distortion_k1`` .. ``distortion_p2``; ``vignetting``; ``exposure`` (stops, used without a camera).
    camera : cinelens.camera.Camera, optional
        Supplies ``exposure`` (stops), the iris (``lens.aperture``), the f-number and pixel pitch (the
        physical diffraction scale) and the focal length in pixels (the distortion normalisation).
    cache : KernelCache or None
        Where star / diffraction kernels are kept between frames.

    Returns
    -------
    torch.Tensor, (B, C, H, W)
        A new tensor; the input is not modified. Effects run in :data:`ORDER`.
    """
    check_image(image)
    s = settings if isinstance(settings, ShotSettings) else ShotSettings.from_mapping(settings)
    out = image
    _, c, h, w = image.shape
    rgb = slice(0, 3) if c >= 3 else slice(0, c)

    stops = getattr(camera, "exposure", None) if camera is not None else _exposure_key(settings)
    if stops:
        out = _put(out, rgb, exposure(out[:, rgb], float(stops)))

    aperture = _aperture(s, camera)
    points = int(s.star_points or 0)
    star_strength = float(s.star_strength or 0.0)
    if points and star_strength > 0:
        length = float(s.star_length_px or DEFAULT_STAR_LENGTH_FRACTION * w)
        spacing = float(s.star_spacing_px or length / DEFAULT_STAR_ORDERS)
        filtered = star_filter(
            out[:, rgb].contiguous(),
            points,
            strength=star_strength,
            rotation_deg=float(s.star_rotation_deg or 0.0),
            length_px=length,
            spacing_px=spacing,
            threshold=float(s.star_threshold or 0.0),
            falloff_px=float(s.star_falloff_px or 0.0),
            aperture=aperture,
            scale_px=_scale_px(camera, 0.5),
            cache=cache,
        )
        out = _put(out, rgb, filtered)

    diff_strength = float(s.diffraction_strength or 0.0)
    if diff_strength > 0:
        scale = _scale_px(camera, 4.0)
        filtered = diffraction_filter(
            out[:, rgb].contiguous(),
            aperture,
            scale_px=scale,
            size=max(3, min(DEFAULT_DIFFRACTION_SIZE, 2 * math.ceil(60.0 * scale) + 1)),
            strength=diff_strength,
            cache=cache,
        )
        out = _put(out, rgb, filtered)

    model = BrownConrady(
        *(
            float(v or 0.0)
            for v in (s.distortion_k1, s.distortion_k2, s.distortion_k3, s.distortion_p1, s.distortion_p2)
        )
    )
    if not model.is_identity:
        out = distort_image(out, model, focal_px=_focal_px(camera))
        if c == 4:  # coverage: bilinear weights may sum to 1 + 1 ulp
            out[:, 3].clamp_(0.0, 1.0)

    if bool(s.vignetting):
        lens, fb = getattr(camera, "lens", None), getattr(camera, "filmback", None)
        if lens is None or fb is None:
            raise OptionError(
                "vignetting", True, "a camera (focal length and filmback) to compute cos^4 from"
            )
        out = _put(
            out,
            rgb,
            vignette(out[:, rgb], focal_length_mm=lens.focal_length_mm, filmback_width_mm=fb.width_mm),
        )

    shot_fade = float(s.fade_amount or 0.0)
    if shot_fade > 0:
        colour = s.fade_color
        colour = (0.0, 0.0, 0.0) if colour is None else tuple(float(v) for v in colour)
        # The shot's fade_amount is how far towards the colour (0 the picture, 1 the colour);
        # fade() takes the picture's share, 1 - fade_amount (both end points stay exact).
        alpha = out[:, 3:4] if c == 4 else None
        faded = fade(out[:, rgb], 1.0 - shot_fade, colour[: len(range(*rgb.indices(c)))], alpha=alpha)
        out = _put(out, rgb, faded)
    return out if out is not image else image.clone()


def _put(out: torch.Tensor, rgb: slice, filtered: torch.Tensor) -> torch.Tensor:
    if filtered.shape[1] == out.shape[1]:
        return filtered
    res = out.clone()
    res[:, rgb] = filtered
    return res


def _focal_px(camera) -> float | None:
    lens, fb = getattr(camera, "lens", None), getattr(camera, "filmback", None)
    if lens is None or fb is None:
        return None
    f = float(lens.focal_length_mm) / float(fb.pixel_pitch_mm)
    return f if math.isfinite(f) and f > 0 else None
