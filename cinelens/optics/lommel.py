"""Lommel's defocused diffraction pattern of a circular aperture, and the Airy pattern it reduces to.

Potmesil, M., & Chakravarty, I. (1981), §2.4, equations (12)-(14) and (19), in the dimensionless
defocus ``u`` and radius ``v``; the series and their regions of convergence follow Born, M., &
Wolf, E., *Principles of Optics* (7th ed.), §8.8. :mod:`cinelens.optics.diffraction` maps a lens,
a depth and a wavelength to ``(u, v)``.

Everything here is normalised to the intensity at the focus of an in-focus point,
``I(0, 0) = 1`` (the paper's ``I/I0``). With that normalisation the total energy in a plane is
``∫0^∞ I(u, v) 2πv dv = 4π`` for every defocus ``u``.

Notes on the paper's text
-------------------------
* Eq. (13) writes the Lommel functions as ``V1, V2`` but eq. (14) is Born & Wolf's *U*-series
  ``U_n = Σ (-1)^s (u/v)^(n+2s) J_(n+2s)(v)``. It converges only usefully outside the geometric
  shadow (v > u); inside it (v < u) its terms grow before they fall. Inside we use B&W's
  V-series form (eq. 8.8 (27)): ``I = (2/u)^2 [1 + V0^2 + V1^2 - 2 V0 cos ψ - 2 V1 sin ψ]``,
  ``ψ = (u + v^2/u) / 2``, ``V_n = Σ (-1)^s (v/u)^(n+2s) J_(n+2s)(v)``.
* The observation for u = 0 is printed ``2 [J1(v)/v]^2``; the Airy pattern is ``[2 J1(v)/v]^2``
  (eq. (12)), which is what :func:`airy_intensity` returns.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from cinelens.budget import check_memory, format_number
from cinelens.errors import OptionError
from cinelens.optics._array import from_numpy, to_numpy

#: First zero of J1: the Airy pattern's first dark ring, in v units.
AIRY_FIRST_ZERO = 3.8317059702075125
#: Total energy ∫ I 2πv dv of every pattern with I(0, 0) = 1.
TOTAL_ENERGY = 4.0 * math.pi

# Numerical parameters of the series evaluation (see docs/psf.md, "Numerics").
_SMALL_U = 0.5  # below this, inside the shadow, Gauss-Legendre quadrature of the integral
_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)
_CHUNK = 16384  # points per vectorised batch (keeps the working arrays in cache)


# --------------------------------------------------------------------------------------------
# intensities


def _special():
    """scipy.special, imported on first use: its start-up (a few tenths of a second) is paid only by
    a process that computes a PSF, not by one that loads its tables from the cache."""
    from scipy import special

    return special


def airy_intensity(v):
    """The in-focus (Airy) pattern ``[2 J1(v) / v]^2``, normalised to 1 at v = 0.

    P&C 1981, eq. (12) (and the u = 0 case of eq. (13)).

    Parameters
    ----------
    v : float, array or tensor
        Dimensionless radius ``v = k (d / 2F) r`` (eq. (16)).

    Returns
    -------
    Same kind as ``v``: I / I0, in [0, 1].
    """
    ref, (va,) = to_numpy(v)
    va = np.abs(va)
    with np.errstate(invalid="ignore", divide="ignore"):
        j1 = _special().j1(va)
        out = np.where(va < 1e-6, 1.0 - va * va / 4.0, (2.0 * j1 / np.where(va == 0, 1, va)) ** 2)
    return from_numpy(out, ref, np.ndim(v) == 0 and ref is None)


def axial_intensity(u):
    """Intensity on the axis of a defocused point, ``[sin(u/4) / (u/4)]^2`` — P&C 1981, eq. (19)."""
    ref, (ua,) = to_numpy(u)
    out = np.sinc(ua / (4.0 * np.pi)) ** 2  # np.sinc(x) = sin(pi x) / (pi x)
    return from_numpy(out, ref, np.ndim(u) == 0 and ref is None)


def lommel_intensity(u, v, *, tol: float = 1e-10):
    """Defocused diffraction intensity of a point through a circular aperture, ``I(u, v) / I0``.

    P&C 1981, eq. (13), normalised so that ``lommel_intensity(0, 0) == 1``. Outside the
    geometric shadow (v > u) it sums the U-series of eq. (14); inside (v < u) Born & Wolf's
    V-series form; u = 0 is the Airy pattern (eq. (12)) and v = 0 the axial formula (eq. (19)),
    both exactly. The number of terms is chosen per point from u, v and ``tol``.

    Parameters
    ----------
    u : float, array or tensor
        Dimensionless defocus (eq. (15)); the pattern is symmetric in u, so ``|u|`` is used.
    v : float, array or tensor
        Dimensionless radius (eq. (16)); broadcast against ``u``.
    tol : float
        Target absolute error in ``I`` (the measured error against mpmath is below 1e-9 for
        u <= 1000, v <= 1.5 u + 50; see tests/test_diffraction.py).

    Returns
    -------
    Same kind as the inputs (torch on the device of the inputs), broadcast shape: I / I0 >= 0.
    """
    ref, (ua, va) = to_numpy(u, v)
    scalar = ref is None and np.ndim(u) == 0 and np.ndim(v) == 0
    ua, va = np.broadcast_arrays(np.abs(ua), np.abs(va))
    shape = ua.shape
    ua = ua.ravel()
    va = va.ravel()
    if not (np.all(np.isfinite(ua)) and np.all(np.isfinite(va))):
        raise OptionError("lommel_intensity", "non-finite u or v", "finite numbers")
    tiny_v = va < 1e-9
    if not tiny_v.any() and np.all(ua >= _SMALL_U):  # the common case: series only
        out = _lommel_series(ua, va, tol)
        np.maximum(out, 0.0, out=out)
        return from_numpy(out.reshape(shape), ref, scalar)
    out = np.empty(ua.shape, dtype=np.float64)
    zero_u = (ua < 1e-7) & ~tiny_v  # I(u, v) = Airy + O(u^2): exact to ~1e-14 here
    small = (ua < _SMALL_U) & (va <= ua) & ~tiny_v & ~zero_u
    rest = ~(tiny_v | zero_u | small)

    out[tiny_v] = np.sinc(ua[tiny_v] / (4.0 * np.pi)) ** 2  # P&C 1981, eq. (19)
    vz = va[zero_u]
    out[zero_u] = (2.0 * _special().j1(vz) / vz) ** 2  # eq. (12)
    if small.any():
        out[small] = _lommel_quadrature(ua[small], va[small])
    if rest.any():
        out[rest] = _lommel_series(ua[rest], va[rest], tol)
    np.maximum(out, 0.0, out=out)
    return from_numpy(out.reshape(shape), ref, scalar)


def _lommel_quadrature(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``|2 ∫0^1 J0(v ρ) exp(-i u ρ^2 / 2) ρ dρ|^2`` by 24-point Gauss-Legendre (small u, v only)."""
    rho = 0.5 * (_GL_X + 1.0)
    w = 0.5 * _GL_W
    arg = u[:, None] * rho[None, :] ** 2 / 2.0
    j0 = _special().j0(v[:, None] * rho[None, :])
    re = 2.0 * np.sum(w * j0 * np.cos(arg) * rho, axis=1)
    im = 2.0 * np.sum(w * j0 * np.sin(arg) * rho, axis=1)
    return re * re + im * im


def _series_orders(u: np.ndarray, v: np.ndarray, tol: float):
    """Per point: ratio t < 1, forward-recurrence term count, Miller start order, use-forward flag."""
    inside = v < u
    t = np.where(inside, v / u, u / v)
    # Error in I from an error d in the sums is about (2/u)^2 * 4 d: ask for d = tol u^2 / 16.
    d = np.maximum(tol * u * u / 16.0, 1e-17)
    with np.errstate(divide="ignore"):
        lt = np.log(np.minimum(t, 1.0 - 1e-16))
    m_fwd = np.ceil(np.log(d) / lt) + 2.0  # t^m < d
    cube = np.cbrt(v)
    m_miller = np.ceil(v + 12.0 * cube + 18.0)  # J_m(v) < 1e-17 beyond v + 11.6 v^(1/3) (Debye)
    forward = (m_fwd + 2.0 < v - 4.0 * cube) & (v > 8.0)
    return inside, t, m_fwd, m_miller, forward


def _lommel_series(u: np.ndarray, v: np.ndarray, tol: float) -> np.ndarray:
    inside, t, m_fwd, m_miller, forward = _series_orders(u, v, tol)
    out = np.empty_like(u)
    jobs = []
    for sel, m_count, sums in ((forward, m_fwd, _sums_forward), (~forward, m_miller, _sums_miller)):
        ids = np.flatnonzero(sel)
        if not ids.size:
            continue
        counts = np.minimum(m_count[ids], 32000).astype(np.int16)  # int16: numpy radix-sorts it
        order = np.argsort(counts, kind="stable")
        ids, counts = ids[order], counts[order]
        for start in range(0, ids.size, _CHUNK):
            jobs.append((sums, ids[start : start + _CHUNK], counts[start : start + _CHUNK]))

    def work(job):
        sums, idx, cnt = job
        uu, vv = u[idx], v[idx]
        s1, e2, j0 = sums(t[idx], vv, cnt)
        out[idx] = _combine(uu, vv, inside[idx], s1, e2, j0)

    threads = min(_threads(), len(jobs))
    if threads > 1:  # numpy releases the GIL inside each ufunc: chunks run in parallel
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(work, jobs))
    else:
        for job in jobs:
            work(job)
    return out


def _threads() -> int:
    """Worker threads for the series: ``$CINELENS_THREADS``, else the CPUs this process may use."""
    try:
        return max(1, int(os.environ.get("CINELENS_THREADS", "0")) or len(os.sched_getaffinity(0)))
    except (ValueError, AttributeError):
        return max(1, os.cpu_count() or 1)


def _combine(u, v, inside, s1, e2, j0):
    """I from the series sums: U-form outside the shadow, V-form inside."""
    c = (2.0 / u) ** 2
    # Outside the shadow: U1 = S1, U2 = -E2. P&C 1981, eqs. (13)-(14) (B&W 8.8 (25)).
    outside = c * (s1 * s1 + e2 * e2)
    if not inside.any():
        return outside
    # Inside: V0 = J0 + E2, V1 = S1. B&W 8.8 (27).
    psi = 0.5 * (u + v * v / u)
    v0 = j0 + e2
    ins = c * (1.0 + v0 * v0 + s1 * s1 - 2.0 * v0 * np.cos(psi) - 2.0 * s1 * np.sin(psi))
    return np.where(inside, ins, outside)


def _sums_forward(t, v, m_stop):
    """Series sums by upward recurrence from J0, J1 (stable while the order stays below v).

    Points are sorted by ``m_stop``; each leaves the working slice once its terms are done.
    """
    n = t.size
    fa = _special().j0(v)  # J_(m-1), m odd
    j0 = fa.copy()
    fb = _special().j1(v)  # J_m
    s1 = t * fb
    e2 = np.zeros(n)
    w = np.ones(n)  # (-1)^k t^(2k)
    wt = t.copy()  # (-1)^k t^(2k+1)
    mt2 = -t * t
    inv = 2.0 / v
    tmp = np.empty(n)
    stops = np.searchsorted(m_stop, np.arange(0, int(m_stop[-1]) + 3), side="right")
    lo = 0
    m = 1
    while lo < n:
        a, b, c = fa[lo:], fb[lo:], tmp[lo:]
        iv, ww, wwt, q = inv[lo:], w[lo:], wt[lo:], mt2[lo:]
        np.multiply(b, iv, out=c)
        c *= m
        np.subtract(c, a, out=a)  # a <- J_(m+1) = (2m/v) J_m - J_(m-1)
        ww *= q
        np.multiply(ww, a, out=c)
        e2[lo:] += c
        np.multiply(a, iv, out=c)
        c *= m + 1
        np.subtract(c, b, out=b)  # b <- J_(m+2)
        wwt *= q
        np.multiply(wwt, b, out=c)
        s1[lo:] += c
        m += 2
        lo = int(stops[m]) if m < stops.size else n
    return s1, e2, j0


def _sums_miller(t, v, m_start):
    """Series sums by Miller's downward recurrence, normalised with J0 + 2 Σ J_2k = 1.

    Each point starts at its own order ``m_start`` (the points are sorted by it); the sums are
    accumulated Horner-style on the way down so no power of t can underflow.
    """
    n = t.size
    t2 = t * t
    inv = 2.0 / np.maximum(v, 1e-300)
    f_hi = np.zeros(n)  # J_(m+1)
    f = np.zeros(n)  # J_m
    h_odd = np.zeros(n)
    h_even = np.zeros(n)
    norm = np.zeros(n)
    m_top = int(m_start.max())
    # start index per order: points with m_start >= m are the suffix from lo(m)
    lo = n
    for m in range(m_top, 0, -1):
        while lo > 0 and m_start[lo - 1] >= m:
            lo -= 1
            f[lo] = 1e-200
        sl = slice(lo, n)
        fm = f[sl]
        if m & 1:
            h_odd[sl] = fm - t2[sl] * h_odd[sl]
        else:
            h_even[sl] = fm - t2[sl] * h_even[sl]
            norm[sl] += 2.0 * fm
        f_lo = inv[sl] * m * fm - f_hi[sl]  # J_(m-1) = (2m/v) J_m - J_(m+1)
        f_hi[sl] = fm
        f[sl] = f_lo
        if (m & 15) == 0:
            big = np.abs(f_lo) > 1e200
            if big.any():
                k = np.flatnonzero(big) + lo
                for arr in (f, f_hi, h_odd, h_even, norm):
                    arr[k] *= 1e-200
    norm += f
    scale = 1.0 / norm
    j0 = f * scale
    s1 = t * h_odd * scale
    e2 = -t2 * h_even * scale
    return s1, e2, j0


# --------------------------------------------------------------------------------------------
# energy


def encircled_energy_airy(v):
    """Fraction of the Airy pattern's energy inside radius v: ``1 - J0(v)^2 - J1(v)^2`` (Rayleigh)."""
    ref, (va,) = to_numpy(v)
    out = 1.0 - _special().j0(va) ** 2 - _special().j1(va) ** 2
    return from_numpy(out, ref, np.ndim(v) == 0 and ref is None)


def encircled_energy(u: float, v_edges, *, dv_max: float = 1.0, nodes: int = 5) -> np.ndarray:
    """Fraction of the energy of the pattern at defocus ``u`` inside each radius of ``v_edges``.

    ``E(v) = ∫0^v I(u, s) 2πs ds / 4π`` by composite Gauss-Legendre quadrature on sub-intervals
    no wider than ``dv_max`` (the fringes have a period of about π in v).

    Parameters
    ----------
    u : float
        Dimensionless defocus.
    v_edges : (M,) array
        Ascending radii, v units, starting anywhere >= 0.

    Returns
    -------
    (M,) float64 array: E at each edge (E(0) = 0, E(∞) = 1).
    """
    v_edges = np.asarray(v_edges, dtype=np.float64)
    edges = np.concatenate([[0.0], v_edges]) if v_edges[0] > 0 else v_edges
    pieces = annulus_energy(np.full(edges.size - 1, float(u)), edges[:-1], edges[1:], dv_max, nodes)
    e = np.concatenate([[0.0], np.cumsum(pieces)])
    return e[-v_edges.size :]


def annulus_energy(u, v0, v1, dv_max: float = 1.0, nodes: int = 5, *, wide: tuple[float, int] | None = None):
    """∫_{v0}^{v1} I(u, s) 2πs ds / 4π for each interval (u, v0, v1 arrays of equal length).

    Composite Gauss-Legendre: sub-intervals no wider than ``dv_max`` with ``nodes`` points;
    with ``wide = (dv_wide, nodes_wide)``, intervals wider than ``dv_wide`` use sub-intervals of
    up to ``dv_wide`` with ``nodes_wide`` points instead (9 points on 6 v units integrate the
    fringes, period about π, to ~1e-12).
    """
    u = np.asarray(u, dtype=np.float64)
    v0 = np.asarray(v0, dtype=np.float64)
    v1 = np.asarray(v1, dtype=np.float64)
    width = v1 - v0
    groups = [(np.ones(u.size, dtype=bool), dv_max, nodes)]
    if wide is not None:
        is_wide = width > wide[0]
        groups = [(~is_wide, dv_max, nodes), (is_wide, wide[0], wide[1])]
    counts = []
    for sel, dv, nn in groups:
        idx = np.flatnonzero(sel)
        with np.errstate(all="ignore"):
            n_sub = np.maximum(1.0, np.ceil(width[idx] / dv))
        counts.append((idx, n_sub, nn))
    points = float(sum(np.sum(n) * nn for _, n, nn in counts))
    # about six float64 arrays per quadrature point: refuse before allocating what cannot be held
    check_memory("the diffraction PSF", f"its {format_number(points)} integration points", 48.0 * points)
    us, ss, ws, owners = [], [], [], []
    for idx, n_sub, nn in counts:
        if not idx.size:
            continue
        n_sub = n_sub.astype(np.int64)
        owner = np.repeat(idx, n_sub)
        first = np.repeat(np.cumsum(n_sub) - n_sub, n_sub)
        k = np.arange(owner.size) - first
        h = width[owner] / np.repeat(n_sub, n_sub)
        a = v0[owner] + k * h
        x, w = np.polynomial.legendre.leggauss(nn)
        s_ = a[:, None] + 0.5 * h[:, None] * (x[None, :] + 1.0)
        us.append(np.repeat(u[owner], nn))
        ss.append(s_.ravel())
        ws.append((0.5 * h[:, None] * w[None, :] * s_).ravel())
        owners.append(np.repeat(owner, nn))
    ii = lommel_intensity(np.concatenate(us), np.concatenate(ss))
    weights = np.concatenate(ws) * ii * (2.0 * np.pi / TOTAL_ENERGY)
    return np.bincount(np.concatenate(owners), weights=weights, minlength=u.size)
