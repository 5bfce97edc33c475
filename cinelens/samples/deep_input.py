"""Any renderer's deep OpenEXR (Nuke, Arnold, RenderMan, Karma, V-Ray) as focus-processor samples.

A standard deep image holds, per pixel, a list of samples with premultiplied ``R, G, B``, an opacity
``A``, a depth ``Z`` and optionally ``ZBack`` (a volumetric sample spans ``Z .. ZBack``; a point sample
has ``ZBack = Z`` or no ``ZBack``); any other channel is ignored. Scanline and tiled files read alike
(OpenImageIO's ``ImageInput.read_native_deep_image``). cinelens's own samples deep EXR
(:mod:`cinelens.samples.deepexr`, with ``subpixel.*`` / ``weight`` channels) is a different thing:
:func:`is_samples_file` tells them apart and that file keeps its own reader.

**Tidying** follows OpenEXR's "Interpreting OpenEXR Deep Pixels": samples are sorted front to back by
``(Z, ZBack)``; a pixel whose samples overlap (a volumetric sample reaching past the next sample's
``Z``, or coincident samples) is split at every sample's ``Z`` and ``ZBack`` and the coincident pieces
are merged, with that document's formulas, as OpenImageIO's ``DeepData.split`` / ``sort`` /
``merge_overlaps`` implement them (a piece covering the fraction ``x`` of a volume of opacity ``a`` has
opacity ``1 - (1 - a)^x`` and colour scaled by the ratio of the opacities). Only the pixels that need
it are tidied; the others are sorted.

**Samples** (:func:`deep_samples`). OpenEXR's opacities are composited front to back ("over"): a pixel whose
tidy samples have opacities ``a_0, a_1, ...`` shows sample ``i`` through the transmittance ``T_i =
prod_{j<i} (1 - a_j)`` of the samples in front of it. cinelens's samples carry film coverage instead (a
sample stands for a film area ``weight``; its layer's coverage is the area its opaque samples cover), so
each deep sample of opacity ``a_i`` becomes opaque film of area ``a_i`` in its pixel, in two parts: the part
seen, ``T_i a_i`` (``layer`` 0: the first hit there), and the part behind the nearer samples, ``(1 - T_i)
a_i`` (``layer`` ``i``, its rank in the pixel: hidden). Both stand for the pixel (footprint 0.5 px on every
side, at the pixel's centre) with the sample's straight colour (``RGB / a_i``) and depth; the film the
samples leave open, ``T_n``, is one transparent sample (alpha 0, no light) at the depth of the pixel's
farthest sample (the far depth in a pixel without samples). So the first hits tile each pixel and flatten to
exactly OpenEXR's flattened pixel; a pixel whose front sample is opaque still carries the samples behind it
as hidden layers, which a blurred foreground's fringe uncovers in the layered composite (where samples of
one pixel land in different layers, the composite's front-to-back over is OpenEXR's; samples of one pixel
within one layer add their areas there); and a semi-transparent sample (``0 < a < 1``) covers that fraction
of its layer, as an antialiased edge pixel's surface does. A sample with ``a = 0`` covers nothing and adds
no light (as transparent samples in the layered composite). A volumetric sample becomes a point at the depth
where half of its opacity is reached, ``Z + x (ZBack - Z)`` with ``1 - (1 - a)^x = a / 2`` (the midpoint as
``a -> 0``, its front as ``a -> 1``).
Depths are converted to mm by the caller's unit; depths at or beyond ``far_mm`` (``inf`` too) are put
at ``far_mm``. The image can be extended beyond its data window by replicating its edge pixels'
samples (``border_px``), as the flat path extends a flat image, so the blurred frame is covered to
its edges.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from itertools import repeat

import numpy as np
import torch

from cinelens.errors import ImageReadError, SampleError
from cinelens.image.atomic import oiio_error
from cinelens.image.exr_channels import ChannelChoice, detect_channels, find_channel
from cinelens.image.io import ExrImage, ExrPart, get_metadata, open_image, reading
from cinelens.samples.buffer import SampleBuffer

#: Channels only cinelens's samples deep EXR has (:mod:`cinelens.samples.deepexr`).
SAMPLES_FILE_CHANNELS = ("subpixel.x", "subpixel.y", "weight")
#: A values this far outside [0, 1] are file rounding (clipped); farther is an error.
ALPHA_TOLERANCE = 1e-3
#: ZBack channel names, most wanted first (``<layer>.ZBack`` beside a layered depth is tried first).
ZBACK_NAMES = ("ZBack", "Zback", "zback", "deep.back")


def is_samples_file(spec) -> bool:
    """True for cinelens's own samples deep EXR: its ``subpixel.*`` and ``weight`` channels, or its
    ``cinelens:buffer`` header (OpenImageIO ``ImageSpec``)."""
    names = set(spec.channelnames)
    if all(c in names for c in SAMPLES_FILE_CHANNELS):
        return True
    return spec.getattribute("cinelens:buffer") is not None


@dataclass
class DeepPixels:
    """A standard deep image's samples, tidy and sorted front to back within each pixel.

    Attributes
    ----------
    width, height : int
        The display window (the frame), px.
    x0, y0 : int
        The data window's origin relative to the display window's, px.
    data_width, data_height : int
        The data window, px.
    pixel : np.ndarray, (N,) int64
        Each sample's pixel, ``row * data_width + column`` in the data window; non-decreasing.
    rgb : np.ndarray, (N, 3) float32
        Premultiplied colour.
    alpha : np.ndarray, (N,) float32 in [0, 1]
    z, zback : np.ndarray, (N,) float64
        Front and back depth in the file's unit (``zback == z``: a point sample).
    choice : ChannelChoice
        The colour, alpha and depth channels used.
    zback_channel : str or None
    parts : list of ExrPart
        The file's channels and header as a part without pixels (for
        :func:`~cinelens.image.exr_channels.depth_unit`).
    metadata : dict
        The header's ``cinelens:`` attributes (and those cinelens carries through).
    tidied : int
        How many pixels had overlapping samples split and merged.
    """

    width: int
    height: int
    x0: int
    y0: int
    data_width: int
    data_height: int
    pixel: np.ndarray
    rgb: np.ndarray
    alpha: np.ndarray
    z: np.ndarray
    zback: np.ndarray
    choice: ChannelChoice
    zback_channel: str | None
    parts: list = field(default_factory=list)
    metadata: dict = field(default_factory=dict)
    tidied: int = 0

    def __len__(self) -> int:
        return int(self.z.shape[0])


def _columns(dd, pix: np.ndarray, sidx: np.ndarray, chans: dict[str, int]) -> dict[str, np.ndarray]:
    """The named channels' values of every sample (float64), by per-value calls mapped at C level."""
    pl, sl = pix.tolist(), sidx.tolist()
    n = len(pl)
    return {
        name: np.fromiter(map(dd.deep_value, pl, repeat(c), sl), dtype=np.float64, count=n)
        for name, c in chans.items()
    }


def _layout(dd, npix: int, counts: np.ndarray | None = None):
    if counts is None:
        counts = np.fromiter(map(dd.samples, range(npix)), dtype=np.int64, count=npix)
    pix = np.repeat(np.arange(npix, dtype=np.int64), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    return counts, pix, np.arange(int(counts.sum()), dtype=np.int64) - first[pix]


def _where(pix: np.ndarray, bad: np.ndarray, width: int, x0: int, y0: int) -> str:
    """``N of M samples ... (first: pixel x=.., y=..)`` for an error message."""
    i = int(np.flatnonzero(bad)[0])
    x, y = int(pix[i] % width) + x0, int(pix[i] // width) + y0
    return f"{int(bad.sum())} of {len(bad)} samples (first: pixel x={x}, y={y})"


#: Memory per deep sample from the file to the focused frame (its columns in float64, the sort, the layer
#: order, the sample buffer's fields), bytes, besides OpenImageIO's own 4 bytes a channel.
DEEP_BYTES_PER_SAMPLE = 480


def _check_sample_memory(path: str, samples: int, channels: int) -> None:
    """BudgetError (one line) when the file's samples would need more than the work budget."""
    from cinelens.budget import check_memory, format_number

    check_memory(
        path,
        f"its {format_number(samples)} deep samples",
        samples * (DEEP_BYTES_PER_SAMPLE + 4 * channels),
    )


def read_deep_image(
    path: str | os.PathLike,
    *,
    rgb: tuple[str, str, str] | None = None,
    depth: str | None = None,
    names: tuple[str, str] = ("--rgb-channels", "--depth-channel"),
) -> DeepPixels:
    """Read a standard deep EXR (scanline or tiled, its first part) into tidy, sorted samples.

    Parameters
    ----------
    path : path-like
    rgb, depth : optional
        Channel names as the caller gives them (``--rgb-channels``, ``--depth-channel``); detected
        otherwise as for a flat file (:func:`~cinelens.image.exr_channels.detect_channels`).
    names : (str, str)
        What the caller calls the two choices in errors.

    Raises
    ------
    ImageReadError
        Missing, unreadable or not a deep image.
    SampleError
        No colour or depth channel (the message lists the channels); NaN or infinite colour or alpha,
        NaN depth, negative (or > 1) alpha, a non-positive depth: one line naming the channel and the
        first pixel.
    """
    oiio, inp, p = open_image(path)
    try:
        with reading(p):
            spec = inp.spec()
            if not spec.deep:
                raise ImageReadError(f"{p}: not a deep image")
            chans = tuple(spec.channelnames)
            meta = get_metadata(spec)
            x0, y0 = spec.x - spec.full_x, spec.y - spec.full_y
            dw, dh = spec.width, spec.height
            width, height = spec.full_width, spec.full_height
            parts = [ExrPart(0, "", ExrImage(np.zeros((1, 1, len(chans)), np.float32), chans, meta))]
            choice = detect_channels(
                parts, rgb=rgb, depth=depth, source=p, names=(names[0], names[1], "motion")
            )
            dd = inp.read_native_deep_image()
            if dd is None:
                raise ImageReadError(f"{p}: cannot read deep pixels: {oiio_error(inp)}")
    finally:
        inp.close()
    if choice.alpha is None:
        raise SampleError(
            f"{p}: deep image without an alpha channel for {','.join(c.name for c in choice.rgb)}; "
            f"the image has: {', '.join(chans)}"
        )
    zname = choice.depth.name
    layer = zname.rpartition(".")[0]
    zb = None
    for cand in ([f"{layer}.ZBack", f"{layer}.back"] if layer else []) + list(ZBACK_NAMES):
        ref = find_channel(parts, cand)
        if ref is not None and ref.name != zname:
            zb = ref.name
            break
    zc = {"Z": chans.index(zname)} | ({"ZBack": chans.index(zb)} if zb else {})
    npix = dw * dh
    counts = np.fromiter(map(dd.samples, range(npix)), dtype=np.int64, count=npix)
    _check_sample_memory(p, int(counts.sum()), len(chans))  # before anything per sample is made
    counts, pix, sidx = _layout(dd, npix, counts)
    col = _columns(dd, pix, sidx, zc)
    z = col["Z"]
    back = col.get("ZBack", z)
    for name, v in ((zname, z), (zb, back)):
        if np.isnan(v).any():
            raise SampleError(f"{p}: NaN depths in {name!r}: {_where(pix, np.isnan(v), dw, x0, y0)}")
    if (z <= 0).any():
        raise SampleError(f"{p}: non-positive depths in {zname!r}: {_where(pix, z <= 0, dw, x0, y0)}")
    back = np.maximum(back, z)  # ZBack < Z is a point sample at Z
    # Pixels whose samples overlap once sorted by (Z, ZBack): a volume reaching past the next one's front,
    # or coincident samples. (If any pair overlaps, some consecutive pair does.)
    tidied = 0
    if len(z) > 1:
        order = np.lexsort((back, z, pix))
        ps, zs, bs = pix[order], z[order], back[order]
        same = ps[1:] == ps[:-1]
        overlap = same & ((zs[1:] < bs[:-1]) | ((zs[1:] == zs[:-1]) & (bs[1:] == bs[:-1])))
        messy = np.unique(ps[1:][overlap])
        if messy.size:
            # OpenImageIO's deep tidying (OpenEXR's rules) needs its own Z / ZBack channels to be ours.
            if dd.Z_channel != zc["Z"] or (zb is not None and dd.Zback_channel != zc["ZBack"]):
                raise SampleError(
                    f"{p}: {messy.size} pixels have overlapping deep samples and the depth channels "
                    f"{zname!r}{f', {zb!r}' if zb else ''} are not the file's Z / ZBack; name them Z, ZBack"
                )
            for q in messy.tolist():
                sel = slice(int(np.searchsorted(ps, q)), int(np.searchsorted(ps, q, side="right")))
                for d in np.unique(np.concatenate([zs[sel], bs[sel]])).tolist():
                    dd.split(q, float(d))
                dd.sort(q)
                dd.merge_overlaps(q)
            tidied = int(messy.size)
            counts, pix, sidx = _layout(dd, npix)
            col = _columns(dd, pix, sidx, zc)
            z = col["Z"]
            back = np.maximum(col.get("ZBack", z), z)
    cc = {"R": choice.rgb[0].name, "G": choice.rgb[1].name, "B": choice.rgb[2].name, "A": choice.alpha.name}
    vals = _columns(dd, pix, sidx, {k: chans.index(v) for k, v in cc.items()})
    for k, v in vals.items():
        bad = ~np.isfinite(v)
        if bad.any():
            raise SampleError(f"{p}: NaN or infinite values in {cc[k]!r}: {_where(pix, bad, dw, x0, y0)}")
    a = vals["A"]
    bad = (a < -ALPHA_TOLERANCE) | (a > 1 + ALPHA_TOLERANCE)
    if bad.any():
        what = "negative" if (a < -ALPHA_TOLERANCE).any() else "greater than 1"
        raise SampleError(
            f"{p}: opacities {what} in {cc['A']!r} (expected 0..1): {_where(pix, bad, dw, x0, y0)}"
        )
    order = np.lexsort((back, z, pix))  # front to back in each pixel (untidy files need not be sorted)
    rgbv = np.stack([vals["R"], vals["G"], vals["B"]], -1)[order].astype(np.float32)
    return DeepPixels(
        width=int(width),
        height=int(height),
        x0=int(x0),
        y0=int(y0),
        data_width=int(dw),
        data_height=int(dh),
        pixel=pix[order],
        rgb=rgbv,
        alpha=np.clip(a[order], 0.0, 1.0).astype(np.float32),
        z=z[order],
        zback=back[order],
        choice=choice,
        zback_channel=zb,
        parts=parts,
        metadata=meta,
        tidied=tidied,
    )


def point_depth(z: np.ndarray, zback: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Each sample's depth as a point: ``z`` for a point sample; for a volume ``z .. zback`` of opacity
    ``a``, the depth where half its opacity is reached: ``x`` with ``1 - (1 - a)^x = a / 2``
    (OpenEXR's sub-interval opacity), ``x = log(1 - a/2) / log(1 - a)``; 1/2 at ``a = 0``, 0 at ``a = 1``.
    Any shape, float64 out."""
    a = np.clip(np.asarray(alpha, np.float64), 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.log1p(-a / 2) / np.log1p(-a)
    x = np.where(a <= 1e-12, 0.5, np.where(a >= 1.0, 0.0, x))
    return np.asarray(z, np.float64) + x * (np.asarray(zback, np.float64) - z)


def front_transmittance(alpha: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The transmittance of the samples in front of each one in its pixel (OpenEXR's front-to-back over):
    ``T_i = prod_{j < i} (1 - a_j)`` over the earlier samples of its pixel's run.

    ``alpha`` (n,) the samples' opacities, each pixel's a contiguous run, front to back; ``start`` (n,) the
    index of the first sample of each one's run. In linear time whatever a pixel's count (a deep pixel may
    hold 10^6 samples): the product as a sum of logarithms within each run, an opaque sample (``1 - a``
    = 0) counted apart, so every sample behind it gets exactly 0. Returns (n,) float64.
    """
    f = np.clip(1.0 - alpha.astype(np.float64), 0.0, 1.0)
    opaque = f <= 0.0
    logs = np.log(np.where(opaque, 1.0, f))
    before = np.cumsum(logs) - logs  # the sum over every earlier sample of the array
    zeros = np.cumsum(opaque) - opaque
    return np.where(zeros - zeros[start] > 0, 0.0, np.exp(before - before[start]))


def deep_samples(
    px: DeepPixels,
    *,
    mm_per_unit: float = 1.0,
    far_mm: float | None = None,
    border_px: int = 0,
    device: str | torch.device = "cpu",
    source: str = "deep image",
) -> SampleBuffer:
    """The deep image as samples (see the module's docstring): each tidy deep sample's seen and hidden film,
    each pixel's open film as a transparent sample, the edge pixels' samples replicated ``border_px`` px
    beyond the data window.

    Parameters
    ----------
    px : DeepPixels
    mm_per_unit : float
        Millimetres per depth unit of the file.
    far_mm : float, optional
        Depths at or beyond it (``inf`` too) become it; without it an infinite depth is an error.
    border_px : int
        How far to extend the image beyond its data window, px.

    Returns
    -------
    SampleBuffer
        ``layer`` 0 for the parts seen and the open film, the deep sample's rank in its pixel for the
        parts hidden behind nearer samples; ``surface_id`` 0 (-1 for the open film);
        ``metadata["deep_input"]`` what was read.
    """
    dw, dh = px.data_width, px.data_height
    pix, n = px.pixel, len(px)
    counts = np.bincount(pix, minlength=dw * dh).astype(np.int64)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    rank = np.arange(n, dtype=np.int64) - first[pix]
    depth = point_depth(px.z, px.zback, px.alpha) * float(mm_per_unit)
    if far_mm is not None:
        depth = np.minimum(depth, far_mm)
    elif not np.isfinite(depth).all():
        bad = ~np.isfinite(depth)
        raise SampleError(f"{source}: infinite depths in {px.choice.depth.name!r}: {int(bad.sum())} samples")
    far = far_mm if far_mm is not None else (float(depth.max()) if n else 1.0)
    a = px.alpha.astype(np.float64)
    trans = front_transmittance(a, first[pix])
    left = np.ones(dw * dh, np.float64)  # the film each pixel's samples leave uncovered
    if n:
        last = first[counts > 0] + counts[counts > 0] - 1
        left[counts > 0] = trans[last] * (1.0 - a[last])
    straight = np.where(a[:, None] > 0, px.rgb / np.where(a > 0, a, 1.0)[:, None], 0.0)
    parts = [  # (pixel, weight, straight rgb, alpha, depth, layer, surface id)
        (pix, trans * a, straight, 1.0, depth, np.zeros(n, np.int64), 0),  # seen: the first hit there
        (pix, (1.0 - trans) * a, straight, 1.0, depth, rank, 0),  # behind nearer samples: hidden
    ]
    # The open film: seen past the pixel's samples, at its farthest one's depth (so it blurs with them), or
    # where a pixel has none, at the far depth (as a flat image's rays that hit nothing).
    empty = np.flatnonzero(left > 0)
    z_open = np.full(dw * dh, far)
    if n:
        z_open[counts > 0] = depth[last]
    parts.append((empty, left[empty], np.zeros((empty.size, 3)), 0.0, z_open[empty], 0, -1))
    cols = [[], [], [], [], [], [], []]
    for q, w, c, al, d, lay, s in parts:
        keep = w > 0
        m = int(keep.sum())
        for k, v in enumerate((q, w, c, np.full(m, al), d, np.broadcast_to(lay, q.shape), np.full(m, s))):
            cols[k].append(v[keep] if k not in (3, 6) else v)
    pix, weight, rgb, alpha, depth, rank, sid = (np.concatenate(c) for c in cols)
    rgb = rgb * alpha[:, None]  # premultiplied (the transparent remainder is 0)
    order = np.argsort(pix, kind="stable")
    pix, weight, rgb, alpha, depth, rank, sid = (
        v[order] for v in (pix, weight, rgb, alpha, depth, rank, sid)
    )
    col = (pix % dw).astype(np.int64)
    row = (pix // dw).astype(np.int64)
    B = int(border_px)
    if B > 0:  # edge replication: every pixel within B px outside the data window copies its nearest pixel
        ey, ex = np.mgrid[-B : dh + B, -B : dw + B]
        outside = (ex < 0) | (ex >= dw) | (ey < 0) | (ey >= dh)
        ex, ey = ex[outside], ey[outside]
        src = np.clip(ey, 0, dh - 1) * dw + np.clip(ex, 0, dw - 1)
        allc = np.bincount(pix, minlength=dw * dh)  # pix is sorted: each pixel's samples are a run
        start = np.concatenate([[0], np.cumsum(allc)[:-1]])
        reps = allc[src]
        take = np.repeat(start[src], reps) + (
            np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps)
        )
        col = np.concatenate([col, np.repeat(ex, reps)])
        row = np.concatenate([row, np.repeat(ey, reps)])
        weight, rank, depth, rgb, alpha, sid = (
            np.concatenate([v, v[take]]) for v in (weight, rank, depth, rgb, alpha, sid)
        )
    x = (col + px.x0).astype(np.float32) + np.float32(0.5)
    y = (row + px.y0).astype(np.float32) + np.float32(0.5)
    m = len(depth)
    margin = max(0.0, -float(x.min()) + 0.5, -float(y.min()) + 0.5) if m else 0.0
    if m:
        margin = max(margin, float(x.max()) + 0.5 - px.width, float(y.max()) + 0.5 - px.height)

    def t(a, dtype=None):
        return torch.as_tensor(np.ascontiguousarray(a if dtype is None else a.astype(dtype)), device=device)

    meta = dict(px.metadata)
    meta["deep_input"] = {
        "samples": n,
        "pixels": int(dw * dh),
        "empty_pixels": int((counts == 0).sum()),
        "uncovered_pixels": int(empty.size),
        "tidied_pixels": px.tidied,
        "max_layers": int(counts.max()) if counts.size else 0,
        "border_px": B,
        "channels": {
            "rgb": [c.name for c in px.choice.rgb],
            "alpha": px.choice.alpha.name if px.choice.alpha else None,
            "depth": px.choice.depth.name,
            "zback": px.zback_channel,
        },
    }
    return SampleBuffer(
        film_xy=t(np.stack([x, y], -1)),
        rgb=t(rgb, np.float32),
        depth=t(depth, np.float32),
        surface_id=t(sid, np.int32),
        width_px=px.width,
        height_px=px.height,
        weight=t(weight, np.float32),
        alpha=t(alpha, np.float32),
        footprint=torch.full((m, 4), 0.5, dtype=torch.float32, device=device),
        layer=t(rank, np.int32),
        overscan_px=float(math.ceil(margin)),
        metadata=meta,
    )
