"""What a camera is: :class:`Lens`, :class:`Filmback`, :class:`Shutter` and :class:`Camera`."""

from cinelens.camera.camera import Camera
from cinelens.camera.filmback import DEFAULT_FORMAT, FILM_FORMATS, Filmback, FilmFormat, film_format
from cinelens.camera.lens import ApertureShape, Lens
from cinelens.camera.shutter import Shutter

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
