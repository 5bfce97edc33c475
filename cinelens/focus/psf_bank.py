"""PSF banks: pixel tables at the depths of a frame, for the accumulation (P&C 1981, §3.2).

For each depth of a bank, and each sub-pixel offset of a point sample, a table holds the energy the
sample's PSF puts into each pixel around it — the integral of eq. (21) (the tables of one model,
:mod:`cinelens.focus.psf_models`). Tables are normalised to sum to 1; the paper's 1/z^2 attenuation
(eq. (20)) is kept out of them (:meth:`PsfBank.attenuation`). The depths are spaced so that neighbouring
tables' CoC radii stay close (:mod:`cinelens.focus.depth_spacing`), its cost is known before it is built
(:mod:`cinelens.focus.psf_budget`), and a built bank is kept in a disk cache keyed by
every parameter of the build.

Reuse across nearly equal lenses. A table is a function of the sample's signed CoC radius s (eq. (8) / 2,
negative in front of the focus plane) and, for the Lommel model, of the diffraction scale v (eqs. (16),
(18)) — not of the lens's focal length or focus distance as such. Another lens of the same family
(model, film, iris, gate, raster, wavelengths, offsets and tolerances equal) can therefore use an
existing bank's tables:

* ``reuse="off"`` (default): no reuse: a frame's tables are a fresh build's (or the disk cache's copy of
  one), whatever a cache or an earlier frame holds, so a render farm's frames equal a serial render's.
* ``reuse="near"`` (:func:`near_bank`): the new lens's own depths, each given an existing
  table whose radius is within :data:`REUSE_TOL_PX` of the radius the new lens has there; the whole
  bank or nothing. The output is a fresh bank's up to that radius error.
* ``reuse="reindex"`` (:func:`reindexed_bank`): each existing table moved to the depth where the new
  lens gives it the same radius, ``z = 1 / (1/U - s / c)`` from ``s = c (1/U - 1/z)``,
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
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from cinelens._heap import note_mapped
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
#: How to reuse the tables of a nearly equal lens (module docstring).
REUSE_MODES = ("near", "reindex", "off")
#: How far, px, a reused table's CoC radius, and its pattern, may sit from the new lens's. The Lommel
#: model's tables are the pattern I(u, v ρ) (eq. (13)) at the same CoC radius u / v: a diffraction scale
#: v larger by a fraction ε moves the pattern at radius ρ by ε ρ, so a table is reused only while
#: ε (R + |s|) <= this, R the largest table radius (``max_radius_px``; in practice: the same f-number,
#: wavelengths and pixel pitch). The geometric models depend on the CoC radius alone and are re-indexed
#: exactly. 0.01 px is 1/25 of the default ``max_step_px`` (0.25 px): the bank already blends tables
#: whose radii are that far apart, so a sample's table is up to 0.125 px off in radius by design
#: (docs/focus.md, "Bank reuse").
REUSE_TOL_PX = 0.01
#: The build parameters that may differ between a bank and a lens that reuses its tables.
_LENS_FIELDS = ("focal_length_mm", "f_number", "focus_distance_mm", "depth_range_mm")
#: PSF models whose tables are a function of the signed CoC radius alone (False) or of it and the
#: diffraction scale (True). A model not named here is never reused.
_REUSABLE_MODELS = {"lommel": True, "disk": False, "gaussian": False, "polygon": False}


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
    reuse: str = "off",
    sources=(),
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
    reuse : {"off", "near", "reindex"}
        ``"off"`` (default): never. Otherwise, on a cache miss, use the tables of a nearly equal lens's
        bank (``sources``, else the disk cache's banks of the same family): ``"near"`` when every
        depth of this bank has one within :data:`REUSE_TOL_PX` of its CoC radius (:func:`near_bank`);
        ``"reindex"`` moves them to this lens's depths and builds only the radii they lack
        (:func:`reindexed_bank`; ``"error-bounded"`` spacing only). ``params["reused_tables"]`` says
        how many tables came from ``params["reused_from"]``.
    sources : iterable of PsfBank
        Banks in memory to reuse from (a sequence's last frames), tried before the disk cache.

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
    check_choice("reuse", reuse, REUSE_MODES)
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
    params["family"] = _family(params)
    # A bank made from another lens's tables has its own key (its mode's): reuse="off" only ever
    # reads freshly built tables, "near" never a re-indexed bank.
    reused_key = hashlib.sha256(f"{key}:{reuse}".encode()).hexdigest()[:32]
    path = folder = None
    if cache:
        folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        path = folder / f"psf-{key}.pt"
        for k in (key, reused_key) if reuse != "off" else (key,):
            if (folder / f"psf-{k}.pt").exists():
                try:
                    data = _read_cache(folder / f"psf-{k}.pt")
                    return _bank_from(data, dict(params, cache_key=k), device)
                except Exception:  # noqa: BLE001 - a corrupt cache entry is rebuilt, not fatal
                    pass
    offs = (np.arange(offsets, dtype=np.float64) + 0.5) / offsets  # cell centres (see cinelens.focus.splat)

    def tabulate(z: np.ndarray, r: np.ndarray) -> list[torch.Tensor]:
        return [
            torch.from_numpy(t.astype(np.float32))
            for t in _tabulate(
                lens,
                pitch,
                z,
                r,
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

    data = None
    r_px = np.asarray(radius_px(depths), dtype=np.float64)
    if reuse != "off" and not lens.is_pinhole and model in _REUSABLE_MODELS:
        if reuse == "near":
            data = near_bank(lens, filmback, film, depths, r_px, params, list(sources), folder)
        elif spacing == "error-bounded":
            data = reindexed_bank(
                lens, filmback, film, zmin, zmax, params, list(sources), folder, max_step_px, tabulate
            )
    if data is None:
        data = {
            "depths_mm": torch.from_numpy(depths),
            "coc_radius_px": torch.from_numpy(r_px),
            "offsets": torch.from_numpy(offs),
            "tables": tabulate(depths, r_px),
            "airy_px": torch.full((len(depths),), _airy_px(lens, filmback, film, wavelengths)),
        }
    else:
        params["cache_key"] = reused_key
        path = folder / f"psf-{reused_key}.pt" if folder is not None else None
    if path is not None and _save_cache(data, path, params):
        try:  # the saved tables, mapped: a frame reads the few it uses, not the whole bank's memory
            data = dict(data, tables=_read_cache(path)["tables"])
        except Exception:  # noqa: BLE001 - keep the built tables
            pass
    return _bank_from(data, params, device)


# ----------------------------------------------------------------------------------------------
# Reuse across nearly equal lenses (module docstring)


def _family(params: dict) -> str:
    """The hash of every build parameter but the lens's focal length, f-number, focus and depth range."""
    fam = {k: v for k, v in params.items() if k not in (*_LENS_FIELDS, "cache_key", "family")}
    return hashlib.sha256(json.dumps(fam, sort_keys=True).encode()).hexdigest()[:16]


def _airy_px(lens: Lens, filmback: Filmback, film: Film, wavelengths) -> float:
    """The Airy radius (first dark ring, 3.8317 / v) at the longest wavelength, px (eqs. (16), (18));
    0 for a pinhole (its tables are single pixels)."""
    if lens.is_pinhole:
        return 0.0
    p = defocus(
        2.0 * lens.focus_distance_mm,
        lens.focus_distance_mm,
        lens.focal_length_mm,
        lens.f_number,
        wavelength_nm=float(np.max(wavelengths)),
        film=film,
    )
    return float(filmback.mm_to_px(float(p["airy_radius_mm"])))


def _radius_scale(lens: Lens, filmback: Filmback, film: Film) -> float:
    """c, px: the signed CoC radius is ``s(z) = c (1/U - 1/z)`` (eq. (8) / 2, similar triangles)."""
    U = lens.focus_distance_mm
    return float(lens.coc_radius_px(2.0 * U, filmback, film)) / (0.5 / U)


def _signed(depths: np.ndarray, radii: np.ndarray, focus_mm: float) -> np.ndarray:
    """CoC radii with the sign of the side of the focus plane: negative in front (z < U)."""
    return np.where(depths < focus_mm, -radii, radii)


def _candidates(params: dict, sources: list, cache_folder: Path | None) -> list[dict]:
    """Banks of the same family: in memory first, then the disk cache's sidecar files (no tables read)."""
    out = []
    for b in sources:
        p = getattr(b, "params", {})
        if p.get("family") != params["family"] or "focus_distance_mm" not in p:
            continue
        depths = b.depths_mm.double().cpu().numpy()
        signed = p.get("table_signed_px")  # the tables' own radii, where they are not the nodes'
        out.append(
            {
                "key": p["cache_key"],
                "depths_mm": depths,
                "signed_px": np.asarray(signed, dtype=np.float64)
                if signed is not None
                else _signed(depths, b.coc_radius_px.double().cpu().numpy(), p["focus_distance_mm"]),
                "airy_px": np.asarray(p.get("airy_px", []), dtype=np.float64),
                "bank": b,
            }
        )
    if cache_folder is not None and cache_folder.is_dir():
        for side in sorted(cache_folder.glob(f"psf-*.{params['family']}.json")):
            try:
                meta = json.loads(side.read_text())
                depths = np.asarray(meta["depths_mm"], dtype=np.float64)
                out.append(
                    {
                        "key": meta["cache_key"],
                        "depths_mm": depths,
                        "signed_px": np.asarray(meta["signed_px"], dtype=np.float64),
                        "airy_px": np.asarray(meta["airy_px"], dtype=np.float64),
                        "path": cache_folder / f"psf-{meta['cache_key']}.pt",
                    }
                )
            except (OSError, ValueError, KeyError, TypeError):  # a damaged sidecar: not a candidate
                continue
    return [c for c in out if c["key"] != params["cache_key"] and c["airy_px"].shape == c["depths_mm"].shape]


def _pattern_ok(cand: dict, airy: float, uses_airy: bool, reach_px: float) -> np.ndarray:
    """Which of ``cand``'s tables have the new lens's diffraction pattern to within REUSE_TOL_PX: its
    farthest ring, at R + |s| px, moves by ε (R + |s|) for a scale v off by a fraction ε."""
    s = cand["signed_px"]
    if not uses_airy:
        return np.ones(s.shape, dtype=bool)
    eps = np.abs(cand["airy_px"] / airy - 1.0) if airy > 0 else np.full(s.shape, np.inf)
    return eps * (reach_px + np.abs(s)) <= REUSE_TOL_PX


def _load_tables(cand: dict, idx) -> list[torch.Tensor] | None:
    """``cand``'s tables ``idx`` on the CPU (None when its cache entry is missing or damaged)."""
    if "bank" in cand:
        return [cand["bank"].tables[int(k)].cpu() for k in idx]
    try:
        data = _read_cache(cand["path"])
        return [data["tables"][int(k)] for k in idx]
    except Exception:  # noqa: BLE001 - a missing or corrupt entry: build afresh
        return None


def near_bank(lens, filmback, film, depths, radii, params, sources, cache_folder):
    """This lens's own bank made of a nearly equal lens's tables, or None.

    Parameters
    ----------
    lens, filmback, film : the new lens, its raster and film convention.
    depths, radii : (K,) float64 arrays
        The depths a fresh bank would have (:func:`depth_nodes`), mm, and the CoC radius at each, px.
    params : dict
        The new bank's build parameters (``family`` and ``cache_key`` among them).
    sources, cache_folder : banks in memory to try first, then the disk cache's sidecars.

    Returns
    -------
    dict or None
        The bank's data (``depths``, ``radii`` as given; each table a source's whose signed CoC radius is
        within :data:`REUSE_TOL_PX` of the new one, and, for the Lommel model, whose pattern is too),
        ``table_signed_px`` (the tables' own radii) and ``reused_from`` / ``reused_tables``; None unless
        one source has a table for every depth.

    A table off by δ <= 0.01 px in radius differs from the exact one by a rim of width δ: a 25th of the
    0.25 px the bank's spacing (``max_step_px``) already allows between neighbouring tables.
    """
    cands = _candidates(params, sources, cache_folder)
    if not cands:
        return None
    s_new = _signed(
        np.asarray(depths, dtype=np.float64), np.asarray(radii, dtype=np.float64), lens.focus_distance_mm
    )
    wavelengths = np.asarray(params["wavelengths_nm"], dtype=np.float64)
    airy = _airy_px(lens, filmback, film, wavelengths)
    uses_airy = _REUSABLE_MODELS[params["model"]]
    for cand in cands:
        s = cand["signed_px"]
        ok = _pattern_ok(cand, airy, uses_airy, float(params["max_radius_px"]))
        if not ok.any():
            continue
        good = np.flatnonzero(ok)
        pos = np.clip(np.searchsorted(s[good], s_new), 1, max(good.size - 1, 1))
        lo_i, hi_i = good[np.maximum(pos - 1, 0)], good[np.minimum(pos, good.size - 1)]
        pick = np.where(np.abs(s[lo_i] - s_new) <= np.abs(s[hi_i] - s_new), lo_i, hi_i)
        if not np.all(np.abs(s[pick] - s_new) <= REUSE_TOL_PX):
            continue
        tables = _load_tables(cand, pick)
        if tables is None:
            continue
        g = int(params["offsets"])
        return {
            "depths_mm": torch.from_numpy(np.asarray(depths, dtype=np.float64)),
            "coc_radius_px": torch.from_numpy(np.asarray(radii, dtype=np.float64)),
            "offsets": torch.from_numpy((np.arange(g, dtype=np.float64) + 0.5) / g),
            "tables": tables,
            "airy_px": torch.from_numpy(cand["airy_px"][pick].copy()),
            "table_signed_px": torch.from_numpy(s[pick].copy()),
            "reused_from": cand["key"],
            "reused_tables": len(tables),
        }
    return None


def _plan(cand: dict, lo, hi, c, U, F, airy: float, uses_airy: bool, reach_px: float):
    """Which of ``cand``'s tables cover the signed radii ``[lo, hi]`` of the new lens: ``(indices, depths)``
    (ascending; each table's depth where the new lens's radius equals the table's), or None."""
    s = cand["signed_px"]
    ok = _pattern_ok(cand, airy, uses_airy, reach_px)
    inv = 1.0 / U - s / c  # 1/z where the new lens's radius is s
    ok &= (inv > 0) & (inv < 1.0 / F) & np.isfinite(inv)
    inside = np.flatnonzero(ok & (s > lo) & (s < hi))
    below = np.flatnonzero(ok & (s <= lo))
    above = np.flatnonzero(ok & (s >= hi))
    if not inside.size and not (below.size and above.size):
        return None  # a lone table beyond one end shares no radius with the new range
    idx = list(inside)
    if below.size and (not idx or below[-1] == idx[0] - 1):
        idx.insert(0, int(below[-1]))
    if above.size and (not idx or above[0] == idx[-1] + 1):
        idx.append(int(above[0]))
    if not idx or np.any(np.diff(idx) != 1):  # only a run of neighbours keeps the spacing bound
        return None
    idx = np.asarray(idx)
    return idx, 1.0 / inv[idx]


def _fill(a: float, b: float, max_step: float) -> np.ndarray:
    """Signed radii from ``a`` up to (not including) ``b``, at most ``max_step`` apart, with 0 a node
    where the interval crosses it (the radius's kink at the focus plane)."""
    cuts = [a, 0.0, b] if a < 0.0 < b else [a, b]
    out = []
    for x, y in zip(cuts[:-1], cuts[1:], strict=True):
        n = max(1, int(math.ceil((y - x) / max_step - 1e-9)))
        out.extend(np.linspace(x, y, n + 1)[:-1].tolist())
    return np.asarray(out, dtype=np.float64)


def reindexed_bank(lens, filmback, film, zmin, zmax, params, sources, cache_folder, max_step_px, tabulate):
    """The tables of a nearly equal lens's bank at this lens's depths, plus the radii it lacks, or None.

    Parameters
    ----------
    lens, filmback, film : the new lens, its raster and film convention.
    zmin, zmax : float
        The depth range to cover, mm.
    params : dict
        The new bank's build parameters (``family`` and ``cache_key`` among them).
    sources : list of PsfBank
        Banks in memory to try first; then the sidecars of the disk cache in ``cache_folder``.
    max_step_px : float
        The spacing bound of neighbouring radii, px (the new nodes keep it).
    tabulate : callable
        ``(depths_mm, radii_px) -> list of (C, G, G, S, S) float32 tensors`` for the new lens.

    Returns
    -------
    dict or None
        The bank's data (``depths_mm``, ``coc_radius_px``, ``offsets``, ``tables``, ``airy_px``) with
        ``reused_from`` (the source's cache key) and ``reused_tables`` (how many came from it); None
        when no candidate shares a run of tables with the new radii.

    Each reused table keeps its exact values; its depth moves to where the new lens gives it the same
    signed CoC radius, so the pair (depth, table) is what a fresh build would give up to the annulus
    quadrature (whose edges a batch of tables shares) and, for the Lommel model, a diffraction
    pattern moved by at most :data:`REUSE_TOL_PX`. Nodes are never more than ``max_step_px`` apart
    in radius, as in a fresh bank; the focus plane is a node whenever the range crosses it. The nodes
    are not a fresh bank's, so the output differs from one by up to the bank's interpolation error.
    """
    cands = _candidates(params, sources, cache_folder)
    if not cands:
        return None
    U, F = lens.focus_distance_mm, lens.focal_length_mm
    c = _radius_scale(lens, filmback, film)
    if not (math.isfinite(c) and c > 0):
        return None
    lo, hi = c * (1.0 / U - 1.0 / zmin), c * (1.0 / U - 1.0 / zmax)
    wavelengths = np.asarray(params["wavelengths_nm"], dtype=np.float64)
    airy = _airy_px(lens, filmback, film, wavelengths)
    uses_airy = _REUSABLE_MODELS[params["model"]]
    best = None
    for cand in cands:
        plan = _plan(cand, lo, hi, c, U, F, airy, uses_airy, float(params["max_radius_px"]))
        if plan is not None and (best is None or len(plan[0]) > len(best[1][0])):
            best = (cand, plan)
    if best is None:
        return None
    cand, (idx, z_reused) = best
    s = cand["signed_px"][idx]
    # the radii the source lacks, each end filled up to its first / last reused table
    s_new = _fill(lo, s[0], max_step_px) if s[0] > lo else np.zeros(0)
    s_top = -_fill(-hi, -s[-1], max_step_px)[::-1] if s[-1] < hi else np.zeros(0)
    built = np.concatenate([s_new, s_top])
    z_built = 1.0 / (1.0 / U - built / c)
    if s_new.size:
        z_built[0] = zmin  # exactly the ends, as a fresh bank's
    if s_top.size:
        z_built[-1] = zmax
    n_low = s_new.size
    s_all = np.concatenate([s_new, s, s_top])
    z_all = np.concatenate([z_built[:n_low], z_reused, z_built[n_low:]])
    src = np.concatenate([np.full(n_low, -1), idx, np.full(s_top.size, -1)])  # source table, -1: built
    keep = _prune(s_all, src >= 0, max_step_px)
    s_all, z_all, src = s_all[keep], z_all[keep], src[keep]
    if z_all.size < 2 or not np.all(np.diff(z_all) > 0) or not np.any(src >= 0):
        return None
    src_tables = _load_tables(cand, src[src >= 0])
    if src_tables is None:
        return None
    new_tables = iter(tabulate(z_built, np.abs(built)) if built.size else [])
    old_tables = iter(src_tables)
    g = int(params["offsets"])
    return {
        "depths_mm": torch.from_numpy(z_all),
        "coc_radius_px": torch.from_numpy(np.abs(s_all)),
        "offsets": torch.from_numpy((np.arange(g, dtype=np.float64) + 0.5) / g),
        "tables": [next(old_tables) if k >= 0 else next(new_tables) for k in src],
        "airy_px": torch.from_numpy(np.where(src >= 0, cand["airy_px"][np.maximum(src, 0)], airy)),
        "reused_from": cand["key"],
        "reused_tables": int(np.sum(src >= 0)),
    }


def _prune(s: np.ndarray, removable: np.ndarray, max_step: float) -> np.ndarray:
    """Which nodes to keep: a reused node goes where its neighbours are within ``max_step`` of each
    other without it (the ends, the focus plane and built nodes stay), so a chain of reuses, each
    adding the radii its lens newly needs, does not pile nodes up."""
    keep = np.ones(s.shape, dtype=bool)
    prev = 0
    for k in range(1, s.size - 1):
        nxt = k + 1
        if removable[k] and s[k] != 0.0 and s[nxt] - s[prev] <= max_step + 1e-12:
            keep[k] = False
        else:
            prev = k
    return keep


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


def _read_cache(path: Path) -> dict:
    """A cache entry, memory-mapped: a table's pages are read when it is first used (a frame uses a few
    dozen of a 4K bank's hundreds of tables, each stored at the bank's full support)."""
    data = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    note_mapped(data.get("tables", []))
    return data


def _save_cache(data: dict, path: Path, params: dict | None = None) -> bool:
    """The tables to ``path``, then a small sidecar (``psf-<key>.<family>.json``: the depths, signed
    radii and diffraction scales) through which a nearly equal lens finds them without reading them.
    Returns whether the tables were saved."""
    try:
        with atomic_path(path) as tmp:
            torch.save(data, tmp)
    except (OSError, ImageIOError, RuntimeError):
        # A read-only or full cache folder only costs the next build time (torch.save raises
        # RuntimeError when the disk fills; atomic_path removes the partial file).
        return False
    try:
        if params is None or "airy_px" not in data:
            return True
        depths = data["depths_mm"].double().numpy()
        side = {
            "cache_key": params["cache_key"],
            "depths_mm": depths.tolist(),
            "signed_px": data["table_signed_px"].double().tolist()
            if "table_signed_px" in data
            else _signed(
                depths, data["coc_radius_px"].double().numpy(), params["focus_distance_mm"]
            ).tolist(),
            "airy_px": data["airy_px"].double().tolist(),
        }
        with atomic_path(path.with_name(f"psf-{params['cache_key']}.{params['family']}.json")) as tmp:
            Path(tmp).write_text(json.dumps(side))
    except (OSError, ImageIOError, RuntimeError):
        pass  # (no sidecar: a nearly equal lens builds its own tables)
    return True
