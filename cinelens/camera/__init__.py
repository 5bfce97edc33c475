"""What a camera is: :class:`Lens`, :class:`Filmback`, :class:`Shutter` and :class:`Camera`.

Names are imported on first use (PEP 562), so the film formats (:mod:`cinelens.camera.filmback`) come
without torch, which :class:`Lens` and :class:`Camera` need: ``cinelens dof`` starts without it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cinelens._lazy import lazy_exports

if TYPE_CHECKING:
    from cinelens.camera.camera import Camera
    from cinelens.camera.filmback import DEFAULT_FORMAT, FILM_FORMATS, Filmback, FilmFormat, film_format
    from cinelens.camera.lens import ApertureShape, Lens
    from cinelens.camera.shutter import Shutter

_WHERE = {
    "ApertureShape": "lens",
    "Camera": "camera",
    "DEFAULT_FORMAT": "filmback",
    "FILM_FORMATS": "filmback",
    "FilmFormat": "filmback",
    "Filmback": "filmback",
    "Lens": "lens",
    "Shutter": "shutter",
    "film_format": "filmback",
}

__all__ = [
    "ApertureShape",
    "Camera",
    "DEFAULT_FORMAT",
    "FILM_FORMATS",
    "FilmFormat",
    "Filmback",
    "Lens",
    "Shutter",
    "film_format",
]


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
