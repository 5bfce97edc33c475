"""Image files: EXR (all layers + metadata) and PNG previews through OpenImageIO."""

from cinelens.image.atomic import atomic_path, write_text_atomic
from cinelens.image.io import (
    ExrImage,
    read_exr,
    read_texture,
    to_display,
    write_exr,
    write_png,
)
from cinelens.image.srgb import decode_srgb, encode_srgb

__all__ = [
    "ExrImage",
    "atomic_path",
    "decode_srgb",
    "encode_srgb",
    "read_exr",
    "read_texture",
    "to_display",
    "write_exr",
    "write_png",
    "write_text_atomic",
]
