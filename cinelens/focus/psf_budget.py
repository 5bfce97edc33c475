"""What a PSF bank will cost, known before it is built: its depths, table sides and build memory.

Every extent is checked against :data:`cinelens.budget.MAX_EXTENT_PX` and the memory against the work
budget before anything large is allocated (:func:`estimate_psf_bank`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cinelens.budget import MAX_EXTENT_PX, check_count, check_extent, check_memory, format_number
from cinelens.camera import Filmback, Lens
from cinelens.focus.depth_spacing import depth_nodes, node_count
from cinelens.focus.psf_models import PSF_MODELS
from cinelens.optics.thin_lens import Film

#: Most tables a bank may hold (a bank that needs more is refused before its depths are listed).
MAX_TABLES = 1_000_000


@dataclass(frozen=True)
class BankEstimate:
    """What a bank will cost, known before it is built (:func:`estimate_psf_bank`)."""

    depths_mm: np.ndarray
    table_sides_px: np.ndarray
    #: Memory to build the bank (and hold it with one tile's FFTs), bytes.
    bytes: int
    #: Memory to hold the bank once built (read from the disk cache) with one tile's FFTs, bytes.
    load_bytes: int = 0

    def check(self, where: str, built: bool = False) -> None:
        """:class:`~cinelens.budget.BudgetError` when the bank would need more than the memory budget: to
        build it, or with ``built`` (it is on disk) to hold it."""
        what = f"the {format_number(len(self.depths_mm))} PSF tables and their FFTs"
        check_memory(where, what, self.load_bytes if built else self.bytes)


def estimate_psf_bank(
    lens: Lens,
    filmback: Filmback,
    depth_min_mm: float,
    depth_max_mm: float,
    *,
    model: str,
    film: Film,
    wavelengths: np.ndarray,
    channels: int,
    offsets: int,
    spacing: str,
    max_step_px: float,
    uniform_step_mm: float,
    energy_tol: float,
    relative_step: float = 0.0,
    max_radius_px: float,
    where: str = "psf bank",
    memory: bool = True,
) -> BankEstimate:
    """The depths, table sides and build memory of a bank; :class:`~cinelens.budget.BudgetError` first
    when a CoC, an Airy pattern or a table would be over :data:`~cinelens.budget.MAX_EXTENT_PX` across,
    or the bank would hold more than :data:`MAX_TABLES` tables.

    The memory is the build's peak (per entry of every table the float64 model tables, one per
    wavelength, and where they are mixed into channels the float32 bank; see :func:`_build_bytes`) plus
    the accumulation's FFTs of the largest table over one output tile. Nothing large is allocated here.
    Without ``memory`` the memory is estimated, not checked (:meth:`BankEstimate.check`: a bank already on
    disk needs only its float32 tables).
    """
    zmin, zmax = float(depth_min_mm), float(depth_max_mm)
    g = int(offsets)
    wl = np.asarray(wavelengths, dtype=np.float64)

    def radius_px(z):
        return lens.coc_radius_px(z, filmback, film)

    with np.errstate(all="ignore"):
        airy = (
            None if lens.is_pinhole else _check_blur(lens, filmback, film, zmin, zmax, wl, radius_px, where)
        )
        count = node_count(lens, zmin, zmax, radius_px, spacing, max_step_px, uniform_step_mm, relative_step)
        check_count(where, "the PSF tables", count, MAX_TABLES)
        depths = depth_nodes(
            lens,
            zmin,
            zmax,
            radius_px,
            spacing=spacing,
            max_step_px=max_step_px,
            uniform_step_mm=uniform_step_mm,
            relative_step=relative_step,
        )
        sides = _table_sides(lens, model, depths, radius_px, airy, energy_tol, max_radius_px)
        check_extent(where, "the PSF tables", float(np.max(sides)), MAX_EXTENT_PX)
        nbytes = _build_bytes(sides, len(wl), int(channels), g, filmback)
        held = _held_bytes(sides, int(channels), g, filmback)
    est = BankEstimate(depths, sides.astype(np.int64), int(nbytes), int(held))
    if memory:
        est.check(where)
    return est


def _check_blur(lens, filmback, film, zmin, zmax, wl, radius_px, where) -> float:
    """:class:`~cinelens.budget.BudgetError` when the largest CoC of depths ``zmin``..``zmax`` (mm) or the
    Airy pattern of the longest of ``wl`` (L,) nm would be over the extent budget across; else the Airy
    radius, px (the same at every depth). ``radius_px(z)``: the CoC radius of depths z (mm), px."""
    ends = np.array([zmin, zmax])
    coc = np.asarray(radius_px(ends), dtype=np.float64)
    k = int(np.argmax(np.where(np.isfinite(coc), coc, np.inf)))
    check_extent(f"{where} (depth {zmin:g}..{zmax:g} mm)", "the CoC", 2.0 * float(coc[k]))
    airy = lens.airy_radius_px(filmback, film, float(np.max(wl)))  # the same at every depth
    check_extent(where, "the Airy pattern", 2.0 * airy)
    return airy


def _table_sides(lens, model, depths, radius_px, airy, energy_tol, max_radius_px) -> np.ndarray:
    """Side S of each depth's table, (K,) float64 px (odd integers; 1 through a pinhole): twice the
    model's radius bound for CoC radii ``radius_px(depths)`` and Airy radius ``airy`` (px), rounded up,
    plus one."""
    if lens.is_pinhole:
        return np.ones(depths.shape)
    r = np.asarray(radius_px(depths), dtype=np.float64)
    bound = PSF_MODELS[model].table_radius_bound_px(
        r, airy, energy_tol=energy_tol, max_radius_px=max_radius_px
    )
    return 2.0 * np.ceil(np.asarray(bound, dtype=np.float64)) + 1.0


def _tile_fft_bytes(sides: np.ndarray, channels: int, g: int, filmback: Filmback) -> float:
    """The accumulation's FFT of the largest table over one output tile (at most 1024 px a side), bytes:
    the table's and its support's spectra (2 C G² planes) and six input / output planes per channel."""
    s_max = float(np.max(sides))
    tile_h, tile_w = min(1024, int(filmback.height_px)), min(1024, int(filmback.width_px))
    planes = 2 * channels * g * g + 12 * channels
    return 8.0 * (s_max + tile_h) * (s_max + tile_w) * planes


def _held_bytes(sides: np.ndarray, channels: int, g: int, filmback: Filmback) -> float:
    """The bank held (float32 tables of sides ``sides`` (K,) px, ``channels`` channels, ``g`` offsets per
    axis) and one tile's FFTs, bytes."""
    return float(np.sum(sides * sides)) * g * g * 4 * channels + _tile_fft_bytes(sides, channels, g, filmback)


def _build_bytes(sides: np.ndarray, n_wl: int, channels: int, g: int, filmback: Filmback) -> float:
    """The build's peak memory, bytes, for tables of sides ``sides`` (K,) px, ``n_wl`` wavelengths,
    ``channels`` channels and ``g`` offsets per axis (what it counts: :func:`estimate_psf_bank`)."""
    # The model's float64 tables of every wavelength are made together; each depth's are let go as its
    # float32 table is kept (:func:`~.psf_tables.tabulate`), which takes less room than they held: the
    # float64 model tables, and where wavelengths are mixed into channels, one depth's float64 mix and
    # its float32 tables beside them (bounded by their entries' 4 C bytes each, counted for all).
    mixed = n_wl > 1 or channels > 1  # one wavelength into one channel is not copied
    per_entry = 8 * n_wl + (4 * channels if mixed else 0)
    return float(np.sum(sides * sides)) * g * g * per_entry + _tile_fft_bytes(sides, channels, g, filmback)
