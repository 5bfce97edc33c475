"""Cryptomatte ID mattes for surface ids: the encoder the frame writers use and a decoder.

The format is Psyop's public Cryptomatte specification (Friedman & Jones, *Cryptomatte
Specification*, the text of the Psyop/Cryptomatte repository, and its reference implementation,
the Nuke plug-in's ``cryptomatte_utilities.py``, whose ``mm3hash_float`` this matches on the
plug-in's own test names):

* **ids.** A name (here the USD prim path of a surface) is hashed with MurmurHash3_x86_32
  (Appleby, seed 0) over its UTF-8 bytes; the 32 hash bits are stored as the *bits* of a
  float32 ("uint32_to_float32"), except that an exponent of 0 (denormals) or 255 (inf / NaN)
  has its lowest bit flipped (to 1 / 254: the reference implementation's fix-up, the same as the
  specification text's clamp of the exponent to [1, 254]). A pixel with nothing in it has id 0.
* **layers.** ``CryptoObject00``, ``CryptoObject01``, ... each hold two ranks:
  ``.R`` = id of rank 2k, ``.G`` = its coverage, ``.B`` = id of rank 2k+1, ``.A`` = its coverage.
  Ranks are the ids of the pixel sorted by coverage, largest first; the default of 6 ranks
  (3 layers) is the specification's suggestion.
* **header.** ``cryptomatte/<key>/name`` (the layer name), ``/hash = MurmurHash3_32``,
  ``/conversion = uint32_to_float32``, ``/manifest`` (JSON ``{name: "8 hex digits of the
  float's bits"}``). ``<key>`` is the first 7 hex digits of MurmurHash3 of the layer name (the
  specification's suggestion; Blender does the same).

**Coverage.** Each tracer sample stands for ``weight`` px^2 of film around its position
(:mod:`cinelens.trace.sampler`: a quarter of every leaf square it is a corner of). The encoder
gives each sample the square of that area centred on it and splits its weight between the
pixels the square overlaps, by overlap area; a pixel's coverage of an id is the weight of that
id's samples in the pixel over the weight of all samples in it. For the tracer's lattice this is
the pin-hole image's own filter (an unsplit pixel is the mean of its four corners; a split
pixel weighs its sub-squares' corners by area), so the mattes line up with ``pinhole.R, .G, .B``.
Samples that hit nothing (id -1) carry no id: they count in the pixel's weight but not in any
rank, so the ranks' coverage sums to the fraction of the pixel covered by surfaces (1 on an
opaque frame). The ids are the pin-hole ids also when the beauty is defocused: Cryptomatte of a
depth-of-field frame keys the unblurred surfaces, as renderers that add defocus in compositing
do.

Everything here is numpy. With few surfaces the ranks come from a (pixels x surfaces) table of
weights (rank 0 by argmax, only pixels shared by several surfaces sorted); with many, from the
(pixel, surface) pairs that occur, sorted once. The work is checked against the memory budget
(:mod:`cinelens.budget`) before it is allocated.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cinelens.budget import check_memory
from cinelens.errors import ImageReadError
from cinelens.image.io import open_image, reading

#: The layer name: ``CryptoObject00``, ``CryptoObject01``, ... (the specification's example).
LAYER_NAME = "CryptoObject"
#: Ranks written by default (the specification's suggested 6 levels = 3 layers).
DEFAULT_RANKS = 6
HASH_NAME = "MurmurHash3_32"
CONVERSION = "uint32_to_float32"
#: The encoder ranks a dense (pixels x surfaces) table up to this many cells, else sparse pairs.
DENSE_LIMIT = 32_000_000


def murmurhash3_32(data: bytes | str, seed: int = 0) -> int:
    """MurmurHash3_x86_32 (Austin Appleby, public domain) of ``data`` (str: UTF-8), unsigned 32-bit."""
    key = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    c1, c2, mask = 0xCC9E2D51, 0x1B873593, 0xFFFFFFFF
    h = seed & mask
    n4 = len(key) // 4
    for (k,) in struct.iter_unpack("<I", key[: 4 * n4]):
        k = (k * c1) & mask
        k = ((k << 15) | (k >> 17)) & mask
        h ^= (k * c2) & mask
        h = ((h << 13) | (h >> 19)) & mask
        h = (h * 5 + 0xE6546B64) & mask
    tail = key[4 * n4 :]
    k = 0
    for i, b in enumerate(tail):
        k |= b << (8 * i)
    if tail:
        k = (k * c1) & mask
        k = ((k << 15) | (k >> 17)) & mask
        h ^= (k * c2) & mask
    h ^= len(key)
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & mask
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & mask
    h ^= h >> 16
    return h


def float_bits(h: int) -> int:
    """A 32-bit hash as float32 bits ("uint32_to_float32"): an exponent of 0 (denormal) or 255
    (inf / NaN) has its lowest bit flipped, to 1 or 254; sign and mantissa stay."""
    h = int(h) & 0xFFFFFFFF
    if ((h >> 23) & 0xFF) in (0, 255):
        h ^= 1 << 23
    return h


def id_bits(name: str) -> int:
    """The float32 bit pattern of ``name``'s Cryptomatte id: :func:`float_bits` of its MurmurHash3."""
    return float_bits(murmurhash3_32(name))


def name_to_id(name: str) -> np.float32:
    """``name``'s Cryptomatte id as a float32 (never 0, denormal, inf or NaN)."""
    return np.array([id_bits(name)], np.uint32).view(np.float32)[0]


def id_hex(bits: int) -> str:
    """The manifest's spelling of an id: the float's 32 bits as 8 lower-case hex digits."""
    return f"{int(bits) & 0xFFFFFFFF:08x}"


def layer_key(layer: str = LAYER_NAME) -> str:
    """The 7-character metadata key of a Cryptomatte layer: the first 7 hex digits of its hash."""
    return f"{murmurhash3_32(layer):08x}"[:7]


def channel_names(layer: str = LAYER_NAME, ranks: int = DEFAULT_RANKS) -> list[str]:
    """``[CryptoObject00.R, .G, .B, .A, CryptoObject01.R, ...]`` for ``ranks`` ranks (rounded up to even)."""
    return [f"{layer}{k:02d}.{c}" for k in range((ranks + 1) // 2) for c in "RGBA"]


@dataclass
class Cryptomatte:
    """An encoded Cryptomatte: the ranked ids and coverage of every pixel, and its manifest.

    Attributes
    ----------
    ids : numpy.ndarray, (H, W, R) float32
        Rank r's id (a hash's bits as a float; 0: none), ranks by decreasing coverage.
    coverage : numpy.ndarray, (H, W, R) float32
        Rank r's coverage, 0..1.
    manifest : dict[str, str]
        Name (prim path) -> the id's 8 hex digits, for every surface the shot names.
    layer : str
        The layer name (``CryptoObject``).
    """

    ids: np.ndarray
    coverage: np.ndarray
    manifest: dict[str, str] = field(default_factory=dict)
    layer: str = LAYER_NAME

    @property
    def ranks(self) -> int:
        return int(self.ids.shape[-1])

    def layers(self) -> dict[str, np.ndarray]:
        """The EXR layers, ``{"CryptoObject00.R,CryptoObject00.G,...": (H, W, 4) float32, ...}``."""
        h, w, r = self.ids.shape
        n = (r + 1) // 2
        ids = np.zeros((h, w, 2 * n), np.float32)
        cov = np.zeros((h, w, 2 * n), np.float32)
        ids[..., :r], cov[..., :r] = self.ids, self.coverage
        out = {}
        for k in range(n):
            names = channel_names(self.layer, 2 * n)[4 * k : 4 * k + 4]
            out[",".join(names)] = np.stack(
                [ids[..., 2 * k], cov[..., 2 * k], ids[..., 2 * k + 1], cov[..., 2 * k + 1]], -1
            )
        return out

    def header(self) -> dict[str, str]:
        """The header attributes: ``cryptomatte/<key>/name``, ``/hash``, ``/conversion``, ``/manifest``."""
        key = f"cryptomatte/{layer_key(self.layer)}"
        return {
            f"{key}/name": self.layer,
            f"{key}/hash": HASH_NAME,
            f"{key}/conversion": CONVERSION,
            f"{key}/manifest": json.dumps(self.manifest, sort_keys=True, separators=(",", ":")),
        }

    def matte(self, name: str) -> np.ndarray:
        """The coverage of ``name`` in every pixel, (H, W) float32 (what a compositor keys)."""
        target = np.array([int(self.manifest[name], 16)], np.uint32).view(np.float32)[0]
        return np.where(self.ids == target, self.coverage, 0.0).sum(-1).astype(np.float32)


def encode(
    film_xy: np.ndarray,
    weight: np.ndarray,
    surface_id: np.ndarray,
    width: int,
    height: int,
    id_to_path: dict[int, str],
    *,
    ranks: int = DEFAULT_RANKS,
    layer: str = LAYER_NAME,
    where: str = "cryptomatte",
) -> Cryptomatte:
    """Encode point samples as a Cryptomatte of their surfaces' prim paths.

    Parameters
    ----------
    film_xy : numpy.ndarray, (N, 2)
        Raster positions, px (origin top-left, +y down; overscan samples may lie outside).
    weight : numpy.ndarray, (N,)
        Film area each sample stands for, px^2.
    surface_id : numpy.ndarray, (N,)
        Integer surface ids (-1: the ray hit nothing).
    width, height : int
        The raster, px.
    id_to_path : dict[int, str]
        Surface id -> prim path (the name that is hashed); an id missing here is named by its
        number (``"id:7"``).
    ranks : int
        How many ids each pixel keeps (the rest, the smallest coverages, are dropped).
    where : str
        What a :class:`~cinelens.errors.BudgetError` names when the work would not fit the
        memory budget (checked before anything is allocated).

    Returns
    -------
    Cryptomatte
    """
    if ranks < 1:
        raise ValueError(f"ranks must be >= 1, got {ranks}")
    w_px, h_px = int(width), int(height)
    xy = np.asarray(film_xy, np.float32).reshape(-1, 2)
    wt = np.asarray(weight, np.float32).reshape(-1)
    sid = np.asarray(surface_id).reshape(-1)
    # Ids as codes 1..n, in the order of their bits (ties in coverage rank the smaller bits
    # first); -1 (a miss) is code 0, "nothing". A lookup table when the ids span little.
    lo_id = int(sid.min()) if len(sid) else 0
    extent = int(sid.max()) - lo_id + 1 if len(sid) else 1
    if extent <= max(4 * len(sid), 1 << 20):
        present = np.zeros(extent, bool)
        present[sid - lo_id] = True
        uniq = np.nonzero(present)[0] + lo_id
        lut, offset = np.zeros(extent, np.int32), lo_id
    else:
        uniq, inv = np.unique(sid, return_inverse=True)
        lut, offset = None, 0
    names = {int(s): id_to_path.get(int(s), f"id:{int(s)}") for s in uniq if s >= 0}
    surf = sorted(names, key=lambda s: id_bits(names[s]))
    codes = {s_: c for c, s_ in enumerate(surf, start=1)}
    code_of = np.array([codes.get(int(s_), 0) for s_ in uniq], np.int32)
    if lut is not None:
        lut[uniq - offset] = code_of
        code = lut[sid - offset]
    else:
        code = code_of[inv]
    bits = np.array([0] + [id_bits(names[s_]) for s_ in surf], np.uint32)
    n_codes = len(bits)
    n_pix = w_px * h_px
    itype = np.int32 if n_pix * n_codes < 2**31 else np.int64
    side = np.sqrt(np.clip(wt, 0.0, None))  # each sample's square footprint, px
    span = int(np.ceil(float(side.max()))) + 1 if len(side) else 1
    overlaps = len(xy) * span * span
    dense = n_pix * n_codes <= DENSE_LIMIT
    # The overlaps' key, area and temporaries; the dense table (twice) or the sorted pairs.
    check_memory(
        where, "the Cryptomatte", 48.0 * overlaps + (16.0 * n_pix * n_codes if dense else 40.0 * overlaps)
    )

    # Each sample's footprint: the square of its area centred on it, split over the pixels it
    # overlaps (span x span candidates each; off-frame parts and empty overlaps weigh 0).
    lo = xy - side[:, None] / 2
    first = np.floor(lo).astype(itype)
    steps = np.arange(span, dtype=itype)
    col = first[:, 0:1] + steps[None, :]  # (N, span)
    row = first[:, 1:2] + steps[None, :]
    cf, rf = col.astype(np.float32), row.astype(np.float32)
    ox = np.clip(np.minimum(lo[:, 0:1] + side[:, None], cf + 1) - np.maximum(lo[:, 0:1], cf), 0, None)
    oy = np.clip(np.minimum(lo[:, 1:2] + side[:, None], rf + 1) - np.maximum(lo[:, 1:2], rf), 0, None)
    del cf, rf
    ox[(col < 0) | (col >= w_px)] = 0
    oy[(row < 0) | (row >= h_px)] = 0
    np.clip(col, 0, w_px - 1, out=col)
    np.clip(row, 0, h_px - 1, out=row)
    row *= n_codes * w_px
    col *= n_codes
    col += code.astype(itype)[:, None]
    key = (row[:, :, None] + col[:, None, :]).ravel()  # (pixel, code) of every overlap
    area = (oy[:, :, None] * ox[:, None, :]).astype(np.float32).ravel()
    del row, col, ox, oy, first, lo
    ids = np.zeros((n_pix, ranks), np.uint32)
    coverage = np.zeros((n_pix, ranks), np.float32)
    if n_codes == 1:
        pass  # nothing but misses: every rank is empty
    elif dense:
        # Few surfaces: a (pixels, codes) table of weights, ranked by sorting each row.
        table = np.bincount(key, weights=area, minlength=n_pix * n_codes).reshape(n_pix, n_codes)
        table /= np.maximum(table.sum(axis=1), 1e-300)[:, None]
        cov = table[:, 1:]
        # Most pixels hold one surface: its argmax is rank 0; only shared pixels are sorted.
        best = np.argmax(cov, axis=1)
        top = np.take_along_axis(cov, best[:, None], axis=1)[:, 0]
        ids[:, 0] = np.where(top > 0, bits[best + 1], 0)
        coverage[:, 0] = top
        shared = np.nonzero(np.count_nonzero(cov, axis=1) > 1)[0]
        k = min(ranks, n_codes - 1)
        if len(shared) and k > 1:
            sub = cov[shared]
            order = np.argsort(-sub, axis=1, kind="stable")[:, :k]
            top_k = np.take_along_axis(sub, order, axis=1)
            ids[shared, :k] = np.where(top_k > 0, bits[order + 1], 0)
            coverage[shared, :k] = top_k
    else:
        # Many surfaces: only the (pixel, code) pairs that occur, sorted once.
        total = np.bincount(key // n_codes, weights=area, minlength=n_pix)
        hit = (key % n_codes > 0) & (area > 0)
        pair, pair_inv = np.unique(key[hit], return_inverse=True)
        pair_w = np.bincount(pair_inv, weights=area[hit], minlength=len(pair))
        pair_pix, pair_code = pair // n_codes, pair % n_codes
        cov = pair_w / np.maximum(total[pair_pix], 1e-300)
        order = np.lexsort((pair_code, -cov, pair_pix))
        pair_pix, pair_code, cov = pair_pix[order], pair_code[order], cov[order]
        rank = np.arange(len(pair_pix)) - np.searchsorted(pair_pix, pair_pix, side="left")
        sel = rank < ranks
        ids[pair_pix[sel], rank[sel]] = bits[pair_code[sel]]
        coverage[pair_pix[sel], rank[sel]] = cov[sel]
    # Every named surface, seen in this frame or not: the manifest stays the same over a shot.
    named = {**{int(k): str(v) for k, v in id_to_path.items()}, **names}
    manifest = {n: id_hex(id_bits(n)) for n in sorted(named.values())}
    return Cryptomatte(
        ids.view(np.float32).reshape(h_px, w_px, ranks),
        coverage.reshape(h_px, w_px, ranks),
        manifest,
        layer,
    )


def decode(path: str | os.PathLike, layer: str = LAYER_NAME) -> Cryptomatte:
    """Read a Cryptomatte from an EXR: its ``<layer>NN`` channels and its header (the manifest).

    The ids are read as float32 and kept bit-exact; the header must name the layer and say
    ``MurmurHash3_32`` / ``uint32_to_float32``.

    Raises
    ------
    ImageReadError
        The file has no such Cryptomatte, or its header names another hash or conversion.
    """
    oiio, inp, p = open_image(path)
    try:
        with reading(p):
            spec = inp.spec()
            attrs: dict[str, Any] = {a.name: a.value for a in spec.extra_attribs}
            names = list(spec.channelnames)
            data = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
            h, w, nc = spec.height, spec.width, spec.nchannels
    finally:
        inp.close()
    key = None
    for k, v in attrs.items():
        if k.startswith("cryptomatte/") and k.endswith("/name") and v == layer:
            key = k[: -len("/name")]
    if key is None:
        raise ImageReadError(f"{p}: no Cryptomatte named {layer!r} in the header")
    for attr, want in (("hash", HASH_NAME), ("conversion", CONVERSION)):
        got = attrs.get(f"{key}/{attr}")
        if got != want:
            raise ImageReadError(f"{p}: Cryptomatte {layer!r}: {attr} is {got!r}, expected {want!r}")
    try:
        manifest = json.loads(attrs.get(f"{key}/manifest", "{}"))
    except json.JSONDecodeError as e:
        raise ImageReadError(f"{p}: Cryptomatte {layer!r}: the manifest is not JSON: {e}") from None
    pixels = np.asarray(data, np.float32).reshape(h, w, nc)
    k = 0
    ids, cov = [], []
    while f"{layer}{k:02d}.R" in names:
        for c_id, c_cov in (("R", "G"), ("B", "A")):
            ids.append(pixels[..., names.index(f"{layer}{k:02d}.{c_id}")])
            cov.append(pixels[..., names.index(f"{layer}{k:02d}.{c_cov}")])
        k += 1
    if not ids:
        raise ImageReadError(f"{p}: no {layer}00 channels")
    return Cryptomatte(np.stack(ids, -1), np.stack(cov, -1), dict(manifest), layer)
