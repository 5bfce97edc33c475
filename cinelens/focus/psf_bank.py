"""PSF banks: pixel tables at the depths of a frame, for the accumulation (P&C 1981, §3.2).

For each depth of a bank, and each sub-pixel offset of a point sample, a table holds the energy the
sample's PSF puts into each pixel around it — the integral of eq. (21) (the tables of one model,
:mod:`cinelens.focus.psf_models`). Tables are normalised to sum to 1; the paper's 1/z^2 attenuation
(eq. (20)) is kept out of them (:meth:`PsfBank.attenuation`). The depths are spaced so that neighbouring
tables' CoC radii stay close (:mod:`cinelens.focus.depth_spacing`), its cost is known before it is built
(:mod:`cinelens.focus.psf_budget`), and a built bank is kept in a disk cache keyed by
every parameter of the build.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from cinelens.camera import Filmback, Lens
from cinelens.errors import ImageIOError, InputError, OptionError, check_choice
from cinelens.focus.depth_spacing import SPACINGS
from cinelens.focus.psf_budget import estimate_psf_bank
from cinelens.focus.psf_models import PSF_MODELS, PsfSpec
from cinelens.image.atomic import atomic_path
from cinelens.optics.diffraction import chromatic_channels, defocus
from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS, Film

#: Bump when the numbers a bank holds change for the same parameters (invalidates the cache).
CACHE_VERSION = 3
#: Default energy a table may leave out beyond its support.
DEFAULT_ENERGY_TOL = 1e-4
#: Default cap on a table's radius, px (the Lommel tail is wide; see build_psf_bank).
DEFAULT_MAX_RADIUS_PX = 256.0
#: Default width of the annuli over which the radial PSF is shared among pixels, px.
DEFAULT_RADIAL_STEP_PX = 1.0 / 32.0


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


def default_cache_dir() -> Path:
    """$CINELENS_CACHE_DIR, else $XDG_CACHE_HOME/cinelens/psf, else ~/.cache/cinelens/psf."""
    env = os.environ.get("CINELENS_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "cinelens" / "psf"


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
    device="cpu",
    cache_dir=None,
    cache: bool = True,
    energy_tol: float = DEFAULT_ENERGY_TOL,
    radial_step_px: float = DEFAULT_RADIAL_STEP_PX,
    max_radius_px: float = DEFAULT_MAX_RADIUS_PX,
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
    device : str or torch.device
        Where the tables live.
    cache_dir : path or None
        Cache folder (default :func:`default_cache_dir`); ``cache=False`` disables the cache.
    energy_tol : float
        Energy a table may leave out beyond its support (default 1e-4).
    radial_step_px : float
        Annulus width of the pixel integration of radial models, px (refine to converge).
    max_radius_px : float
        Largest table radius, px (default 256): bounds the memory of high-resolution banks, where
        the Lommel tail would otherwise need ``2 / (π energy_tol)`` v units of radius.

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
    check_choice("psf model", model, PSF_MODELS)
    check_choice("film", film, FILMS)
    check_choice("spacing", spacing, SPACINGS)
    for name, val, lo in (
        ("max_step_px", max_step_px, 0.0),
        ("uniform_step_mm", uniform_step_mm, 0.0),
        ("energy_tol", energy_tol, 0.0),
        ("radial_step_px", radial_step_px, 0.0),
        ("max_radius_px", max_radius_px, 0.0),
    ):
        if not (isinstance(val, int | float) and math.isfinite(val) and val > lo):
            raise OptionError(name, val, "a number > 0")
    if not (isinstance(offsets, int) and 1 <= offsets <= 16):
        raise OptionError("offsets", offsets, "an integer 1..16")
    F = lens.focal_length_mm
    zmin, zmax = float(depth_min_mm), float(depth_max_mm)
    if not (math.isfinite(zmin) and math.isfinite(zmax) and F < zmin <= zmax):
        raise InputError(
            f"depth range: invalid [{depth_min_mm}, {depth_max_mm}] mm: expected "
            f"focal length {F} mm < min <= max"
        )
    wavelengths, weights = chromatic_channels(chromatic, wavelength_nm)
    pitch = filmback.pixel_pitch_mm
    U = lens.focus_distance_mm

    def radius_px(z):
        return lens.coc_radius_px(z, filmback, film)

    depths = estimate_psf_bank(
        lens,
        filmback,
        zmin,
        zmax,
        model=model,
        film=film,
        wavelengths=wavelengths,
        channels=int(weights.shape[0]),
        offsets=offsets,
        spacing=spacing,
        max_step_px=max_step_px,
        uniform_step_mm=uniform_step_mm,
        energy_tol=energy_tol,
        max_radius_px=max_radius_px,
    ).depths_mm
    params = {
        "version": CACHE_VERSION,
        "model": model,
        "model_version": PSF_MODELS[model].version,
        "film": film,
        "focal_length_mm": F,
        "f_number": lens.f_number,
        "focus_distance_mm": U,
        "aperture": [lens.aperture.blades, lens.aperture.rotation_deg, lens.aperture.curvature],
        "gate_mm": [filmback.width_mm, filmback.height_mm],
        "raster_px": [filmback.width_px, filmback.height_px],
        "depth_range_mm": [zmin, zmax],
        "wavelengths_nm": wavelengths.tolist(),
        "weights": weights.tolist(),
        "offsets": offsets,
        "spacing": spacing,
        "max_step_px": max_step_px,
        "uniform_step_mm": uniform_step_mm,
        "energy_tol": energy_tol,
        "radial_step_px": radial_step_px,
        "max_radius_px": max_radius_px,
    }
    key = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:32]
    params["cache_key"] = key
    path = None
    if cache:
        path = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        path = path / f"psf-{key}.pt"
        if path.exists():
            try:
                data = torch.load(path, map_location="cpu", weights_only=True)
                return _bank_from(data, params, device)
            except Exception:  # noqa: BLE001 - a corrupt cache entry is rebuilt, not fatal
                pass
    offs = (np.arange(offsets, dtype=np.float64) + 0.5) / offsets  # cell centres (see cinelens.focus.splat)
    r_px = np.asarray(radius_px(depths), dtype=np.float64)
    tables = [
        torch.from_numpy(t.astype(np.float32))
        for t in _tabulate(
            lens,
            pitch,
            depths,
            r_px,
            wavelengths,
            weights,
            offs,
            model,
            film,
            energy_tol=energy_tol,
            radial_step_px=radial_step_px,
            max_radius_px=max_radius_px,
        )
    ]
    data = {
        "depths_mm": torch.from_numpy(depths),
        "coc_radius_px": torch.from_numpy(r_px),
        "offsets": torch.from_numpy(offs),
        "tables": tables,
    }
    if path is not None:
        _save_cache(data, path)
    return _bank_from(data, params, device)


def _tabulate(
    lens,
    pitch,
    depths,
    r_px,
    wavelengths,
    weights,
    offs,
    model,
    film,
    *,
    energy_tol,
    radial_step_px,
    max_radius_px,
) -> list[np.ndarray]:
    """(C, G, G, S, S) float64 tables, one per depth: monochrome model tables mixed into channels."""
    specs = []
    for z, r in zip(depths, r_px, strict=True):
        for wl in wavelengths:
            if lens.is_pinhole:
                specs.append(PsfSpec(float(z), 0.0, 0.0, 0.0, float(wl), lens))
            else:
                p = defocus(
                    z,
                    lens.focus_distance_mm,
                    lens.focal_length_mm,
                    lens.f_number,
                    wavelength_nm=wl,
                    film=film,
                )
                specs.append(
                    PsfSpec(float(z), float(r), float(p["u"]), float(p["v_per_mm"]) * pitch, float(wl), lens)
                )
    mono = PSF_MODELS[model].tables(
        specs, offs, energy_tol=energy_tol, radial_step_px=radial_step_px, max_radius_px=max_radius_px
    )
    n_wl = len(wavelengths)
    tables = []
    for k in range(len(depths)):
        per_wl = mono[k * n_wl : (k + 1) * n_wl]
        s = max(t.shape[-1] for t in per_wl)
        if len(per_wl) == 1 and weights.shape == (1, 1):
            chans = per_wl[0][None]  # (1, G, G, S, S), already normalised
        else:
            stack = np.stack([_pad_np(t, s) for t in per_wl])  # (L, G, G, S, S)
            chans = np.einsum("cl,l...->c...", weights, stack)  # (C, G, G, S, S)
            chans /= chans.sum(axis=(-1, -2), keepdims=True)
        tables.append(chans)
    return tables


def psf_table(
    lens: Lens,
    filmback: Filmback,
    depth_mm: float,
    *,
    offset=(0.5, 0.5),
    model: str = "lommel",
    film: Film = DEFAULT_FILM,
    wavelength_nm=DEFAULT_WAVELENGTH_NM,
    chromatic: bool | str = False,
    energy_tol: float = DEFAULT_ENERGY_TOL,
    radial_step_px: float = DEFAULT_RADIAL_STEP_PX,
    max_radius_px: float = DEFAULT_MAX_RADIUS_PX,
) -> np.ndarray:
    """The PSF of one depth integrated over pixel squares (eq. (21)) for a sample at any offset.

    Parameters
    ----------
    offset : (float, float)
        Sample position inside its pixel, ``(x, y)`` in [0, 1) px from the pixel's top-left corner.
    Others as :func:`build_psf_bank` (no cache: one table is cheap).

    Returns
    -------
    (C, S, S) float64 array summing to 1 per channel; entry (S//2, S//2) is the sample's pixel.
    """
    check_choice("psf model", model, PSF_MODELS)
    check_choice("film", film, FILMS)
    try:
        ox, oy = (float(o) for o in offset)
    except (TypeError, ValueError):
        raise OptionError("offset", offset, "two numbers in [0, 1)") from None
    if not (0.0 <= ox < 1.0 and 0.0 <= oy < 1.0):
        raise OptionError("offset", offset, "two numbers in [0, 1)")
    z = float(depth_mm)
    if not (math.isfinite(z) and z > lens.focal_length_mm):
        raise InputError(
            f"depth: invalid value {depth_mm} mm: expected more than the focal length "
            f"{lens.focal_length_mm} mm"
        )
    wavelengths, weights = chromatic_channels(chromatic, wavelength_nm)
    offs = np.array([ox]) if ox == oy else np.array([ox, oy])
    estimate_psf_bank(
        lens,
        filmback,
        z,
        z,
        model=model,
        film=film,
        wavelengths=wavelengths,
        channels=int(weights.shape[0]),
        offsets=offs.size,
        spacing="uniform",
        max_step_px=1.0,
        uniform_step_mm=1.0,
        energy_tol=energy_tol,
        max_radius_px=max_radius_px,
        where="psf table",
    )
    r = lens.coc_radius_px(z, filmback, film)
    (t,) = _tabulate(
        lens,
        filmback.pixel_pitch_mm,
        [z],
        [r],
        wavelengths,
        weights,
        offs,
        model,
        film,
        energy_tol=energy_tol,
        radial_step_px=radial_step_px,
        max_radius_px=max_radius_px,
    )
    return t[:, -1, 0] if offs.size == 2 else t[:, 0, 0]  # [iy -> oy, ix -> ox]


def _pad_np(t: np.ndarray, s: int) -> np.ndarray:
    p = (s - t.shape[-1]) // 2
    return np.pad(t, [(0, 0)] * (t.ndim - 2) + [(p, p), (p, p)]) if p else t


def _bank_from(data: dict, params: dict, device) -> PsfBank:
    return PsfBank(
        depths_mm=data["depths_mm"].to(torch.float64).to(device),
        coc_radius_px=data["coc_radius_px"].to(torch.float64).to(device),
        offsets=data["offsets"].to(torch.float64).to(device),
        tables=[t.to(device) for t in data["tables"]],
        model=params["model"],
        film=params["film"],
        params=dict(params),
    )


def _save_cache(data: dict, path: Path) -> None:
    try:
        with atomic_path(path) as tmp:
            torch.save(data, tmp)
    except (OSError, ImageIOError, RuntimeError):
        # A read-only or full cache folder only costs the next build time (torch.save raises
        # RuntimeError when the disk fills; atomic_path removes the partial file).
        pass
