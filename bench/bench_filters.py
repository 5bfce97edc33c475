"""Filter benchmarks: star / diffraction filters and lens distortion on a 1920x1080 frame.

Targets: star filter under 1 s with its kernel cached; `filter diffraction` under 1 s at 1080p for any
setting, kernel built; distortion under 0.5 s. Timings are the median of
several runs, on one torch CPU thread (the kernel builds' own setting; docs/benchmarks.md has the figures).
"""

from __future__ import annotations

import statistics
import time


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(report) -> None:
    import torch

    from cinelens.camera.lens import ApertureShape
    from cinelens.filters import (
        BrownConrady,
        KernelCache,
        diffraction_filter,
        distort_image,
        star_filter,
        star_kernel,
        undistort_image,
    )
    from cinelens.filters.distortion import _MAP_CACHE
    from cinelens.optics.aperture import fraunhofer_psf, pattern_scale_px
    from cinelens.threads import torch_threads

    with torch_threads(1, report.device):
        dev = torch.device(report.device)
        h, w = (540, 960) if report.quick else (1080, 1920)
        reps = 2 if report.quick else 5
        g = torch.Generator().manual_seed(7)
        img = (torch.rand(1, 3, h, w, generator=g) * 0.05).to(dev)
        for y, x in ((h // 2, w // 2), (h // 4, w // 3), (3 * h // 4, 2 * w // 3)):
            img[0, :, y, x] = 2000.0  # street lamps
        cache = KernelCache()
        iris = ApertureShape(6, 15.0)
        length = 0.04 * w
        kw = dict(
            strength=0.1,
            rotation_deg=15.0,
            length_px=length,
            spacing_px=length / 25,
            aperture=iris,
            scale_px=pattern_scale_px(550, 8, 36.0 / w),
            cache=cache,
        )

        t0 = time.perf_counter()
        k = star_kernel(6, **{x: kw[x] for x in kw if x != "strength"}, strength=0.1, device=dev)
        build = time.perf_counter() - t0
        report.add(
            "star kernel build (6-point, 21 wavelengths)",
            build,
            "s",
            note=f"{k.shape[-1]}x{k.shape[-1]} px, spike {length:.0f} px; then cached in memory/disk",
        )
        star_filter(img, 6, **kw)  # warm: kernel spectrum for this frame size
        t = _median_time(lambda: star_filter(img, 6, **kw), reps)
        report.add(
            f"star filter {w}x{h}, kernel cached",
            t,
            "s",
            target=1.0,
            note=f"FFT convolution, {k.shape[-1]} px kernel, median of {reps}",
        )
        inner = torch.zeros_like(img)  # light inside the frame: a black margin as wide as the kernel
        mg = k.shape[-1] // 2 + 1
        inner[..., mg:-mg, mg:-mg] = img[..., mg:-mg, mg:-mg]
        out = star_filter(inner, 6, **kw, border="zero")
        err = abs(float(out.double().sum()) / float(inner.double().sum()) - 1.0)
        report.add(
            "star filter energy error (zero border)",
            err,
            "",
            target=1e-5,
            note="abs(sum out / sum in - 1), float32 FFT",
        )

        diffraction_filter(img, iris, scale_px=4.0, size=127, cache=cache)
        t = _median_time(lambda: diffraction_filter(img, iris, scale_px=4.0, size=127, cache=cache), reps)
        report.add(f"diffraction filter {w}x{h}, 127 px kernel cached", t, "s", note=f"median of {reps}")

        # `cinelens filter diffraction` (kernel built, not cached: one CLI run) at its defaults (6 blades,
        # f/8, a 36 mm gate, 127 px kernel) and at the extremes its flags allow on a 1080p frame: f/1 (a
        # sub-pixel pattern), f/64, and --scale 301 (the Airy ring of 380 nm at the kernel's edge).
        # Target 1 s at 1080p for any setting (the colour-science import of the spectral weights is paid
        # once per process, by the star rows above here).
        cases = [("defaults", 480, 270, ApertureShape(6), pattern_scale_px(550, 8, 36.0 / 480))]
        cases += [
            (name, 1920, 1080, ap, sc)
            for name, ap, sc in (
                ("defaults", ApertureShape(6), pattern_scale_px(550, 8, 36.0 / 1920)),
                ("f/1", ApertureShape(6), pattern_scale_px(550, 1, 36.0 / 1920)),
                ("f/64", ApertureShape(6), pattern_scale_px(550, 64, 36.0 / 1920)),
                ("--scale 301, 5 curved blades", ApertureShape(5, 10.0, 0.3), 301.0),
            )
        ]
        for name, fw, fh, ap, sc in cases:
            frame = (torch.rand(1, 3, fh, fw, generator=g) * 0.05).to(dev)
            frame[0, :, fh // 2, fw // 2] = 2000.0
            t = _median_time(
                lambda frame=frame, ap=ap, sc=sc: diffraction_filter(
                    frame, ap, scale_px=sc, size=127, cache=None
                ),
                reps,
            )
            report.add(
                f"filter diffraction {name} {fw}x{fh} (kernel built)",
                t,
                "s",
                target=1.0 if fw == 1920 else None,
                note=f"Airy radius {0.6098 * sc:.3g} px; 21 wavelengths, median of {reps}"
                + ("; sub-pixel fast path" if 0.6098 * sc * 780 / 550 < 0.5 else ""),
            )

        model = BrownConrady(-0.05, 0.01, 0.0, 0.0005, -0.0005)
        _MAP_CACHE.clear()
        t0 = time.perf_counter()
        distort_image(img, model)
        cold = time.perf_counter() - t0
        report.add(
            f"distortion {w}x{h}, first frame (map built)",
            cold,
            "s",
            note="Newton inverse on an 8 px grid + bilinear map upsampling",
        )
        t = _median_time(lambda: distort_image(img, model), reps)
        report.add(
            f"distortion {w}x{h}, map cached",
            t,
            "s",
            target=0.5,
            note=f"bicubic, supersample auto (1 here), median of {reps}",
        )
        yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
        smooth = (
            (0.5 + 0.3 * torch.sin(9 * xx) * torch.cos(7 * yy))[None, None].expand(1, 3, h, w).contiguous()
        )
        back = undistort_image(distort_image(smooth.to(dev), model), model)
        m = h // 10
        rt = float((back.cpu() - smooth)[..., m:-m, m:-m].abs().max())
        report.add(
            "distort then undistort, max error (interior)",
            rt,
            "",
            target=0.01,
            note="smooth test image in [0.2, 0.8]",
        )

        from cinelens.camera import Filmback, Lens
        from cinelens.focus import build_psf_bank

        lens = Lens(50.0, 1.4, 3000.0, aperture=iris)
        fb = Filmback(36.0, 20.25, w, h)
        t0 = time.perf_counter()
        bank = build_psf_bank(lens, fb, 500.0, 100000.0, model="polygon", cache=False)
        report.add(
            f"polygon PSF bank {w}x{h}, f/1.4, 0.5-100 m",
            time.perf_counter() - t0,
            "s",
            note=f"{len(bank.tables)} tables x 4 offsets, CoC up to {float(bank.coc_radius_px.max()):.0f} px",
        )

        t = _median_time(lambda: fraunhofer_psf(iris, 255, 4.0), reps)
        report.add(
            "Fraunhofer PSF of a 6-blade iris, 255 px, one wavelength",
            t,
            "s",
            note="squared modulus of FFT(pupil)",
        )
