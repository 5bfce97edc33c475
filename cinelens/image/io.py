"""EXR and PNG through OpenImageIO: multi-channel scene-linear EXRs with metadata, PNG previews.

Alpha: R, G, B of every image cinelens writes with an ``A`` channel are premultiplied by it (the
OpenEXR convention), and the header says so (``cinelens:alpha_premultiplied = 1``, which
:func:`write_exr` adds whenever it writes an ``A`` channel and the metadata does not say otherwise).
An input with an ``A`` channel is taken as premultiplied unless its header says
``cinelens:alpha_premultiplied = 0`` (straight colour, as cinelens wrote it before); an input without
``A`` has alpha 1, where premultiplied and straight colour are the same.

OpenImageIO never raises: every call here checks its result and raises an
:class:`~cinelens.errors.ImageIOError` with OIIO's message and the path (readers raise
:class:`~cinelens.errors.ImageReadError`, an input error).
Arrays are numpy ``(H, W, C)`` float32; torch users convert with ``.cpu().numpy()``.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio

from cinelens.budget import check_extent, check_memory
from cinelens.errors import ImageIOError, ImageReadError
from cinelens.image.atomic import NOT_UTF8, atomic_path, oiio_error, oiio_write
from cinelens.image.exr_header import ExrAttribute, carried_attribute
from cinelens.image.srgb import decode_srgb, encode_srgb
from cinelens.native_stderr import quiet_stderr

#: Metadata keys are stored as ``cinelens:<key>``; dicts and lists as JSON strings.
META_PREFIX = "cinelens:"

#: The metadata key (``cinelens:alpha_premultiplied``) saying whether R, G, B are premultiplied by A.
PREMULTIPLIED = "alpha_premultiplied"
#: Names of the alpha channel, in the order they are looked for (OpenEXR's is ``A``).
ALPHA_NAMES = ("A", "alpha")


def alpha_index(channels: tuple[str, ...] | list[str]) -> int | None:
    """Index of the alpha channel among ``channels`` (:data:`ALPHA_NAMES`), or None without one."""
    for name in ALPHA_NAMES:
        if name in channels:
            return list(channels).index(name)
    return None


@dataclass
class ExrImage:
    """An image read from a file: ``pixels`` (H, W, C) float32, channel names, metadata."""

    pixels: np.ndarray
    channels: tuple[str, ...]
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])

    def channel(self, name: str) -> np.ndarray:
        """One channel by name, (H, W); raise ImageReadError listing the channels present."""
        if name not in self.channels:
            raise ImageReadError(f"channel {name!r} not found; the image has: {', '.join(self.channels)}")
        return self.pixels[..., self.channels.index(name)]

    def layer(self, *names: str) -> np.ndarray:
        """Several channels by name stacked, (H, W, len(names))."""
        return np.stack([self.channel(n) for n in names], axis=-1)

    @property
    def alpha_index(self) -> int | None:
        """Index of the alpha channel (``A``, or ``alpha``), or None when the image has none."""
        return alpha_index(self.channels)

    def alpha(self) -> np.ndarray:
        """The alpha channel, (H, W) float32; ones for an image without one (opaque)."""
        k = self.alpha_index
        if k is None:
            return np.ones(self.pixels.shape[:2], np.float32)
        return self.pixels[..., k]

    @property
    def is_straight(self) -> bool:
        """True when the image has alpha and its header says its colour is not premultiplied by it
        (``cinelens:alpha_premultiplied = 0``, or, without that attribute, the focus processor's record
        in ``cinelens:focus`` says so, as in frames rendered before); otherwise colour is premultiplied
        (OpenEXR)."""
        flag = self.metadata.get(PREMULTIPLIED)
        focus = self.metadata.get("focus")
        if flag is None and isinstance(focus, dict):  # a shot render frame's focus processor record
            flag = focus.get(PREMULTIPLIED)
        return self.alpha_index is not None and flag is not None and not bool(flag)

    def premultiplied(self, colour: list[int] | tuple[int, ...]) -> ExrImage:
        """This image with the ``colour`` channels (indices) premultiplied by alpha.

        An image that :attr:`is_straight` gets a copy with those channels multiplied by A and its
        metadata saying ``alpha_premultiplied = True``; any other image is returned as it is (its
        colour is premultiplied already, or it has no alpha).
        """
        if not self.is_straight:
            return self
        pixels = self.pixels.copy()
        idx = [i for i in colour if i != self.alpha_index]
        pixels[..., idx] *= self.alpha()[..., None]
        return ExrImage(pixels, self.channels, {**self.metadata, PREMULTIPLIED: True})


def write_exr(
    path: str | os.PathLike,
    layers: dict[str, np.ndarray],
    metadata: dict[str, Any] | None = None,
    *,
    compression: str = "zip",
    half: tuple[str, ...] = (),
) -> Path:
    """Write a multi-channel EXR atomically.

    Parameters
    ----------
    path : path-like
        Target ``.exr`` file.
    layers : dict[str, ndarray]
        Channel name -> (H, W) array, or a layer prefix -> (H, W, C) array together with
        names given as ``"name:R,G,B"`` keys, e.g. ``{"R,G,B,A": rgba, "Z": depth}``: a key with
        commas names the channels of a (H, W, C) array.
    metadata : dict
        Stored as ``cinelens:<key>`` attributes (numbers as floats/ints, others as JSON); an
        :class:`~cinelens.image.exr_header.ExrAttribute` value is stored under its key as given,
        with its type (the standard OpenEXR and Cryptomatte attributes). With an ``A`` channel,
        ``alpha_premultiplied`` defaults to True (R, G, B premultiplied by A).
    compression : str
        A lossless EXR compression (zip, zips, piz, none).
    half : tuple[str, ...]
        Channels stored as half floats on disk (the rest are float32).
    """
    names: list[str] = []
    planes: list[np.ndarray] = []
    shape = None
    for key, arr in layers.items():
        a = np.asarray(arr, dtype=np.float32)
        chans = key.split(",")
        if a.ndim == 2:
            a = a[..., None]
        if a.shape[-1] != len(chans):
            raise ImageIOError(f"{path}: layer {key!r} has {a.shape[-1]} channels, expected {len(chans)}")
        if shape is None:
            shape = a.shape[:2]
        elif a.shape[:2] != shape:
            raise ImageIOError(f"{path}: layer {key!r} is {a.shape[:2]}, other layers are {shape}")
        names += chans
        planes.append(a)
    if shape is None:
        raise ImageIOError(f"{path}: nothing to write")
    data = np.ascontiguousarray(np.concatenate(planes, axis=-1))
    h, w = shape
    formats = [oiio.HALF if n in half else oiio.FLOAT for n in names]
    # OIIO takes per-channel formats only when they differ; one format for all is the spec's own
    spec = oiio.ImageSpec(w, h, len(names), formats[0] if len(set(map(str, formats))) == 1 else oiio.FLOAT)
    spec.channelnames = tuple(names)
    if len(set(map(str, formats))) > 1:
        spec.channelformats = tuple(formats)
    meta = dict(metadata or {})
    if "A" in names:
        spec.alpha_channel = names.index("A")
        meta.setdefault(PREMULTIPLIED, True)
    if "Z" in names:
        spec.z_channel = names.index("Z")
    spec.attribute("compression", compression)
    set_metadata(spec, meta)
    with atomic_path(path) as tmp:
        oiio_write(path, tmp, spec, lambda out: out.write_image(data), "writing the pixels")
    return Path(path)


def open_image(path: str | os.PathLike, label: str = ""):
    """Open an image for reading through OIIO, or raise :class:`ImageReadError` saying why.

    Returns ``(oiio, inp, p)``: the module, an open ``ImageInput`` (the caller closes it) and the
    path as a string. ``label`` prefixes the messages (``"texture"`` -> ``texture x.png: ...``).
    """
    p = str(path)
    where = f"{label} {p}" if label else p
    if not Path(p).is_file():
        raise ImageReadError(f"{where}: no such file")
    if Path(p).stat().st_size == 0:
        raise ImageReadError(f"{where}: cannot read: the file is empty")
    with quiet_stderr():  # libpng prints its own message for a damaged header: ours follows
        inp = oiio.ImageInput.open(p)
    if inp is None:
        raise ImageReadError(f"{where}: cannot read: {oiio_error()}")
    return oiio, inp, p


@contextlib.contextmanager
def reading(where: str) -> Iterator[None]:
    """Turn a ``UnicodeDecodeError`` raised by OIIO's binding (header text that is not UTF-8:
    channel names, attributes, messages) into one :class:`ImageReadError` naming ``where``."""
    try:
        yield
    except UnicodeDecodeError:
        raise ImageReadError(f"{where}: cannot read: {NOT_UTF8}") from None


def read_exr(path: str | os.PathLike) -> ExrImage:
    """Read any image OIIO can (EXR, PNG, TIFF ...) as float32 with its cinelens metadata (and, as
    :class:`~cinelens.image.exr_header.ExrAttribute` values, the camera and Cryptomatte attributes
    that :func:`write_exr` writes back)."""
    oiio, inp, p = open_image(path)
    try:
        with reading(p):
            spec = inp.spec()
            if spec.deep:
                raise ImageReadError(f"{p}: is a deep image; read it with cinelens.samples")
            _check_size(p, spec)
            data = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
            if data is None:
                raise ImageReadError(f"{p}: cannot read pixels: {oiio_error(inp)}")
            meta = get_metadata(spec)
            names = tuple(spec.channelnames)
            height, width, nchannels = spec.height, spec.width, spec.nchannels
    finally:
        inp.close()
    data = np.asarray(data, dtype=np.float32).reshape(height, width, nchannels)
    return ExrImage(data, names, meta)


#: Rows of a preview encoded at a time (its float64 temporaries: a 4K frame's whole would be ~1 GB).
DISPLAY_ROWS = 256


def to_display(linear_rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Scene-linear RGB (H, W, 3) -> 8-bit sRGB preview (H, W, 3) uint8, exposure in stops."""
    src = np.asarray(linear_rgb)
    out = np.empty(src.shape[:-1] + (3,), dtype=np.uint8)
    for r in range(0, src.shape[0], DISPLAY_ROWS) if src.ndim == 3 else [None]:
        rows = slice(None) if r is None else slice(r, r + DISPLAY_ROWS)
        with np.errstate(over="ignore", invalid="ignore"):  # inf clips to white, NaN is shown black
            lin = np.nan_to_num(np.asarray(src[rows], dtype=np.float64)[..., :3] * 2.0**exposure, nan=0.0)
        out[rows] = np.clip(np.round(encode_srgb(lin) * 255.0), 0, 255).astype(np.uint8)
    return out


def write_png(
    path: str | os.PathLike, image: np.ndarray, *, linear: bool = True, exposure: float = 0.0
) -> Path:
    """Write a PNG preview atomically.

    ``image`` is (H, W, 3) or (H, W) scene-linear float (``linear=True``: the sRGB display
    transform is applied) or already-encoded uint8 / float in [0, 1] (``linear=False``).
    """
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[..., None]
    if linear:
        a = to_display(np.repeat(a, 3, axis=-1) if a.shape[-1] == 1 else a, exposure)
    elif a.dtype != np.uint8:
        a = np.clip(np.round(np.asarray(a, np.float64) * 255.0), 0, 255).astype(np.uint8)
    a = np.ascontiguousarray(a)
    h, w, c = a.shape
    spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
    with atomic_path(path) as tmp:
        oiio_write(path, tmp, spec, lambda out: out.write_image(a), "writing the pixels")
    return Path(path)


def read_texture(path: str | os.PathLike, color_space: str = "auto") -> np.ndarray:
    """Read an image texture as linear float32 (H, W, C).

    ``color_space``: ``"sRGB"`` decodes the sRGB transfer function, ``"raw"`` keeps the
    values, ``"auto"`` decodes 8/16-bit integer files (PNG, JPEG, TIFF) and keeps float files.
    """
    oiio, inp, p = open_image(path, "texture")
    try:
        with reading(f"texture {p}"):
            spec = inp.spec()
            _check_size(p, spec)
            with quiet_stderr():  # libpng prints its own message for a damaged file: ours follows
                data = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
            if data is None:
                raise ImageReadError(f"texture {p}: cannot read pixels: {oiio_error(inp)}")
            is_float = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
            height, width, nchannels = spec.height, spec.width, spec.nchannels
    finally:
        inp.close()
    a = np.asarray(data, dtype=np.float32).reshape(height, width, nchannels)
    cs = color_space.lower()
    if cs == "srgb" or (cs == "auto" and not is_float):
        rgb = min(a.shape[-1], 3)
        a[..., :rgb] = decode_srgb(a[..., :rgb])
    return a


def _check_size(path: str, spec) -> None:
    """Refuse, before reading, an image whose header claims more pixels than can be held.

    A damaged or hostile header can claim any size; the float32 pixels plus the copies made from
    them (about three) are checked against the work budget.
    """
    check_extent(path, "the image", max(spec.width, spec.height))
    check_memory(path, "its pixels", 3.0 * 4 * spec.width * spec.height * max(spec.nchannels, 1))


def set_metadata(spec, metadata: dict[str, Any]) -> None:
    """Put ``metadata`` on an OpenImageIO ``spec``: a key without a namespace under :data:`META_PREFIX`."""
    for key, value in metadata.items():
        name = key if ":" in key else META_PREFIX + key
        if isinstance(value, ExrAttribute):  # a standard attribute: its own name and type
            spec.attribute(key, oiio.TypeDesc(value.type), value.value)
        elif isinstance(value, bool):
            spec.attribute(name, int(value))
        elif isinstance(value, int):
            spec.attribute(name, int(value))
        elif isinstance(value, float):
            spec.attribute(name, float(value))
        elif isinstance(value, str):
            spec.attribute(name, value)
        else:
            spec.attribute(name, json.dumps(value, default=_json_default))


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def get_metadata(spec) -> dict[str, Any]:
    """The metadata :func:`set_metadata` put on an OpenImageIO ``spec`` (and the file's other attributes)."""
    meta: dict[str, Any] = {}
    for attr in spec.extra_attribs:
        if not attr.name.startswith(META_PREFIX):
            carried = carried_attribute(attr.name, str(attr.type), attr.value)  # written back as read
            if carried is not None:
                meta[attr.name] = carried
            continue
        value = attr.value
        if isinstance(value, str) and value[:1] in "{[":
            try:
                value = json.loads(value)
            except json.JSONDecodeError:
                pass
        meta[attr.name[len(META_PREFIX) :]] = value
    return meta


@dataclass
class ExrPart:
    """One part (OIIO subimage) of a multi-part EXR: its index, its name (``""`` if unnamed) and pixels."""

    index: int
    name: str
    image: ExrImage

    @property
    def channels(self) -> tuple[str, ...]:
        return self.image.channels


def read_exr_parts(path: str | os.PathLike) -> list[ExrPart]:
    """Every part of a (multi-part) image, in file order: ``ImageInput.seek_subimage`` over the parts.

    A single-part file gives one part. Each part's pixels are (H, W, C) float32 with that part's
    channel names and ``cinelens:`` metadata. Every part must have the same width and height as
    the first (Blender's, Nuke's and Karma's multi-part files do); another size is an
    :class:`ImageReadError` naming the part.
    """
    oiio, inp, p = open_image(path)
    parts: list[ExrPart] = []
    try:
        with reading(p):
            k = 0
            while inp.seek_subimage(k, 0):
                spec = inp.spec()
                name = str(spec.getattribute("oiio:subimagename") or "")
                label = f"{p} (part {k}{' ' + repr(name) if name else ''})"
                if spec.deep:
                    raise ImageReadError(f"{label}: is a deep image; read it with cinelens.samples")
                if parts and (spec.width, spec.height) != (parts[0].image.width, parts[0].image.height):
                    first = parts[0].image
                    raise ImageReadError(
                        f"{label}: is {spec.width}x{spec.height} px, "
                        f"part 0 is {first.width}x{first.height} px"
                    )
                _check_size(p, spec)
                data = inp.read_image(k, 0, 0, spec.nchannels, oiio.FLOAT)
                if data is None:
                    raise ImageReadError(f"{label}: cannot read pixels: {oiio_error(inp)}")
                pixels = np.asarray(data, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
                meta = get_metadata(spec)
                meta.update(_header_hints(spec))
                parts.append(ExrPart(k, name, ExrImage(pixels, tuple(spec.channelnames), meta)))
                k += 1
    finally:
        inp.close()
    if not parts:
        raise ImageReadError(f"{p}: cannot read: no image in the file")
    return parts


#: Header attributes (not ``cinelens:``) that say which program wrote a file; kept under ``header:``.
_HINT_ATTRIBUTES = ("Software", "BlenderMultiChannel", "HostComputer", "renderer", "nuke/version")


def _header_hints(spec) -> dict[str, Any]:
    """The few standard header attributes that name the writing program: ``{"header:Software": ...}``."""
    out = {}
    for name in _HINT_ATTRIBUTES:
        value = spec.getattribute(name)
        if isinstance(value, str) and value:
            out[f"header:{name}"] = value
    return out
