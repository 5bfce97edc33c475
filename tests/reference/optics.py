"""Reference twins of :mod:`cinelens.optics.aperture`: the CoC polygon and the Fraunhofer PSF, computed
from the iris outline (:func:`cinelens.optics.aperture.aperture_vertices`) instead of its radial function
and without an FFT.
"""

from __future__ import annotations

import numpy as np

from cinelens.optics.aperture import ApertureShape, aperture_vertices, oversample_factor


def coc_kernel_reference(
    aperture: ApertureShape | int | None,
    radius_px: float,
    size: int,
    *,
    offset: tuple[float, float] = (0.0, 0.0),
    near: bool = False,
    samples: int = 64,
) -> np.ndarray:
    """Slow float64 twin of :func:`~cinelens.optics.aperture.coc_kernel`: point-in-polygon on
    ``samples²`` points a pixel.

    Uses :func:`aperture_vertices` and an even-odd crossing test, independent of the radial function.
    """
    verts = aperture_vertices(aperture) * radius_px
    if near:
        verts = -verts
    sub = (np.arange(size * samples) + 0.5) / samples - size / 2
    x = (sub - offset[0])[None, :]
    y = -(sub - offset[1])[:, None]
    x, y = np.broadcast_to(x, (sub.size, sub.size)), np.broadcast_to(y, (sub.size, sub.size))
    inside = np.zeros(x.shape, dtype=bool)
    vx, vy = verts[:, 0], verts[:, 1]
    for i in range(len(verts)):  # edges: a handful (reference only)
        x0, y0, x1, y1 = vx[i], vy[i], vx[(i + 1) % len(verts)], vy[(i + 1) % len(verts)]
        cond = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= cond & (x < xc)
    k = inside.reshape(size, samples, size, samples).sum(axis=(1, 3)).astype(np.float64)
    return k / k.sum()


def polygon_fourier_transform(vertices: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
    """Exact Fourier transform ``∫_P exp(-2πi q·x) dx`` of a polygon's indicator (float64 / complex128).

    By the divergence theorem (``exp(-2πi q·x) = div(i q / (2π|q|²) exp(-2πi q·x))``) the area integral is a
    sum over edges: ``F(q) = i / (2π |q|²) Σ_e (q·n_e) L_e exp(-2πi q·m_e) sinc(q·t_e)``, with ``n_e`` the
    outward normal, ``L_e`` the length, ``m_e`` the midpoint, ``t_e`` the edge vector and
    ``sinc(x) = sin(πx)/(πx)``. ``F(0)`` is the area.
    """
    v0 = vertices
    v1 = np.roll(vertices, -1, axis=0)
    t = v1 - v0
    m = 0.5 * (v0 + v1)
    nrm = np.stack([t[:, 1], -t[:, 0]], axis=1)  # outward for counter-clockwise, length L_e already
    q2 = qx**2 + qy**2
    acc = np.zeros(np.broadcast(qx, qy).shape, dtype=np.complex128)
    for e in range(len(vertices)):
        qn = qx * nrm[e, 0] + qy * nrm[e, 1]
        qt = qx * t[e, 0] + qy * t[e, 1]
        qm = qx * m[e, 0] + qy * m[e, 1]
        acc += qn * np.exp(-2j * np.pi * qm) * np.sinc(qt)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 1j / (2.0 * np.pi * q2) * acc
    x, y = vertices[:, 0], vertices[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return np.where(q2 == 0, area + 0j, out)


def fraunhofer_psf_reference(
    aperture: ApertureShape | int | None, size: int, scale_px: float, *, oversample: int | None = None
) -> np.ndarray:
    """Slow float64 twin of :func:`~cinelens.optics.aperture.fraunhofer_psf`: the exact polygon
    transform, no pupil rasterisation.

    The intensity ``|F(ν)|²`` is evaluated analytically at the same sub-pixel points and summed over
    pixel squares. It is the continuous pattern, so it differs from the FFT path only by the pupil's
    sampling and by the FFT folding the tail beyond the kernel back in (normalised over the kernel here).
    """
    o = oversample_factor(scale_px) if oversample is None else int(oversample)
    n = size * o
    c = (np.arange(n) - n // 2) / (o * scale_px)  # normalised pupil frequency per sub-sample
    qx = c[None, :]
    qy = -c[:, None]
    inten = np.abs(polygon_fourier_transform(aperture_vertices(aperture), qx, qy)) ** 2
    k = inten.reshape(size, o, size, o).sum(axis=(1, 3))
    return k / k.sum()
