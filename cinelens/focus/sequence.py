"""``cinelens focus`` on files as renderers write them: one frame, or a whole sequence in one process.

One frame (:func:`focus_file`): the input is a samples deep EXR (``cinelens trace``), a deep EXR of any
renderer (:mod:`cinelens.samples.deep_input`: its depth unit found as a flat file's is), or a flat EXR of
any renderer, single- or multi-part; the colour and depth channels are found across the parts
(:mod:`cinelens.image.exr_channels`), the depth unit comes from the file or the camera; the lens
comes, value by value, from the options, else a USD camera at the frame's time, else the file's own
cinelens header (``shot render`` and ``trace`` frames carry it). Every missing lens value is named in
one error.

A sequence (:func:`focus_frame`, once per frame, through :func:`cinelens.farm.run_frames`): the input
and output are patterns (``beauty.####.exr``, ``beauty.%04d.exr``, :class:`FramePattern`); a frame
number is the USD time code its lens is read at (as ``shot render`` names its frames). PSF banks are
kept in process (:func:`cached_bank_builder`), so frames whose lens, raster and depth range are the
same build their tables once; the disk cache (:mod:`.psf_bank`) serves the next process.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import sys
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cinelens import __version__
from cinelens.budget import BudgetError
from cinelens.camera import FILM_FORMATS, Camera, Filmback, Lens, Shutter
from cinelens.crashlog import write_crash_log
from cinelens.errors import CinelensError, ImageReadError, InputError, LensError, OptionError, SampleError
from cinelens.focus.image_input import border_px, far_depth_mm, samples_from_image
from cinelens.focus.options import DEFAULT_MODE
from cinelens.focus.processor import FocusProcessor, build_bank
from cinelens.image.exr_channels import DEPTH_UNITS_MM, ChannelChoice, depth_unit, detect_channels
from cinelens.image.io import ExrPart, open_image, read_exr, read_exr_parts, reading, write_exr, write_png

#: The default gate width, mm (full-frame 35 mm still); the height follows the image's aspect.
DEFAULT_GATE_WIDTH_MM = 36.0
#: What the channel line and depth errors say when neither the file nor a camera gives the depth unit.
ASSUMED_UNIT = "assumed: neither the file nor a camera says"
#: PSF banks kept in one process (:func:`cached_bank_builder`).
BANK_CACHE_SIZE = 4

# ----------------------------------------------------------------------------------------------
# Sequence patterns

_HASHES = re.compile(r"#+")
_PRINTF = re.compile(r"%(0?)(\d*)d")


@dataclass(frozen=True)
class FramePattern:
    """A frame-numbered path: ``beauty.####.exr`` or ``beauty.%04d.exr`` (``#`` / width = zero padding).

    Attributes
    ----------
    text : str
        The pattern as given.
    head, tail : str
        The path before and after the frame number.
    width : int
        Zero-padded width of the number (numbers with more digits are written as they are).
    """

    text: str
    head: str
    tail: str
    width: int

    @staticmethod
    def parse(text: str) -> FramePattern | None:
        """The pattern in ``text`` (the last ``#`` run or ``%0Nd`` in the file name), or None."""
        s = str(text)
        name_at = len(s) - len(Path(s).name)
        found = [m for m in _HASHES.finditer(s) if m.start() >= name_at]
        found += [m for m in _PRINTF.finditer(s) if m.start() >= name_at]
        if not found:
            return None
        m = max(found, key=lambda m: m.start())
        width = len(m.group(0)) if m.group(0).startswith("#") else int(m.group(2) or 1)
        return FramePattern(s, s[: m.start()], s[m.end() :], width)

    def path(self, frame: int) -> Path:
        """The file of ``frame``: ``beauty.0012.exr``."""
        sign = "-" if frame < 0 else ""
        return Path(f"{self.head}{sign}{abs(int(frame)):0{self.width}d}{self.tail}")

    def existing(self) -> list[int]:
        """The frame numbers of the files on disk that match, in order."""
        folder = Path(self.head).parent
        head = Path(self.head).name
        rx = re.compile(re.escape(head) + r"(-?\d+)" + re.escape(self.tail) + r"\Z")
        if not folder.is_dir():
            return []
        frames = []
        for p in folder.iterdir():
            m = rx.match(p.name)
            if m and len(m.group(1).lstrip("-")) >= self.width and p.is_file():
                frames.append(int(m.group(1)))
        return sorted(set(frames))

    def with_suffix(self, suffix: str) -> FramePattern:
        """The same pattern with another extension (previews: ``.png``)."""
        return FramePattern(
            self.text, self.head, str(Path("x" + self.tail).with_suffix(suffix))[1:], self.width
        )


# ----------------------------------------------------------------------------------------------
# What to do


@dataclass(frozen=True)
class FocusJob:
    """Everything ``cinelens focus`` was asked, parsed; the same for every frame (picklable).

    Lens values given here (mm, f-number) override the camera's and the file's; ``None`` is "not
    given". ``camera`` is a USD file and ``camera_prim`` its camera (None: the shot's render
    camera). ``gate`` is the ``--gate`` text (parsed per frame against the image size).
    """

    focal_length_mm: float | None = None
    f_number: float | None = None
    focus_distance_mm: float | None = None
    gate: str | None = None
    rgb_channels: tuple[str, str, str] | None = None
    depth_channel: str | None = None
    depth_units: str | None = None
    motion_channels: tuple[str, str] | None = None
    motion_scale: float = 1.0
    camera: str | None = None
    camera_prim: str | None = None
    mode: str = DEFAULT_MODE
    film: str = "fixed-fov"
    psf: str = "lommel"
    depth_attenuation: bool = False
    normalise: bool = True
    subpixel: int = 1
    aperture_sectors: int = 1
    cache_dir: str | None = None
    device: str = "cpu"
    preview: bool = True
    exposure: float = 0.0
    #: The lens flags as typed, ``(("--f-stop", "6e-5"), ...)``: named as they were in a budget error.
    given: tuple[tuple[str, str], ...] = ()

    def pixel_key(self) -> dict:
        """Every field that changes the output's pixels (``--resume``'s key)."""
        d = {
            k: v for k, v in self.__dict__.items() if k not in ("cache_dir", "device", "preview", "exposure")
        }
        d["preview"] = (self.preview, self.exposure)
        return d

    def processor(self) -> FocusProcessor:
        return FocusProcessor(
            mode=self.mode,
            film=self.film,
            psf=self.psf,
            depth_attenuation=self.depth_attenuation,
            normalise=self.normalise,
            subpixel=self.subpixel,
            aperture_sectors=self.aperture_sectors,
            cache_dir=self.cache_dir,
            bank_builder=cached_bank_builder,
        )


@dataclass
class FrameOutcome:
    """One frame's result: ``status`` "done", "skipped" or "failed" (with a one-line ``error``).

    ``seconds`` per stage (read, focus, write), ``summary`` the lens used and the PSF tables.
    """

    frame: float
    status: str
    paths: dict[str, str] = field(default_factory=dict)
    error: str = ""
    internal: bool = False
    seconds: dict[str, float] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    line: str = ""


# ----------------------------------------------------------------------------------------------
# PSF banks kept in process

_BANKS: OrderedDict[str, Any] = OrderedDict()
BANK_STATS = {"built": 0, "reused": 0, "tables_reused": 0}


def cached_bank_builder(lens, filmback, dmin, dmax, opts, device):
    """:class:`FocusProcessor`'s bank builder, with the last :data:`BANK_CACHE_SIZE` banks kept in process.

    Keyed by every parameter the bank is built from (the lens, the sub-pixel filmback, the depth
    range, the PSF model, film, offsets, model options, device): a frame with the same key gets the
    very tables the first one built, so its pixels are the same as if it were rendered alone. A frame
    whose lens differs (a focus pull's next frame) reads the kept banks' tables at its own depths and
    builds only the CoC radii they lack (:func:`cinelens.focus.psf_bank.reindexed_bank`): its pixels
    agree with a fresh bank's within the bank's own interpolation error (docs/focus.md, "Bank reuse").
    """
    key = json.dumps(
        [repr(lens), repr(filmback), float(dmin), float(dmax), opts.psf, opts.film, int(opts.offsets)]
        + [sorted(dict(opts.psf_options).items()), str(device)],
        default=str,
    )
    bank = _BANKS.get(key)
    if bank is not None:
        _BANKS.move_to_end(key)
        BANK_STATS["reused"] += 1
        return bank
    sources = [b for k, b in _BANKS.items() if json.loads(k)[-1] == str(device)]  # same device
    bank = build_bank(lens, filmback, dmin, dmax, opts, device, sources=sources)
    BANK_STATS["built"] += 1
    BANK_STATS["tables_reused"] += int(bank.params.get("reused_tables", 0))
    _BANKS[key] = bank
    while len(_BANKS) > BANK_CACHE_SIZE:
        _BANKS.popitem(last=False)
    return bank


# ----------------------------------------------------------------------------------------------
# The camera of a USD shot, once per process

_SHOTS: dict[tuple, Any] = {}


def usd_camera(path: str, prim: str | None):
    """The shot (read once per process) whose render camera (or ``prim``) gives the lens."""
    from cinelens.shot import read_shot

    st = Path(path).stat()
    key = (str(path), prim, st.st_size, st.st_mtime_ns)  # an edited file is read again
    if key not in _SHOTS:
        if len(_SHOTS) >= 4:
            _SHOTS.pop(next(iter(_SHOTS)))
        _SHOTS[key] = read_shot(path, prim)
    return _SHOTS[key]


def split_camera(text: str) -> tuple[str, str | None]:
    """``shot.usda:/World/Camera`` -> ``("shot.usda", "/World/Camera")``; ``shot.usda`` -> ``(…, None)``."""
    s = str(text)
    at = s.rfind(":/")
    if at > 0 and not Path(s).is_file():
        return s[:at], s[at + 1 :]
    return s, None


# ----------------------------------------------------------------------------------------------
# One frame


def parse_gate(text: str, width_px: int, height_px: int) -> tuple[float, float]:
    """``36x24`` (mm), ``36`` (width; height from the image's aspect) or a film-format preset name."""
    t = str(text).strip().lower()
    if t in FILM_FORMATS:
        f = FILM_FORMATS[t]
        w_mm, h_mm = f.width_mm, f.height_mm
    else:
        parts = t.split("x")
        if len(parts) not in (1, 2) or any(p.strip() == "" for p in parts):
            raise OptionError(
                "--gate",
                text,
                "WIDTHxHEIGHT in mm (e.g. 36x24), a width, or a preset: " + ", ".join(FILM_FORMATS),
            )
        w_mm = _number("--gate", parts[0])
        if len(parts) == 1:
            return w_mm, w_mm * height_px / width_px
        h_mm = _number("--gate", parts[1])
    if abs((w_mm / h_mm) / (width_px / height_px) - 1) > 0.01:
        raise OptionError(
            "--gate",
            text,
            f"a gate with the image's aspect ratio {width_px}x{height_px} "
            f"({width_px / height_px:.4g}); give only the width (e.g. --gate {w_mm:g}) to fit it",
        )
    return w_mm, h_mm


def _number(option: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise OptionError(option, text, "a number > 0") from None
    if not (math.isfinite(v) and v > 0):
        raise OptionError(option, text, "a number > 0")
    return v


@dataclass
class _Flat:
    """A flat image's planes, as read: colour (H, W, 3), depth in mm (H, W), motion px (H, W, 2) and
    the colour layer's own alpha (H, W) where it has one (``choice.alpha``: RGB is premultiplied by it)."""

    rgb: np.ndarray
    depth_mm: np.ndarray
    motion_px: np.ndarray | None
    metadata: dict
    choice: ChannelChoice
    unit_text: str
    alpha: np.ndarray | None = None


def _deep_kind(path: str) -> str | None:
    """``"samples"`` (cinelens's samples deep EXR), ``"standard"`` (a renderer's deep EXR) or None (flat)."""
    from cinelens.samples.deep_input import is_samples_file

    _, inp, p = open_image(path)
    try:
        with reading(p):
            spec = inp.spec()
            if not spec.deep:
                return None
            return "samples" if is_samples_file(spec) else "standard"
    finally:
        inp.close()


def _deep_samples(deep, k_mm: float, unit_text: str, path: str, job: FocusJob, camera: Camera):
    """A standard deep image as samples, depths to mm, the far background as the flat path puts it, extended
    beyond its border by the largest CoC as a flat image is (:mod:`cinelens.samples.deep_input`)."""
    from cinelens.samples.deep_input import deep_samples, point_depth

    z_far = far_depth_mm(camera, job.film)
    z_mm = np.minimum(point_depth(deep.z, deep.zback, deep.alpha) * k_mm, z_far)
    try:
        pad = border_px(z_mm, camera, job.film) if len(z_mm) else 0
        buf = deep_samples(
            deep, mm_per_unit=k_mm, far_mm=z_far, border_px=pad, device=job.device, source=path
        )
        buf.validate(path)
    except (SampleError, LensError) as err:  # depths out of range: say when their unit was assumed
        if ASSUMED_UNIT not in unit_text:
            raise
        raise type(err)(f"{err} (depth read as mm: {ASSUMED_UNIT}; --depth-units to set it)") from None
    buf.metadata["far_depth_mm"] = z_far
    return buf


def _lens_from(job: FocusJob, meta: dict, camera, source: str) -> tuple[Lens, dict]:
    """The lens: each value from the job, else the USD camera, else the file; every missing one at once."""
    lens_meta = meta.get("lens") if isinstance(meta.get("lens"), dict) else {}
    given = {
        "focal_length_mm": job.focal_length_mm,
        "f_number": job.f_number,
        "focus_distance_mm": job.focus_distance_mm,
    }
    flags = {"focal_length_mm": "--focal-length", "f_number": "--f-stop", "focus_distance_mm": "--focus"}
    values, sources, missing = {}, {}, []
    for k, v in given.items():
        if v is not None:
            values[k], sources[k] = float(v), "option"
        elif camera is not None:
            values[k], sources[k] = float(getattr(camera.lens, k)), "camera"
        elif isinstance(lens_meta.get(k, meta.get(k)), int | float):
            values[k], sources[k] = float(lens_meta.get(k, meta.get(k))), "file"
        else:
            missing.append(flags[k])
    if missing:
        raise InputError(
            f"{source}: no lens values in the file's header for {', '.join(missing)}: give "
            f"{'them' if len(missing) > 1 else 'it'}, or --camera SHOT.usda[:/path/to/Camera]"
        )
    F, n, U = values["focal_length_mm"], values["f_number"], values["focus_distance_mm"]
    lens = Lens(F, n, U, camera.lens.aperture) if camera is not None else Lens(F, n, U)
    return lens, sources


def _gate_from(job: FocusJob, meta: dict, camera, width: int, height: int):
    """(gate width, height, offsets mm, where it came from): --gate, the camera, the file, else 36 mm wide.

    The camera's gate is used whole where its aspect is the image's (within 1%), else its width
    with the height from the image's aspect; the file's (a cinelens frame's) only where it fits.
    """
    if job.gate is not None:
        gw, gh = parse_gate(job.gate, width, height)
        return gw, gh, (0.0, 0.0), "option"
    if camera is not None:
        fb = camera.filmback
        gw = float(fb.width_mm)
        fits = abs((fb.width_mm / fb.height_mm) / (width / height) - 1) <= 0.01
        return gw, float(fb.height_mm) if fits else gw * height / width, (0.0, 0.0), "camera"
    cam_meta = meta.get("camera") if isinstance(meta.get("camera"), dict) else {}
    for gate, off in ((cam_meta.get("filmback_mm"), cam_meta.get("offset_mm")), (meta.get("gate_mm"), None)):
        if isinstance(gate, list) and len(gate) == 2:
            gw, gh = (float(v) for v in gate)
            if gw > 0 and gh > 0 and abs((gw / gh) / (width / height) - 1) <= 0.01:
                return gw, gh, tuple(float(v) for v in (off or (0.0, 0.0))), "file"
    return DEFAULT_GATE_WIDTH_MM, DEFAULT_GATE_WIDTH_MM * height / width, (0.0, 0.0), "default"


def _unit_from(job: FocusJob, parts: list[ExrPart], choice: ChannelChoice, shot) -> tuple[float, str]:
    """(mm per depth unit, how it reads in the line): --depth-units, the file, the camera's stage, else mm."""
    if job.depth_units is not None:
        return DEPTH_UNITS_MM[job.depth_units], job.depth_units
    said = depth_unit(parts, choice.depth)
    if said is not None:
        return said[0], f"{said[1]} ({said[2]})"
    if shot is not None:
        k = float(shot.mm_per_unit)
        names = [n for n, v in DEPTH_UNITS_MM.items() if abs(v / k - 1) < 1e-9]
        return k, f"{names[0] if names else f'{k:g} mm units'} (the camera's scene units)"
    return 1.0, f"mm ({ASSUMED_UNIT}; --depth-units to set it)"


def _read_flat(path: str, job: FocusJob, shot) -> _Flat:
    """Every part of a flat file; the colour, depth (to mm) and motion planes the job asks for."""
    parts = read_exr_parts(path)
    choice = detect_channels(
        parts,
        rgb=job.rgb_channels,
        depth=job.depth_channel,
        motion=job.motion_channels,
        source=path,
        names=("--rgb-channels", "--depth-channel", "--motion-channels"),
    )
    k_mm, unit_text = _unit_from(job, parts, choice, shot)

    def plane(ref):
        img = parts[ref.part].image
        return img.pixels[..., img.channels.index(ref.name)]

    rgb = np.stack([plane(r) for r in choice.rgb], axis=-1)
    z_mm = plane(choice.depth).astype(np.float64) * k_mm
    mv = None
    if choice.motion is not None:
        mv = np.stack([plane(r) for r in choice.motion], axis=-1) * np.float32(job.motion_scale)
    alpha = plane(choice.alpha) if choice.alpha is not None else None
    return _Flat(rgb, z_mm, mv, dict(parts[0].image.metadata), choice, unit_text, alpha)


def _flat_samples(flat: _Flat, path: str, job: FocusJob, lens: Lens, filmback: Filmback):
    """The flat image as samples: the one place :func:`samples_from_image` is called."""
    # >>> samples_from_image: a flat image (RGB(A), depth mm, motion px) -> samples: one per pixel, two for
    # a mixed silhouette pixel, extended beyond the border by the largest CoC (the lens and gate).
    return samples_from_image(
        flat.rgb,
        flat.depth_mm,
        alpha=flat.alpha,
        motion_px=flat.motion_px,
        camera=Camera(lens, filmback),
        film=job.film,
        source=path,
        depth_channel=flat.choice.depth.name,
        alpha_channel=flat.choice.alpha.name if flat.choice.alpha is not None else "A",
        focal_length_mm=lens.focal_length_mm,
        device=job.device,
    )
    # <<< samples_from_image


def focus_file(
    input_path: str | Path,
    output_path: str | Path,
    job: FocusJob,
    *,
    frame: float | None = None,
    extra_metadata: dict | None = None,
    preview_path: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    deep_path: str | Path | None = None,
) -> FrameOutcome:
    """Refocus one file and write ``output_path`` (EXR: R, G, B, A + metadata) and its PNG preview.

    Parameters
    ----------
    input_path, output_path : path
    job : FocusJob
    frame : float, optional
        The USD time code of the camera's lens (a sequence's frame number); default the file's
        ``cinelens:frame``, else the number its name ends with (``beauty.1005.exr``), else the
        shot's first frame.
    extra_metadata : dict, optional
        Added to the output's metadata (the sequence's resume key).
    preview_path : path, optional
        The PNG preview (default: the output with ``.png``), when ``job.preview``.
    progress : callable, optional
        ``progress(stage)`` as each stage (read, focus, write) starts.
    deep_path : path, optional
        Also write the layered composite's layers as a deep EXR there (``job.mode`` "layered";
        :mod:`cinelens.image.deep_out`), before the flat output.

    Returns
    -------
    FrameOutcome
        ``status`` "done"; ``line`` the one-line description of the channels chosen (empty for a
        samples file).

    Raises
    ------
    CinelensError
        One line naming the file and what is wrong (every missing lens value at once).
    """
    t0 = time.perf_counter()
    clock = {"t": t0, "stage": ""}
    out = FrameOutcome(float(frame) if frame is not None else 0.0, "done")

    def stage(name: str) -> None:
        now = time.perf_counter()
        if clock["stage"]:
            out.seconds[clock["stage"]] = round(now - clock["t"], 4)
        clock.update(t=now, stage=name)
        if progress and name:
            progress(name)

    path = str(input_path)
    if deep_path is not None and job.mode != "layered":
        raise OptionError("--deep-out", str(deep_path), "--mode layered (paper mode has no layers)")
    if not Path(path).is_file():
        raise ImageReadError(f"{path}: no such file")
    stage("read")
    shot = usd_camera(job.camera, job.camera_prim) if job.camera else None
    flat, deep_buf, deep = None, None, None
    kind = _deep_kind(path)
    if kind == "samples":
        from cinelens.samples.deepexr import read_deep_exr

        deep_buf = read_deep_exr(path, device=job.device)
        meta_in, width, height = dict(deep_buf.metadata), deep_buf.width_px, deep_buf.height_px
    elif kind == "standard":  # any renderer's deep EXR
        from cinelens.samples.deep_input import read_deep_image

        deep = read_deep_image(path, rgb=job.rgb_channels, depth=job.depth_channel)
        meta_in, width, height = dict(deep.metadata), deep.width, deep.height
        k_mm, deep_unit = _unit_from(job, deep.parts, deep.choice, shot)
        back = f" and back {deep.zback_channel}" if deep.zback_channel else ""
        out.line = "using deep " + deep.choice.describe(deep_unit) + back
    else:
        flat = _read_flat(path, job, shot)
        meta_in, (height, width) = flat.metadata, flat.rgb.shape[:2]
        out.line = "using " + flat.choice.describe(flat.unit_text)
    camera = None
    if shot is not None:
        t = frame
        if t is None and isinstance(meta_in.get("frame"), int | float):
            t = meta_in["frame"]
        if t is None:
            t = frame_in_name(path)
        if t is None:
            t = shot.start
        camera = shot.camera_at(float(t)).camera
        out.frame = float(t)
    elif frame is None and isinstance(meta_in.get("frame"), int | float):
        out.frame = float(meta_in["frame"])
    lens, lens_sources = _lens_from(job, meta_in, camera, path)
    gw, gh, off, gate_source = _gate_from(job, meta_in, camera, width, height)
    buf = deep_buf
    if deep is not None:
        buf = _deep_samples(
            deep, k_mm, deep_unit, path, job, Camera(lens, Filmback(gw, gh, width, height, *off))
        )
    if flat is not None:
        try:
            buf = _flat_samples(flat, path, job, lens, Filmback(gw, gh, width, height, off[0], off[1]))
        except (SampleError, LensError) as err:  # depths out of range: say when their unit was assumed
            if ASSUMED_UNIT not in flat.unit_text:
                raise
            raise type(err)(f"{err} (depth read as mm: {ASSUMED_UNIT}; --depth-units to set it)") from None
    cam_meta = meta_in.get("camera") if isinstance(meta_in.get("camera"), dict) else {}
    if flat is None and "shutter" in cam_meta:
        shutter = Shutter(*(float(v) for v in cam_meta["shutter"]))
    else:
        shutter = Shutter(*buf.shutter) if buf.shutter[1] > buf.shutter[0] else Shutter()
    cam = Camera(lens, Filmback(gw, gh, width, height, off[0], off[1]), shutter)
    stage("focus")
    reused = BANK_STATS["reused"]
    try:
        res = job.processor()(buf, cam, layers=deep_path is not None)
    except BudgetError as err:  # the PSF bank's estimate: name what shaped it
        raise _located(err, job, path, lens_sources) from None
    rgba = res.image[0].permute(1, 2, 0).cpu().numpy()
    if not np.isfinite(rgba).all():  # finite input whose sums overflow float32: refuse, write nothing
        peak = float(buf.rgb.abs().max()) if len(buf) else 0.0
        raise SampleError(
            f"{path}: the result overflows float32 (the brightest colour value is {peak:g}); "
            "expected colour values below about 1e30"
        )
    stage("write")
    meta = dict(res.metadata, source=path)
    meta["lens_source"] = {**lens_sources, "gate": gate_source}
    if camera is not None:
        meta["camera"] = f"{job.camera}:{shot.camera_path}"
        meta["frame"] = out.frame
    elif "frame" in meta_in:
        meta["frame"] = meta_in["frame"]
    if flat is not None:
        ch = flat.choice
        meta["channels"] = {
            "rgb": [c.name for c in ch.rgb],
            "depth": ch.depth.name,
            "depth_part": ch.depth.part,
            "depth_units": flat.unit_text.split(" ")[0],
        }
    if deep is not None:
        meta["channels"] = dict(buf.metadata["deep_input"]["channels"], depth_units=deep_unit.split(" ")[0])
        meta["deep_input"] = {k: v for k, v in buf.metadata["deep_input"].items() if k != "channels"}
    meta.update(extra_metadata or {})
    output = Path(output_path)
    deep_info = None
    if deep_path is not None:  # first: a deep file that cannot be written leaves no flat one either
        from cinelens.focus.deep_layers import deep_layers
        from cinelens.image.deep_out import write_deep_layers

        layers = deep_layers(res.layers or [], width, height)
        write_deep_layers(deep_path, layers, meta)
        deep_info = {"samples": len(layers), "layers": len(res.layers or [])}
    write_exr(output, {"R,G,B,A": rgba}, meta)  # atomic: the file appears whole or not at all
    out.paths["exr"] = str(output)
    if deep_path is not None:
        out.paths["deep"] = str(deep_path)
    if job.preview:
        pv = Path(preview_path) if preview_path else output.with_suffix(".png")
        pv.parent.mkdir(parents=True, exist_ok=True)  # like every output folder
        write_png(pv, rgba[..., :3], exposure=job.exposure)
        out.paths["png"] = str(pv)
    stage("")
    out.summary = {
        "width": width,
        "height": height,
        "focal_length_mm": float(lens.focal_length_mm),
        "f_number": float(lens.f_number),
        "focus_distance_mm": float(lens.focus_distance_mm),
        "gate_mm": [float(gw), float(gh)],
        "lens_source": meta["lens_source"],
        "channels": meta.get("channels"),
        "psf_tables": len(res.bank.tables),
        "bank_reused": BANK_STATS["reused"] > reused,
        **({"deep": deep_info} if deep_info is not None else {}),
        "seconds": round(time.perf_counter() - t0, 4),
    }
    return out


_NAME_FRAME = re.compile(r"(?:^|[._-])(-?\d+)\.[A-Za-z]+\Z")


def frame_in_name(path: str | Path) -> int | None:
    """The frame number a file name ends with: ``beauty.1005.exr`` -> 1005 (``_1005``, ``-1005`` too)."""
    m = _NAME_FRAME.search(Path(path).name)
    return int(m.group(1)) if m else None


def _located(err: BudgetError, job: FocusJob, path: str, sources: dict) -> BudgetError:
    if err.where.startswith("raster "):
        return err.at(f"--subpixel {job.subpixel}" if job.subpixel > 1 else path)
    if err.where == "motion paths":
        moving = (
            f"--motion-channels {','.join(job.motion_channels)}"
            if job.motion_channels
            else f"{path} (its motion)"
        )
        return err.at(
            moving + (f" with --motion-scale {job.motion_scale:g}" if job.motion_scale != 1 else "")
        )
    given = [f"{flag} {text}" for flag, text in job.given]
    if "camera" in sources.values():
        given.append(f"--camera {job.camera}")
    return err.at(", ".join(given) or f"{path} (its lens and depths)")


# ----------------------------------------------------------------------------------------------
# A sequence


def sequence_key(input_pattern: str, job: FocusJob) -> str:
    """A digest of cinelens's version, every pixel-changing option and the camera's USD layers."""
    h = hashlib.sha256(__version__.encode())
    h.update(json.dumps(job.pixel_key(), sort_keys=True, default=str).encode())
    if job.camera:
        from cinelens.shot.digest import shot_digest

        h.update(shot_digest(job.camera).encode())
    return h.hexdigest()[:32]


def frame_key(key: str, input_file: Path, frame: int) -> str:
    """The sequence key with this frame's number and its input file's size and modification time."""
    st = input_file.stat()
    return hashlib.sha256(f"{key}|{frame}|{st.st_size}|{st.st_mtime_ns}".encode()).hexdigest()[:32]


def frame_is_done(output: Path, key: str, preview: bool) -> bool:
    """True when ``output`` reads back whole, finite, with this frame's key (and its PNG exists)."""
    if not output.is_file() or (preview and not output.with_suffix(".png").is_file()):
        return False
    try:
        img = read_exr(output)
    except CinelensError:
        return False
    return img.metadata.get("focus_key") == key and bool(np.isfinite(img.pixels).all())


@dataclass(frozen=True)
class SequencePlan:
    """The frames of a sequence: those to process and those ``--resume`` skips (their keys agree)."""

    todo: list[int]
    skipped: list[int]
    key: str


def plan_sequence(
    input_pattern: FramePattern,
    output_pattern: FramePattern,
    job: FocusJob,
    frames: list[int] | None,
    *,
    resume: bool,
    overwrite: bool,
) -> SequencePlan:
    """Which frames to process: ``frames`` (``--frames``) or every input file on disk.

    Raises
    ------
    InputError
        No input frame; a named frame whose file is missing; output files that exist without
        ``--resume`` / ``--overwrite``; a ``--camera`` shot that cannot be read (ShotError).
    """
    if frames is None:
        frames = input_pattern.existing()
        if not frames:
            raise InputError(f"{input_pattern.text}: no file matches the pattern")
    else:
        missing = [f for f in frames if not input_pattern.path(f).is_file()]
        if missing:
            more = f" and {len(missing) - 1} other frame(s)" if len(missing) > 1 else ""
            raise ImageReadError(f"{input_pattern.path(missing[0])}: no such file (--frames){more}")
    if input_pattern.head == output_pattern.head and input_pattern.tail == output_pattern.tail:
        raise OptionError("-o/--output", output_pattern.text, "a pattern other than the input's")
    if job.camera:  # a shot that cannot be read is one line now, not one failure per frame
        usd_camera(job.camera, job.camera_prim)
    key = sequence_key(input_pattern.text, job)
    todo, skipped, existing = [], [], []
    for f in frames:
        out = output_pattern.path(f)
        if resume and frame_is_done(out, frame_key(key, input_pattern.path(f), f), job.preview):
            skipped.append(f)
            continue
        if out.exists() and not (resume or overwrite):
            existing.append(f)
        todo.append(f)
    if existing:
        raise InputError(
            f"{output_pattern.path(existing[0])} and {len(existing) - 1} other frame file(s) exist: pass "
            "--resume to keep finished frames or --overwrite to process them again"
        )
    return SequencePlan(todo, skipped, key)


def focus_frame(
    frame: int,
    patterns: tuple[str, str],
    job: FocusJob,
    key: str,
    progress: Callable[[float, str], None] | None = None,
) -> FrameOutcome:
    """One frame of a sequence (``farm.run_frames``'s function); never raises for a bad frame.

    Parameters
    ----------
    frame : int
        The frame number: in the file names, and the USD time code of the camera's lens.
    patterns : (str, str)
        The input and output patterns.
    job : FocusJob
    key : str
        :func:`sequence_key`; the frame's own key (:func:`frame_key`) goes into its metadata.
    progress : callable, optional
        ``progress(frame, stage)`` as each stage starts.

    Returns
    -------
    FrameOutcome
        "done", or "failed" with a one-line error (KeyboardInterrupt still propagates; no partial
        file is left, the writes being atomic).
    """
    src = FramePattern.parse(patterns[0]).path(frame)
    dst = FramePattern.parse(patterns[1]).path(frame)
    try:
        out = focus_file(
            src,
            dst,
            job,
            frame=frame,
            extra_metadata={"focus_key": frame_key(key, src, frame), "complete": 1},
            progress=(lambda s: progress(frame, s)) if progress else None,
        )
        out.frame = frame
        return out
    except KeyboardInterrupt:
        raise
    except CinelensError as e:
        return FrameOutcome(frame, "failed", {"exr": str(dst)}, " ".join(str(e).split()))
    except OSError as e:  # disk full, permissions: outside the library's own checks
        where = f"{e.filename}: " if e.filename else ""
        return FrameOutcome(frame, "failed", {"exr": str(dst)}, f"{where}{e.strerror or e}")
    except Exception as e:  # a bug: keep going with the other frames, say where its traceback is
        tb = traceback.extract_tb(e.__traceback__)[-1]
        log = write_crash_log(e, sys.argv[1:], where=f"{src}, frame {frame}")
        error = f"internal error {type(e).__name__}: {e} ({Path(tb.filename).name}:{tb.lineno})" + (
            f"; the traceback is in {log}" if log else ""
        )
        return FrameOutcome(frame, "failed", {"exr": str(dst)}, error, internal=True)
