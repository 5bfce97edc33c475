"""PSF banks: pixel tables at the depths of a frame, for the accumulation (P&C 1981, §3.2).

For each depth of a bank, and each sub-pixel offset of a point sample, a table holds the energy the
sample's PSF puts into each pixel around it — the integral of eq. (21) (the tables of one model,
:mod:`cinelens.focus.psf_models`). Tables are normalised to sum to 1; the paper's 1/z^2 attenuation
(eq. (20)) is kept out of them (:meth:`PsfBank.attenuation`). The depths are spaced so that neighbouring
tables' CoC radii stay close (:mod:`cinelens.focus.depth_spacing`), its cost is known before it is built
(:mod:`cinelens.focus.psf_budget`), the tables come from :mod:`cinelens.focus.psf_tables`, and a built
bank is kept in the disk cache (:mod:`cinelens.cache`) keyed by every parameter of the build.

Reuse across nearly equal lenses. A table is a function of the sample's signed CoC radius s (eq. (8) / 2,
negative in front of the focus plane) and, for the Lommel model, of the diffraction scale v (eqs. (16),
(18)) — not of the lens's focal length or focus distance as such. Another lens of the same family
(model, film, iris, gate, raster, wavelengths, offsets and tolerances equal) can therefore use an
existing bank's tables:

* ``reuse="off"`` (default): no reuse: a frame's tables are a fresh build's (or the disk cache's copy of
  one), whatever a cache or an earlier frame holds, so a render farm's frames equal a serial render's.
* ``reuse="near"`` (:func:`~cinelens.focus.psf_reuse.near_bank`): the new lens's own depths, each given
  an existing table whose radius is within :data:`REUSE_TOL_PX` of the radius the new lens has there;
  the whole bank or nothing. The output is a fresh bank's up to that radius error.
* ``reuse="reindex"`` (:func:`~cinelens.focus.psf_reuse.reindexed_bank`): each existing table moved to
  the depth where the new lens gives it the same radius, ``z = 1 / (1/U - s / c)`` from ``s = c (1/U - 1/z)``,
  ``c = (d / 2) D / pitch``; only the radii the old bank lacks are built. The nodes differ from a fresh
  bank's, so the output differs by up to the bank's own interpolation error and depends on which bank
  was there first.

A Lommel table is reused only while its diffraction pattern would move by at most :data:`REUSE_TOL_PX`
(in practice: the same f-number, wavelengths and pixel pitch on the fixed-field-of-view film, where v
does not depend on the focus or the focal length); the geometric models (disk, Gaussian, polygon) across
any lens.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np
import torch

from cinelens.cache import EntryFolder, default_cache_dir
from cinelens.cache_limit import PSF_CACHE_VERSION, PSF_VERSION_TAG
from cinelens.camera import Filmback, Lens
from cinelens.errors import InputError, OptionError, check_choice
from cinelens.focus.depth_spacing import RELATIVE_FROM_PX, RELATIVE_STEP, SPACINGS
from cinelens.focus.psf_budget import estimate_psf_bank
from cinelens.focus.psf_models import PSF_MODELS
from cinelens.focus.psf_reuse import (
    REUSABLE_MODELS,
    REUSE_TOL_PX,
    bank_family,
    near_bank,
    reindexed_bank,
    sidecar,
)
from cinelens.focus.psf_tables import (
    DEFAULT_ENERGY_TOL,
    DEFAULT_MAX_RADIUS_PX,
    DEFAULT_RADIAL_STEP_PX,
    psf_table,
    tabulate,
)
from cinelens.focus.tables import floored
from cinelens.optics.diffraction import chromatic_channels
from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS, Film

#: Importable from here as before (the table builder, the reuse tolerance and the cache folder have their
#: own modules).
__all__ = [
    "CACHE_VERSION",
    "DEFAULT_ENERGY_TOL",
    "DEFAULT_MAX_RADIUS_PX",
    "DEFAULT_RADIAL_STEP_PX",
    "REUSE_MODES",
    "REUSE_TOL_PX",
    "PsfBank",
    "build_psf_bank",
    "default_cache_dir",
    "psf_table",
]

#: The banks' format version (:data:`cinelens.cache_limit.PSF_CACHE_VERSION`: bump it there).
CACHE_VERSION = PSF_CACHE_VERSION
#: How to reuse the tables of a nearly equal lens (module docstring).
REUSE_MODES = ("near", "reindex", "off")


@dataclass(frozen=True)
class PsfBank:
    """PSF tables at a set of depths (see docs/psf.md and the PSF contract).

    Attributes
    ----------
    depths_mm : (K,) float64 tensor, strictly ascending
    coc_radius_px : (K,) float64 tensor: geometric CoC radius (eq. (8) / 2) at each depth, px
    offsets : (G,) float64 tensor: sub-pixel offsets per axis, ``offsets[g] = (g + 1/2) / G`` (cell centres)
    tables : list of K float32 tensors (C, G, G, S_k, S_k), S_k odd; ``tables[k][c, iy, ix]`` is
        the PSF for a sample at ``(j + offsets[ix], i + offsets[iy])`` in pixel (i, j); entry
        ``(S_k // 2, S_k // 2)`` is that pixel. Each sums to 1.
    model, film : str
    params : dict — every parameter of the build (JSON-able); ``params["cache_key"]``.
    """

    depths_mm: torch.Tensor
    coc_radius_px: torch.Tensor
    offsets: torch.Tensor
    tables: list[torch.Tensor]
    model: str
    film: str
    params: dict = field(default_factory=dict)

    @property
    def channels(self) -> int:
        return int(self.tables[0].shape[0])

    @property
    def sizes(self) -> list[int]:
        """S_k for each table."""
        return [int(t.shape[-1]) for t in self.tables]

    def lookup(self, depth_mm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(k0, t): weight (1 - t) on table k0 and t on table k0 + 1 (P&C 1981 §3.2's linear
        interpolation between the two nearest tables); clamped at both ends. k0 is in
        [0, K - 2] (K >= 2 always), t in [0, 1]."""
        d = torch.as_tensor(depth_mm, dtype=torch.float64)
        depths = self.depths_mm.to(d.device)
        k = depths.numel()
        k0 = torch.searchsorted(depths, d.contiguous(), right=True) - 1
        k0 = k0.clamp(0, max(k - 2, 0))
        if k < 2:
            return k0, torch.zeros_like(d)
        z0 = depths[k0]
        z1 = depths[k0 + 1]
        t = ((d - z0) / (z1 - z0)).clamp(0.0, 1.0)
        return k0, t

    @staticmethod
    def attenuation(depth_mm):
        """The paper's 1/z^2 factor of eq. (20) (z in mm), kept out of the tables; multiply a
        sample's weight by it to get the paper's behaviour, or leave it out."""
        return 1.0 / (depth_mm * depth_mm)

    def table_for(self, depth_mm: float) -> torch.Tensor:
        """The interpolated table (C, G, G, S, S) for one depth (sizes padded to the larger)."""
        k0, t = self.lookup(torch.tensor([float(depth_mm)], dtype=torch.float64))
        k0, t = int(k0[0]), float(t[0])
        a = self.tables[k0]
        b = self.tables[min(k0 + 1, len(self.tables) - 1)]
        s = max(a.shape[-1], b.shape[-1])
        return (1 - t) * _pad_to(a, s) + t * _pad_to(b, s)

    def to(self, device) -> PsfBank:
        return PsfBank(
            self.depths_mm.to(device),
            self.coc_radius_px.to(device),
            self.offsets.to(device),
            [t.to(device) for t in self.tables],
            self.model,
            self.film,
            dict(self.params),
        )


def _pad_to(t: torch.Tensor, s: int) -> torch.Tensor:
    p = (s - t.shape[-1]) // 2
    return torch.nn.functional.pad(t, (p, p, p, p)) if p else t


def build_psf_bank(
    lens: Lens,
    filmback: Filmback,
    depth_min_mm: float,
    depth_max_mm: float,
    *,
    model: str = "lommel",
    film: Film = DEFAULT_FILM,
    wavelength_nm=DEFAULT_WAVELENGTH_NM,
    chromatic: bool | str = False,
    offsets: int = 2,
    spacing: str = "error-bounded",
    max_step_px: float = 0.25,
    uniform_step_mm: float = 10.0,
    relative_step: float = RELATIVE_STEP,
    device="cpu",
    cache_dir=None,
    cache: bool = True,
    energy_tol: float = DEFAULT_ENERGY_TOL,
    radial_step_px: float = DEFAULT_RADIAL_STEP_PX,
    max_radius_px: float = DEFAULT_MAX_RADIUS_PX,
    reuse: str = "off",
    sources=(),
    floor: float | None = None,
) -> PsfBank:
    """Build (or load from the disk cache) the PSF tables for a frame's depth range.

    Parameters
    ----------
    lens, filmback : Lens, Filmback
        The camera. A pinhole (f-number 0) gives 1x1 tables.
    depth_min_mm, depth_max_mm : float
        Depth range of the frame's samples, mm (> focal length).
    model : str
        A key of :data:`~cinelens.focus.psf_models.PSF_MODELS`: ``"lommel"`` (default), ``"disk"``,
        ``"gaussian"``, ``"polygon"``.
    film : {"fixed-fov", "paper"}
        Film at the focal length (default) or at the focused image distance (eq. (8)).
    wavelength_nm : float
        Wavelength of the monochrome PSF, nm.
    chromatic : bool or str
        ``False`` (default, one channel), ``True``/``"rgb"`` (610/550/465 nm), ``"spectral"``
        (CIE-weighted 400-700 nm) or three wavelengths; see
        :func:`cinelens.optics.diffraction.chromatic_channels`.
    offsets : int
        G, sub-pixel offsets per axis (``(g + 1/2) / G``, cell centres); 2 gives the paper's four tables.
    spacing : {"error-bounded", "uniform"}
        Depth spacing (:func:`depth_nodes`).
    max_step_px, uniform_step_mm : float
        Bound on neighbouring CoC radii (px) / the uniform step (mm).
    relative_step : float
        Above :data:`~cinelens.focus.depth_spacing.RELATIVE_FROM_PX` (25 px), the bound on neighbouring
        CoC radii as a fraction of the radius (default 1.5 %; 0: ``max_step_px`` at every radius).
    device : str or torch.device
        Where the tables live.
    cache_dir : path or None
        Cache folder (default :func:`cinelens.cache.default_cache_dir`); ``cache=False`` disables the
        cache.
    energy_tol : float
        Energy a table may leave out beyond its support (default 1e-4).
    radial_step_px : float
        Annulus width of the pixel integration of radial models, px (refine to converge).
    max_radius_px : float
        Largest table radius, px (default 256): bounds the memory of high-resolution banks, where
        the Lommel tail would otherwise need ``2 / (π energy_tol)`` v units of radius.
    reuse : {"off", "near", "reindex"}
        ``"off"`` (default): never. Otherwise, on a cache miss, use the tables of a nearly equal lens's
        bank (``sources``, else the disk cache's banks of the same family): ``"near"`` when every
        depth of this bank has one within :data:`REUSE_TOL_PX` of its CoC radius
        (:func:`~cinelens.focus.psf_reuse.near_bank`); ``"reindex"`` moves them to this lens's depths
        and builds only the radii they lack (:func:`~cinelens.focus.psf_reuse.reindexed_bank`;
        ``"error-bounded"`` spacing only). ``params["reused_tables"]`` says
        how many tables came from ``params["reused_from"]``.
    sources : iterable of PsfBank
        Banks in memory to reuse from (a sequence's last frames), tried before the disk cache.
    floor : float or None
        Keep (and cache) the tables as the splat uses them: entries below ``floor`` x each table's peak
        zeroed, the table rescaled to its sum and cropped to its support
        (:func:`~cinelens.focus.tables.floored`). The splat's own floor of the same value then has
        nothing left to do, and the bank is 10-40 times smaller in memory and on disk (docs/psf.md, "Disk
        cache"). None (default): the raw tables, their diffraction tails out to the energy
        tolerance. Part of the cache key.

    Returns
    -------
    PsfBank

    Raises
    ------
    BudgetError
        Before anything is built, when a CoC, the Airy pattern or a table would be over
        :data:`~cinelens.budget.MAX_EXTENT_PX` across, or the tables would need more than the memory
        budget (:func:`estimate_psf_bank`).
    """
    steps = dict(
        spacing=spacing, max_step_px=max_step_px, uniform_step_mm=uniform_step_mm, relative_step=relative_step
    )
    tol = dict(energy_tol=energy_tol, radial_step_px=radial_step_px, max_radius_px=max_radius_px)
    _check_options(model, film, reuse, offsets, steps, tol)
    if floor is not None and not (isinstance(floor, int | float) and 0 <= floor < 1):
        raise OptionError("floor", floor, "a fraction in [0, 1)")
    zmin, zmax = _depth_range(lens, depth_min_mm, depth_max_mm)
    wavelengths, weights = chromatic_channels(chromatic, wavelength_nm)
    estimate = _estimate(lens, filmback, zmin, zmax, model, film, wavelengths, weights, offsets, steps, tol)
    estimate.check("psf bank", built=True)  # to hold it (all a bank on disk needs)
    depths = estimate.depths_mm
    params = _bank_params(
        lens, filmback, zmin, zmax, model, film, wavelengths, weights, offsets, steps, tol, floor
    )
    key = params["cache_key"]
    # A bank made from another lens's tables has its own key (its mode's): reuse="off" only ever
    # reads freshly built tables, "near" never a re-indexed bank.
    reused_key = hashlib.sha256(f"{key}:{reuse}".encode()).hexdigest()[:32]
    store = EntryFolder(cache_dir, version=PSF_VERSION_TAG) if cache else None
    bank = _cached_bank(store, (key, reused_key) if reuse != "off" else (key,), params, device)
    if bank is not None:
        return bank
    estimate.check("psf bank")  # to build it
    offs = (np.arange(offsets, dtype=np.float64) + 0.5) / offsets  # cell centres (see cinelens.focus.splat)
    tabulate_at = _tabulator(lens, filmback.pixel_pitch_mm, wavelengths, weights, offs, model, film, tol)
    data = None
    r_px = np.asarray(lens.coc_radius_px(depths, filmback, film), dtype=np.float64)
    if reuse != "off" and not lens.is_pinhole and model in REUSABLE_MODELS:
        if reuse == "near":
            data = near_bank(lens, filmback, film, depths, r_px, params, list(sources), store)
        elif spacing == "error-bounded":
            data = reindexed_bank(
                lens, filmback, film, zmin, zmax, params, list(sources), store, steps, tabulate_at
            )
    if data is None:
        data = _fresh_data(lens, filmback, film, depths, r_px, offs, wavelengths, tabulate_at)
    else:
        params["cache_key"] = reused_key
    if floor is not None:
        data = dict(data, tables=[floored(t, float(floor)) for t in data["tables"]])
    data = _saved(store, data, params)
    return _bank_from(data, params, device)


def _check_options(model: str, film: Film, reuse: str, offsets: int, steps: dict, tol: dict) -> None:
    """:class:`OptionError` for a model, film, spacing or reuse mode not in its table, a step or tolerance
    that is not a finite number > 0 (``steps``: ``spacing``, ``max_step_px`` px, ``uniform_step_mm`` mm;
    ``tol``: ``energy_tol``, ``radial_step_px`` px, ``max_radius_px`` px; checked in that order), or an
    ``offsets`` outside 1..16."""
    check_choice("psf model", model, PSF_MODELS)
    check_choice("film", film, FILMS)
    check_choice("spacing", steps["spacing"], SPACINGS)
    check_choice("reuse", reuse, REUSE_MODES)
    for name, val, lo in (
        ("max_step_px", steps["max_step_px"], 0.0),
        ("uniform_step_mm", steps["uniform_step_mm"], 0.0),
        ("energy_tol", tol["energy_tol"], 0.0),
        ("radial_step_px", tol["radial_step_px"], 0.0),
        ("max_radius_px", tol["max_radius_px"], 0.0),
    ):
        if not (isinstance(val, int | float) and math.isfinite(val) and val > lo):
            raise OptionError(name, val, "a number > 0")
    rel = steps["relative_step"]
    if not (isinstance(rel, int | float) and math.isfinite(rel) and 0 <= rel < 1):
        raise OptionError("relative_step", rel, "a fraction in [0, 1)")
    if not (isinstance(offsets, int) and 1 <= offsets <= 16):
        raise OptionError("offsets", offsets, "an integer 1..16")


def _depth_range(lens: Lens, depth_min_mm: float, depth_max_mm: float) -> tuple[float, float]:
    """``(zmin, zmax)`` as floats, mm; :class:`InputError` unless focal length < zmin <= zmax, both finite."""
    F = lens.focal_length_mm
    zmin, zmax = float(depth_min_mm), float(depth_max_mm)
    if not (math.isfinite(zmin) and math.isfinite(zmax) and F < zmin <= zmax):
        raise InputError(
            f"depth range: invalid [{depth_min_mm}, {depth_max_mm}] mm: expected "
            f"focal length {F} mm < min <= max"
        )
    return zmin, zmax


def _estimate(lens, filmback, zmin, zmax, model, film, wavelengths, weights, offsets, steps, tol):
    """The bank's :class:`~.psf_budget.BankEstimate` (its depths (K,) float64 mm, ascending, and what it
    costs; a bank over the extent caps is refused here, one over the memory budget by its ``check``).
    ``zmin``, ``zmax`` mm; ``wavelengths`` (L,) nm, ``weights`` (C, L); ``steps`` and ``tol`` as
    :func:`_check_options`'s."""
    return estimate_psf_bank(
        lens,
        filmback,
        zmin,
        zmax,
        model=model,
        film=film,
        wavelengths=wavelengths,
        channels=int(weights.shape[0]),
        offsets=offsets,
        spacing=steps["spacing"],
        max_step_px=steps["max_step_px"],
        uniform_step_mm=steps["uniform_step_mm"],
        relative_step=steps["relative_step"],
        energy_tol=tol["energy_tol"],
        max_radius_px=tol["max_radius_px"],
        memory=False,
    )


def _bank_params(
    lens, filmback, zmin, zmax, model, film, wavelengths, weights, offsets, steps, tol, floor=None
) -> dict:
    """Every parameter of the build (JSON-able), then its ``cache_key`` (a hash of them) and ``family``
    (:func:`~cinelens.focus.psf_reuse.bank_family`). ``zmin``, ``zmax`` mm; ``wavelengths`` (L,) nm,
    ``weights`` (C, L); ``steps`` and ``tol`` as :func:`_check_options`'s; ``floor`` the tables' floor
    (None: raw)."""
    params = {
        "version": CACHE_VERSION,
        "model": model,
        "model_version": PSF_MODELS[model].version,
        "film": film,
        "focal_length_mm": lens.focal_length_mm,
        "f_number": lens.f_number,
        "focus_distance_mm": lens.focus_distance_mm,
        "aperture": [lens.aperture.blades, lens.aperture.rotation_deg, lens.aperture.curvature],
        "gate_mm": [filmback.width_mm, filmback.height_mm],
        "raster_px": [filmback.width_px, filmback.height_px],
        "depth_range_mm": [zmin, zmax],
        "wavelengths_nm": wavelengths.tolist(),
        "weights": weights.tolist(),
        "offsets": offsets,
        "spacing": steps["spacing"],
        "max_step_px": steps["max_step_px"],
        "uniform_step_mm": steps["uniform_step_mm"],
        "relative_step": steps["relative_step"],
        "relative_from_px": RELATIVE_FROM_PX,
        "energy_tol": tol["energy_tol"],
        "radial_step_px": tol["radial_step_px"],
        "max_radius_px": tol["max_radius_px"],
    }
    if floor is not None:  # (absent for raw tables)
        params["floor"] = float(floor)
    key = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:32]
    params["cache_key"] = key
    params["family"] = bank_family(params)
    return params


def _cached_bank(store: EntryFolder | None, keys: tuple[str, ...], params: dict, device) -> PsfBank | None:
    """The first of the entries ``keys`` the cache holds and can read, as a bank with that ``cache_key``;
    None when there is none or no cache (a corrupt entry counts as none: it is rebuilt)."""
    if store is None:
        return None
    for k in keys:
        if store.has(k):
            try:
                return _bank_from(store.read(k), dict(params, cache_key=k), device)
            except Exception:  # noqa: BLE001 - a corrupt cache entry is rebuilt, not fatal
                pass
    return None


def _tabulator(lens: Lens, pitch: float, wavelengths, weights, offs, model: str, film: Film, tol: dict):
    """``tabulate_at(z, r)``: the float32 tables (C, G, G, S_k, S_k) of depths ``z`` (K,) mm with CoC
    radii ``r`` (K,) px, a list of K tensors (:func:`~cinelens.focus.psf_tables.tabulate` with these
    arguments: ``pitch`` mm, ``wavelengths`` (L,) nm, ``weights`` (C, L), ``offs`` (G,); ``tol`` as
    :func:`_check_options`'s)."""

    def tabulate_at(z: np.ndarray, r: np.ndarray) -> list[torch.Tensor]:
        return [
            torch.from_numpy(t.astype(np.float32))
            for t in tabulate(
                lens,
                pitch,
                z,
                r,
                wavelengths,
                weights,
                offs,
                model,
                film,
                energy_tol=tol["energy_tol"],
                radial_step_px=tol["radial_step_px"],
                max_radius_px=tol["max_radius_px"],
            )
        ]

    return tabulate_at


def _fresh_data(lens, filmback, film, depths, r_px, offs, wavelengths, tabulate_at) -> dict:
    """A freshly built bank's entry: ``depths`` (K,) mm, their CoC radii ``r_px`` (K,) px, the offsets
    ``offs`` (G,), the tables (``tabulate_at``, :func:`_tabulator`) and the Airy radius (K,) px of the
    longest of ``wavelengths`` (nm)."""
    return {
        "depths_mm": torch.from_numpy(depths),
        "coc_radius_px": torch.from_numpy(r_px),
        "offsets": torch.from_numpy(offs),
        "tables": tabulate_at(depths, r_px),
        "airy_px": torch.full(
            (len(depths),), lens.airy_radius_px(filmback, film, float(np.max(wavelengths)))
        ),
    }


def _saved(store: EntryFolder | None, data: dict, params: dict) -> dict:
    """``data`` saved as entry ``params["cache_key"]`` (:func:`_save`) and, when it was, with the saved
    tables, mapped: a frame reads the few it uses, not the whole bank's memory. Else (no cache, or the
    save failed) ``data`` as it is."""
    if store is None or not _save(store, data, params):
        return data
    try:
        return dict(data, tables=store.read(params["cache_key"])["tables"])
    except Exception:  # noqa: BLE001 - keep the built tables
        return data


def _save(store: EntryFolder, data: dict, params: dict) -> bool:
    """The tables as entry ``params["cache_key"]``, then the sidecar through which a nearly equal lens
    finds them without reading them (:func:`~cinelens.focus.psf_reuse.sidecar`; a failed sidecar only
    costs that lens its own build). Returns whether the tables were saved."""
    if not store.write(params["cache_key"], data):
        return False
    side = sidecar(data, params)
    if side is not None:
        store.write_sidecar(params["cache_key"], params["family"], side)
    return True


def _bank_from(data: dict, params: dict, device) -> PsfBank:
    if "airy_px" in data:  # the diffraction scale each table was built with (reuse checks it)
        params = dict(params, airy_px=data["airy_px"].double().tolist())
    if "table_signed_px" in data:  # the tables' own radii (reuse="near": within REUSE_TOL_PX of the nodes')
        params = dict(params, table_signed_px=data["table_signed_px"].double().tolist())
    if "reused_from" in data:  # where the tables came from, and how many
        params = dict(params, reused_from=str(data["reused_from"]), reused_tables=int(data["reused_tables"]))
    return PsfBank(
        depths_mm=data["depths_mm"].to(torch.float64).to(device),
        coc_radius_px=data["coc_radius_px"].to(torch.float64).to(device),
        offsets=data["offsets"].to(torch.float64).to(device),
        tables=[t.to(device) for t in data["tables"]],
        model=params["model"],
        film=params["film"],
        params=dict(params),
    )
