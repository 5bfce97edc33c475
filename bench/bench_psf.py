"""PSF benchmarks: Lommel evaluation speed and accuracy, and PSF bank build time."""

from __future__ import annotations

import math
import statistics
import tempfile
import time


def _mp_lommel(u: float, v: float) -> float:
    import mpmath as mp

    with mp.workdps(120):
        u, v = mp.mpf(u), mp.mpf(v)
        m_max = int(v + 14 * mp.cbrt(v) + 40)
        j = [mp.besselj(0, v), mp.besselj(1, v)]
        for m in range(1, m_max):
            j.append(2 * m / v * j[m] - j[m - 1])
        inside = v < u
        t = v / u if inside else u / v

        def s(n):
            return mp.fsum((-1) ** k * t ** (n + 2 * k) * j[n + 2 * k] for k in range((m_max - n) // 2))

        if inside:
            v0, v1 = s(0), s(1)
            psi = (u + v * v / u) / 2
            return float((2 / u) ** 2 * (1 + v0**2 + v1**2 - 2 * v0 * mp.cos(psi) - 2 * v1 * mp.sin(psi)))
        return float((2 / u) ** 2 * (s(1) ** 2 + s(2) ** 2))


def run(report) -> None:
    import numpy as np

    from cinelens.camera import Filmback, Lens
    from cinelens.focus import build_psf_bank
    from cinelens.optics.diffraction import encircled_energy, lommel_intensity

    rng = np.random.default_rng(0)
    n = 200_000 if report.quick else 1_000_000
    u = np.full(n, 500.0)
    v = rng.uniform(0.0, 1.5 * 500 + 50, n)
    lommel_intensity(u[:1000], v[:1000])
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        lommel_intensity(u, v)
        times.append(time.perf_counter() - t0)
    rate = n / statistics.median(times)
    report.add(
        "lommel_intensity evaluations at u = 500, v in [0, 800]",
        rate,
        "1/s",
        target=1e6,
        better="higher",
        note=f"numpy float64, {n:,} points, median of 3",
    )
    uu = rng.uniform(0, 1000, n)
    vv = rng.uniform(0, 1, n) * (1.5 * uu + 50)
    t0 = time.perf_counter()
    lommel_intensity(uu, vv)
    report.add(
        "lommel_intensity evaluations, u in [0, 1000], v in [0, 1.5u + 50]",
        n / (time.perf_counter() - t0),
        "1/s",
        note="one call",
    )

    pts = [
        (1000.0, 1000.0005),
        (1000.0, 999.9995),
        (500.0, 760.0),
        (700.0, 650.0),
        (37.0, 37.0009),
        (3.0, 1.0),
        (250.0, 50.0),
        (937.56, 878.57),
    ]
    err = max(abs(lommel_intensity(a, b) - _mp_lommel(a, b)) for a, b in pts)
    report.add(
        "lommel_intensity max abs error vs mpmath (8 points incl. v = u ± 1e-3)",
        err,
        "",
        target=1e-6,
        note="120-digit B&W series",
    )
    e = max(
        abs(encircled_energy(x, [x + 20000.0])[0] + 2 / (math.pi * (x + 20000.0)) - 1)
        for x in (0.0, 10.0, 100.0, 674.0, 1000.0)
    )
    report.add("energy ∫2πv I dv / 4π, max deviation from 1 over u", e, "", target=1e-3)

    lens = Lens(55.0, 5.6, 290.0)
    width = 256 if report.quick else 512
    film = Filmback(30.0, 30.0, width, width)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        bank = build_psf_bank(lens, film, 270.0, 1000.0, cache_dir=tmp)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        build_psf_bank(lens, film, 270.0, 1000.0, cache_dir=tmp)
        warm = time.perf_counter() - t0
    mb = sum(t.numel() for t in bank.tables) * 4 / 1e6
    note = (
        f"55 mm f/5.6 at 290 mm, 270-1000 mm, {width}x{width} on 30 mm, lommel, "
        f"{len(bank.tables)} depths x 4 offsets, tables up to {max(bank.sizes)} px, {mb:.0f} MB"
    )
    report.add("PSF bank build, paper's hardest setting, cold", cold, "s", target=5.0, note=note)
    report.add("PSF bank load from the disk cache", warm, "s", target=0.2)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        uni = build_psf_bank(lens, film, 270.0, 1000.0, cache_dir=tmp, spacing="uniform")
        report.add(
            "PSF bank build, paper's 10 mm uniform spacing, cold",
            time.perf_counter() - t0,
            "s",
            note=f"{len(uni.tables)} depths (the paper: 73)",
        )
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        build_psf_bank(lens, film, 270.0, 1000.0, cache_dir=tmp, model="disk")
        report.add("PSF bank build, disk model, cold", time.perf_counter() - t0, "s")
