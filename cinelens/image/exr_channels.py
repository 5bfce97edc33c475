"""Which channels of a renderer's EXR are the colour, alpha and depth, across every part of the file.

Renderers name their passes differently and may put them in different parts of a multi-part file:

* Blender 5 (multi-part, its default): ``ViewLayer.Combined.R,G,B,A`` in part 0,
  ``ViewLayer.Depth.Z`` in part 1, in metres, 1e10 where no geometry is seen; Blender's multilayer
  single-part files use the same names;
* Arnold, cinelens, the EXR standard: ``R,G,B,A`` and ``Z`` (scene units; cinelens says which in
  ``cinelens:depth_units`` and adds ``depth.mm``);
* RenderMan: ``R,G,B,A`` and ``z`` (scene units);
* Karma (husk): ``R,G,B,A`` or ``C.r,g,b``; ``depth`` or ``Pz`` (scene units);
* Nuke: ``R,G,B`` or ``rgba.*`` and ``depth.Z``.

A channel is found by its full name in any part, or by ``<part name>.<channel>`` where a writer keeps
the layer name only on the part. cinelens's own frame EXRs (``shot render``) hold the beauty *through
the lens* in ``R,G,B`` and the pin-hole image in ``pinhole.R,G,B``: the pin-hole image is the one to
refocus, and is chosen. The depth unit comes from the file where it says (a ``cinelens:depth_units``
attribute, as cinelens writes its ``Z`` in the shot's scene units; ``depth.mm``; Blender's metres);
:func:`depth_unit` returns ``None`` where the file does not say (the caller then uses a camera's scene
units or its own default).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from cinelens.errors import SampleError
from cinelens.image.depth_units import DEPTH_UNITS_MM
from cinelens.image.io import ExrPart

#: Names of colour layers, most wanted first ("" is plain ``R,G,B``); ``*.Combined`` is Blender's.
_COLOUR_LAYERS = ("", "rgba", "rgb", "C", "Ci", "beauty", "Beauty", "color", "Combined")
#: Single depth channels, most wanted first (a ``<view layer>.Depth.Z`` beside the colour comes first).
_DEPTH_NAMES = ("Z", "z", "depth.Z", "depth.z", "Depth.Z", "depth", "Depth", "Pz", "zdepth.Z", "Zdepth")


@dataclass(frozen=True)
class ChannelRef:
    """One channel of a file: the part it is in (index, name) and its name there."""

    part: int
    part_name: str
    name: str


@dataclass(frozen=True)
class ChannelChoice:
    """The channels used as colour, alpha, depth and (optionally) motion, and how each was chosen.

    Attributes
    ----------
    rgb : tuple of three ChannelRef
    alpha : ChannelRef or None
        The colour layer's own alpha, when it has one.
    depth : ChannelRef
    motion : tuple of two ChannelRef, or None
    auto : frozenset of str
        Which of ``"rgb"``, ``"depth"`` were detected (the others were named by the caller).
    """

    rgb: tuple[ChannelRef, ChannelRef, ChannelRef]
    alpha: ChannelRef | None
    depth: ChannelRef
    motion: tuple[ChannelRef, ChannelRef] | None = None
    auto: frozenset[str] = frozenset()

    def describe(self, unit_text: str) -> str:
        """``RGB ViewLayer.Combined.R,G,B and depth ViewLayer.Depth.Z (part 1) in m``."""
        layer, _, _ = self.rgb[0].name.rpartition(".")
        comps = ",".join(c.name.rpartition(".")[2] for c in self.rgb)
        rgb = (
            f"{layer}.{comps}"
            if layer and all(c.name.startswith(layer + ".") for c in self.rgb)
            else (",".join(c.name for c in self.rgb))
        )
        depth = f"{self.depth.name}{_part_text(self.depth)}"
        return f"RGB {rgb}{_part_text(self.rgb[0])} and depth {depth} in {unit_text}"


def _part_text(ref: ChannelRef) -> str:
    return f" (part {ref.part})" if ref.part else ""


def all_channels(parts: Sequence[ExrPart]) -> list[str]:
    """Every channel name of every part, in file order."""
    return [c for p in parts for c in p.channels]


def find_channel(parts: Sequence[ExrPart], name: str) -> ChannelRef | None:
    """The channel called ``name`` in the first part that has it (or ``<part name>.<channel>``)."""
    for p in parts:
        if name in p.channels:
            return ChannelRef(p.index, p.name, name)
    for p in parts:
        if p.name and name.startswith(p.name + "."):
            short = name[len(p.name) + 1 :]
            if short in p.channels:
                return ChannelRef(p.index, p.name, short)
    return None


def _qualified(part: ExrPart, channel: str) -> str:
    """A channel's layer-qualified name: a part-only layer name is put in front (Nuke-style parts)."""
    if part.name and "." not in channel and part.index > 0:
        return f"{part.name}.{channel}"
    return channel


def _colour_layers(parts: Sequence[ExrPart]) -> list[tuple[str, tuple[ChannelRef, ...], ChannelRef | None]]:
    """Every layer with R, G and B (or r, g, b) components: (layer name, the three refs, its alpha)."""
    out = []
    for p in parts:
        layers: dict[str, dict[str, str]] = {}
        for c in p.channels:
            q = _qualified(p, c)
            layer, _, comp = q.rpartition(".")
            layers.setdefault(layer, {})[comp] = c
        for layer, comps in layers.items():
            for r, g, b, a in (("R", "G", "B", "A"), ("r", "g", "b", "a")):
                if r in comps and g in comps and b in comps:
                    refs = tuple(ChannelRef(p.index, p.name, comps[k]) for k in (r, g, b))
                    alpha = ChannelRef(p.index, p.name, comps[a]) if a in comps else None
                    out.append((layer, refs, alpha))
                    break
    return out


def _is_cinelens_frame(parts: Sequence[ExrPart]) -> bool:
    """A frame EXR cinelens wrote (``shot render`` / ``trace``): its header carries the lens."""
    meta = parts[0].image.metadata
    return "focal_length_mm" in meta or isinstance(meta.get("lens"), dict) or "render_key" in meta


def detect_channels(
    parts: Sequence[ExrPart],
    *,
    rgb: Sequence[str] | None = None,
    depth: str | None = None,
    motion: Sequence[str] | None = None,
    source: str = "image",
    names: tuple[str, str, str] = ("rgb_channels", "depth_channel", "motion_channels"),
) -> ChannelChoice:
    """Choose the colour, alpha, depth and motion channels of a (multi-part) image.

    Parameters
    ----------
    parts : sequence of ExrPart
        :func:`~cinelens.image.io.read_exr_parts`'s parts.
    rgb, depth, motion : optional
        Channel names given by the caller (three, one, two): used as they are, across all parts.
        Where not given, colour and depth are detected (see the module's table); motion is only
        ever used when named.
    source : str
        The file, named in errors.
    names : tuple of str
        What the caller calls the three choices in errors (the CLI passes its flags).

    Raises
    ------
    SampleError
        A named channel that is in no part, or no colour / depth found: the message lists the
        channels of every part.
    """
    present = ", ".join(all_channels(parts))
    auto = set()

    def named(name: str, what: str) -> ChannelRef:
        ref = find_channel(parts, name)
        if ref is None:
            raise SampleError(f"{source}: no channel {name!r} ({what}); the image has: {present}")
        return ref

    if rgb is not None:
        refs = tuple(named(n, names[0]) for n in rgb)
        layer = refs[0].name.rpartition(".")[0]
        alpha = find_channel(parts, f"{layer}.A" if layer else "A")
        colour_layer = layer
    else:
        auto.add("rgb")
        colour_layer, refs, alpha = _auto_colour(parts, source, present, names[0])
    if depth is not None:
        z = named(depth, names[1])
    else:
        auto.add("depth")
        z = _auto_depth(parts, colour_layer, source, present, names[1])
    mv = tuple(named(n, names[2]) for n in motion) if motion is not None else None
    return ChannelChoice(refs, alpha, z, mv, frozenset(auto))  # type: ignore[arg-type]


def _auto_colour(parts, source, present, option):
    layers = _colour_layers(parts)
    if not layers:
        raise SampleError(
            f"{source}: no colour channels found (R, G, B in a layer); name them with {option}; "
            f"the image has: {present}"
        )
    if _is_cinelens_frame(parts):
        for layer, refs, _ in layers:
            if layer == "pinhole":  # the beauty in R,G,B is already through the lens
                return layer, refs, None
    for want in _COLOUR_LAYERS:
        for layer, refs, alpha in layers:
            short = layer.rpartition(".")[2]
            if layer == want or (want == "Combined" and short == "Combined"):
                return layer, refs, alpha
    if len(layers) == 1:
        return layers[0]
    raise SampleError(
        f"{source}: several colour layers ({', '.join(lay for lay, _, _ in layers)}) and none of the "
        f"usual names; choose one with {option}"
    )


def _auto_depth(parts, colour_layer, source, present, option):
    view_layer = colour_layer.rpartition(".")[0] if colour_layer.endswith("Combined") else ""
    wanted = ([f"{view_layer}.Depth.Z"] if view_layer else []) + list(_DEPTH_NAMES)
    for name in wanted:
        ref = find_channel(parts, name)
        if ref is not None:
            return ref
    for p in parts:  # any Blender view layer's depth
        for c in p.channels:
            if c.endswith(".Depth.Z"):
                return ChannelRef(p.index, p.name, c)
    raise SampleError(
        f"{source}: no depth channel found (looked for {', '.join(wanted[:6])}, ...); name it with "
        f"{option}; the image has: {present}"
    )


def _unit_mm(text: object) -> tuple[float, str] | None:
    """``"cm"`` -> (10, "cm"); ``"2.5 mm"`` (a unit without a name) -> (2.5, "2.5 mm"); else None."""
    if not isinstance(text, str):
        return None
    t = text.strip()
    if t in DEPTH_UNITS_MM:
        return DEPTH_UNITS_MM[t], t
    if t.endswith(" mm"):
        try:
            v = float(t[:-3])
        except ValueError:
            return None
        if math.isfinite(v) and v > 0:
            return v, t
    return None


def depth_unit(parts: Sequence[ExrPart], depth: ChannelRef) -> tuple[float, str, str] | None:
    """What the file says of its depth unit: ``(mm per unit, unit name, why)``, or None.

    In this order: a channel named ``*.mm`` (cinelens's ``depth.mm``) is millimetres; ``Z`` with a
    ``cinelens:depth_units`` attribute (``mm``, ``cm``, ``m``, ``in``, ``ft`` or ``"<n> mm"``, as
    cinelens writes the shot's scene unit) on its part or part 0 is in that unit; the ``Z`` of
    cinelens frames written before that attribute is mm; Blender's files (``*.Depth.Z``, or a
    ``Software`` / ``BlenderMultiChannel`` header naming Blender) are in metres.
    """
    qualified = f"{depth.part_name}.{depth.name}" if depth.part_name and "." not in depth.name else depth.name
    if qualified.endswith(".mm"):
        return 1.0, "mm", "the channel's name"
    metas = [parts[depth.part].image.metadata, parts[0].image.metadata]
    if depth.name in ("Z", "z", "depth", "Depth") or qualified.endswith(".Z"):
        for meta in metas:
            said = _unit_mm(meta.get("depth_units"))
            if said is not None:
                return said[0], said[1], "the file's cinelens:depth_units"
    if _is_cinelens_frame(parts) and depth.name == "Z":
        return 1.0, "mm", "a cinelens frame"
    blender = qualified.endswith(".Depth.Z") or any(
        "blender" in str(m.get("header:Software", "")).lower() or "header:BlenderMultiChannel" in m
        for m in metas
    )
    if blender:
        return 1000.0, "m", "Blender writes metres"
    return None
