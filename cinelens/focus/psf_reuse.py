"""PSF-bank reuse across nearly equal lenses (P&C 1981, §3.2; docs/focus.md, "Bank reuse").

A table is a function of the sample's signed CoC radius s (eq. (8) / 2, negative in front of the focus
plane) and, for the Lommel model, of the diffraction scale v (eqs. (16), (18)) — not of the lens's focal
length or focus distance as such. A bank of the same family (:func:`bank_family`: every build parameter
but the lens and the depth range) can therefore lend its tables to another lens
(:mod:`cinelens.focus.psf_bank` says when):

* :func:`near_bank`: the new lens's own depths, each given an existing table whose radius is within
  :data:`REUSE_TOL_PX` of the radius the new lens has there; the whole bank or nothing.
* :func:`reindexed_bank`: each existing table moved to the depth where the new lens gives it the same
  radius, ``z = 1 / (1/U - s / c)`` from ``s = c (1/U - 1/z)``, ``c = (d / 2) D / pitch``; only the radii
  the old bank lacks are built.

Candidates are banks in memory (a sequence's last frames), then the disk cache's sidecars
(:func:`sidecar`), read through :class:`cinelens.cache.EntryFolder`.

The signed radii here are the banks' own radii (:meth:`cinelens.camera.Lens.coc_radius_px`, as stored)
with the sign of their side of the focus plane (:func:`_signed`), and ``c`` is the scale of those radii
(:func:`_radius_scale`), so that a table and the depth it is moved to agree to the rounding of the
radii the bank stores.
"""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import torch

from cinelens.cache import EntryFolder, read_tensors
from cinelens.camera import Filmback, Lens
from cinelens.focus.depth_spacing import radius_nodes, step_at
from cinelens.optics.thin_lens import Film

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
REUSABLE_MODELS = {"lommel": True, "disk": False, "gaussian": False, "polygon": False}


def bank_family(params: dict) -> str:
    """The hash of every build parameter but the lens's focal length, f-number, focus and depth range."""
    fam = {k: v for k, v in params.items() if k not in (*_LENS_FIELDS, "cache_key", "family")}
    return hashlib.sha256(json.dumps(fam, sort_keys=True).encode()).hexdigest()[:16]


def _radius_scale(lens: Lens, filmback: Filmback, film: Film) -> float:
    """c, px·mm: the signed CoC radius is ``s(z) = c (1/U - 1/z)`` (eq. (8) / 2, similar triangles).

    The scale of the bank's own radii, read off :meth:`~cinelens.camera.Lens.coc_radius_px` at 2U
    (where ``|1/U - 1/z| = 0.5 / U`` exactly). It is :meth:`~cinelens.camera.Lens.coc_scale_px` up to the
    rounding of the other order of operations; that one would move re-indexed depths by an ulp.
    """
    U = lens.focus_distance_mm
    return float(lens.coc_radius_px(2.0 * U, filmback, film)) / (0.5 / U)


def _signed(depths: np.ndarray, radii: np.ndarray, focus_mm: float) -> np.ndarray:
    """A bank's stored (unsigned) CoC radii, px, with the sign of their side of the focus plane: negative
    in front (z < U). The sign of :meth:`~cinelens.camera.Lens.signed_coc_radius_px`, on the radii as
    stored (in memory and in the sidecars), not derived again."""
    return np.where(depths < focus_mm, -radii, radii)


def _candidates(params: dict, sources: list, store: EntryFolder | None) -> list[dict]:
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
    for meta in store.sidecars(params["family"]) if store is not None else ():
        try:
            depths = np.asarray(meta["depths_mm"], dtype=np.float64)
            out.append(
                {
                    "key": meta["cache_key"],
                    "depths_mm": depths,
                    "signed_px": np.asarray(meta["signed_px"], dtype=np.float64),
                    "airy_px": np.asarray(meta["airy_px"], dtype=np.float64),
                    "path": store.entry(meta["cache_key"]),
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
        data = read_tensors(cand["path"])
        return [data["tables"][int(k)] for k in idx]
    except Exception:  # noqa: BLE001 - a missing or corrupt entry: build afresh
        return None


def near_bank(lens, filmback, film, depths, radii, params, sources, store):
    """This lens's own bank made of a nearly equal lens's tables, or None.

    Parameters
    ----------
    lens, filmback, film : the new lens, its raster and film convention.
    depths, radii : (K,) float64 arrays
        The depths a fresh bank would have (:func:`depth_nodes`), mm, and the CoC radius at each, px.
    params : dict
        The new bank's build parameters (``family`` and ``cache_key`` among them).
    sources, store : banks in memory to try first, then the disk cache's sidecars (an
        :class:`~cinelens.cache.EntryFolder`, or None without a cache).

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
    cands = _candidates(params, sources, store)
    if not cands:
        return None
    s_new = _signed(
        np.asarray(depths, dtype=np.float64), np.asarray(radii, dtype=np.float64), lens.focus_distance_mm
    )
    wavelengths = np.asarray(params["wavelengths_nm"], dtype=np.float64)
    airy = lens.airy_radius_px(filmback, film, float(np.max(wavelengths)))
    uses_airy = REUSABLE_MODELS[params["model"]]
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


def _fill(a: float, b: float, max_step: float, relative_step: float = 0.0) -> np.ndarray:
    """Signed radii from ``a`` up to (not including) ``b``, as a fresh bank spaces them
    (:func:`~cinelens.focus.depth_spacing.radius_nodes`: at most ``max_step`` apart, ``relative_step`` of
    the radius beyond 25 px), with 0 a node where the interval crosses it (the radius's kink at the focus
    plane)."""
    cuts = [a, 0.0, b] if a < 0.0 < b else [a, b]
    out = []
    for x, y in zip(cuts[:-1], cuts[1:], strict=True):
        if relative_step <= 0:
            n = max(1, int(math.ceil((y - x) / max_step - 1e-9)))
            out.extend(np.linspace(x, y, n + 1)[:-1].tolist())
            continue
        lo, hi = min(abs(x), abs(y)), max(abs(x), abs(y))
        mag = radius_nodes(lo, hi, max_step, relative_step) if hi > lo else np.array([lo, hi])
        sign = -1.0 if x < 0.0 or y < 0.0 else 1.0
        nodes = np.sort(sign * mag)  # ascending from x to y
        nodes[0], nodes[-1] = x, y
        out.extend(nodes[:-1].tolist())
    return np.asarray(out, dtype=np.float64)


def reindexed_bank(lens, filmback, film, zmin, zmax, params, sources, store, steps, tabulate):
    """The tables of a nearly equal lens's bank at this lens's depths, plus the radii it lacks, or None.

    Parameters
    ----------
    lens, filmback, film : the new lens, its raster and film convention.
    zmin, zmax : float
        The depth range to cover, mm.
    params : dict
        The new bank's build parameters (``family`` and ``cache_key`` among them).
    sources : list of PsfBank
        Banks in memory to try first; then the sidecars of the disk cache ``store`` (an
        :class:`~cinelens.cache.EntryFolder`, or None without a cache).
    steps : dict
        The spacing of neighbouring radii: ``max_step_px`` px and ``relative_step`` (the new nodes keep
        it, as :func:`~cinelens.focus.depth_spacing.radius_nodes` spaces a fresh bank's).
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
    pattern moved by at most :data:`REUSE_TOL_PX`. Nodes are never farther apart in radius than in a
    fresh bank; the focus plane is a node whenever the range crosses it. The nodes
    are not a fresh bank's, so the output differs from one by up to the bank's interpolation error.
    """
    cands = _candidates(params, sources, store)
    if not cands:
        return None
    U, F = lens.focus_distance_mm, lens.focal_length_mm
    c = _radius_scale(lens, filmback, film)
    if not (math.isfinite(c) and c > 0):
        return None
    lo, hi = c * (1.0 / U - 1.0 / zmin), c * (1.0 / U - 1.0 / zmax)
    wavelengths = np.asarray(params["wavelengths_nm"], dtype=np.float64)
    airy = lens.airy_radius_px(filmback, film, float(np.max(wavelengths)))
    uses_airy = REUSABLE_MODELS[params["model"]]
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
    step, rel = steps["max_step_px"], steps["relative_step"]
    s_new = _fill(lo, s[0], step, rel) if s[0] > lo else np.zeros(0)
    s_top = -_fill(-hi, -s[-1], step, rel)[::-1] if s[-1] < hi else np.zeros(0)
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
    keep = _prune(s_all, src >= 0, step, rel)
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


def _prune(s: np.ndarray, removable: np.ndarray, max_step: float, relative_step: float = 0.0) -> np.ndarray:
    """Which nodes to keep: a reused node goes where its neighbours are as close as a fresh bank's
    spacing allows without it (:func:`~cinelens.focus.depth_spacing.step_at` the smaller radius; the
    ends, the focus plane and built nodes stay), so a chain of reuses, each adding the radii its lens
    newly needs, does not pile nodes up."""
    keep = np.ones(s.shape, dtype=bool)
    prev = 0
    for k in range(1, s.size - 1):
        nxt = k + 1
        allowed = step_at(min(abs(s[prev]), abs(s[nxt])), max_step, relative_step)
        if removable[k] and s[k] != 0.0 and s[nxt] - s[prev] <= allowed + 1e-12:
            keep[k] = False
        else:
            prev = k
    return keep


def sidecar(data: dict, params: dict) -> dict | None:
    """What a nearly equal lens needs to find a saved bank's tables without reading them: its cache key,
    depths (mm), signed table radii and diffraction scales (px); None for a bank without ``airy_px``.
    Written beside the entry as ``psf-<key>.<family>.json``
    (:meth:`~cinelens.cache.EntryFolder.write_sidecar`)."""
    if "airy_px" not in data:
        return None
    depths = data["depths_mm"].double().numpy()
    return {
        "cache_key": params["cache_key"],
        "depths_mm": depths.tolist(),
        "signed_px": data["table_signed_px"].double().tolist()
        if "table_signed_px" in data
        else _signed(depths, data["coc_radius_px"].double().numpy(), params["focus_distance_mm"]).tolist(),
        "airy_px": data["airy_px"].double().tolist(),
    }
