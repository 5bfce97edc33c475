"""Focus-processor benchmarks: the batched eq. (20) beside the per-sample reference.

Input: a synthetic stand-in for the paper's samples (§4): a (2 res + 1)^2 grid over the frame (1025 x 1025
at 512 x 512, the paper's own sample grid) with the paper's depth layout: a sphere of radius 20 mm whose
front is at 290 mm, a cube face receding from 520 to 600 mm, a background at 980 mm; 55 mm lens, 30 mm
gate. Timings are wall-clock on a shared machine (other engineers' jobs run beside it): read them as
upper bounds; the processor runs with one torch thread (``FocusOptions.threads``, see its docstring).
Peak memory is the process's peak resident set during the case (Linux VmHWM, reset before
each case through /proc/self/clear_refs), and on CUDA torch's peak allocation.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import torch

from cinelens.camera import Camera, Filmback, Lens, Shutter
from cinelens.samples.buffer import SampleBuffer


def paper_standin(
    res: int = 512, n: int | None = None, *, device="cpu", motion_px: float = 0.0
) -> SampleBuffer:
    """The paper-layout stand-in: ``n x n`` samples (default ``2 res + 1``) on a ``res x res`` raster.

    With ``motion_px`` the cube slides right by that many px over the shutter and recedes by 40 mm.
    """
    n = 2 * res + 1 if n is None else n
    s = torch.linspace(0, res, n, dtype=torch.float64, device=device)
    Y, X = torch.meshgrid(s, s, indexing="ij")
    X, Y = X.flatten(), Y.flatten()
    u, v = X / res, Y / res
    depth = torch.full_like(X, 980.0)
    rgb = torch.stack([0.15 + 0.05 * torch.sin(40 * u), 0.25 + 0.05 * torch.sin(30 * v), 0.6 + 0 * u], 1)
    cube = (u > 0.40) & (u < 0.85) & (v > 0.30) & (v < 0.78)
    depth = torch.where(cube, 520.0 + 80.0 * (u - 0.40) / 0.45, depth)
    chk = ((u * 16).floor() + (v * 16).floor()) % 2
    rgb = torch.where(
        cube[:, None], torch.stack([0.2 + 0.6 * chk, 0.3 + 0 * u, 0.2 + 0.5 * (1 - chk)], 1), rgb
    )
    rho2 = ((u - 0.32) ** 2 + (v - 0.45) ** 2) / 0.12**2
    sph = rho2 < 1
    depth = torch.where(sph, 310.0 - 20.0 * torch.sqrt((1 - rho2).clamp(min=0)), depth)
    rgb = torch.where(
        sph[:, None], torch.stack([0.45 + 0.1 * torch.sin(90 * u), 0.25 + 0 * u, 0.1 + 0 * u], 1), rgb
    )
    w = torch.full_like(X, (res / (n - 1)) ** 2)
    kw = {}
    if motion_px:
        mv = torch.zeros(len(X), 2, dtype=torch.float64, device=device)
        mv[cube, 0] = motion_px
        d_close = torch.where(cube, depth + 40.0, depth)
        kw = dict(
            motion=mv.float(), depth_open=depth.float(), depth_close=d_close.float(), shutter=(0.0, 1.0)
        )
    return SampleBuffer(
        torch.stack([X, Y], 1).float(),
        rgb.float(),
        depth.float(),
        torch.zeros(len(X), dtype=torch.int32, device=device),
        res,
        res,
        weight=w.float(),
        **kw,
    )


def paper_camera(res: int, f_number: float = 5.6, focus_mm: float = 290.0, shutter=(0.0, 0.0)) -> Camera:
    return Camera(Lens(55.0, f_number, focus_mm), Filmback(30.0, 30.0, res, res), Shutter(*shutter))


class _Peak:
    """Peak memory of a block: VmHWM (reset first) on Linux, torch's peak on CUDA."""

    def __init__(self, device: str):
        self.device = device

    def __enter__(self):
        import gc

        gc.collect()
        try:  # hand freed heap back to the OS, so the peak measures this case, not earlier ones
            import ctypes

            ctypes.CDLL("libc.so.6").malloc_trim(0)
        except (OSError, AttributeError):
            pass
        self.base_mb = _rss_mb()
        try:
            Path("/proc/self/clear_refs").write_text("5")
        except OSError:
            pass
        if self.device.startswith("cuda"):
            torch.cuda.reset_peak_memory_stats()
        return self

    def __exit__(self, *exc):
        self.rss_mb = _hwm_mb()
        self.cuda_mb = torch.cuda.max_memory_allocated() / 2**20 if self.device.startswith("cuda") else None


def _status_mb(field: str) -> float:
    """A ``/proc/self/status`` memory field (``VmRSS``, ``VmHWM``) in MB, or NaN where there is none."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return float(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def _rss_mb() -> float:
    return _status_mb("VmRSS")


def _hwm_mb() -> float:
    hwm = _status_mb("VmHWM")
    if hwm == hwm:  # not NaN
        return hwm
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _sync(device):
    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


def _time(fn, device, repeat: int = 1):
    best = math.inf
    out = None
    for _ in range(repeat):
        _sync(device)
        t0 = time.perf_counter()
        out = fn()
        _sync(device)
        best = min(best, time.perf_counter() - t0)
    return best, out


def _paper_case(res: int, device, f_number: float = 5.6, buf=None, **bank_kw):
    """The paper-layout frame at ``res`` (``buf``: its samples, if already built): (run one frame, its
    samples, its bank)."""
    from cinelens.focus import FocusProcessor

    buf = paper_standin(res, device=device) if buf is None else buf
    cam = paper_camera(res, f_number)
    bank = _bank(cam.lens, res, buf, device=device, **bank_kw)
    proc = FocusProcessor(mode="paper", bank=bank)
    return (lambda: proc(buf, cam)), buf, bank


def _alternate(small, big, device, repeat: int = 3):
    """Best times of ``small()`` and ``big()``, run in turn ``repeat`` times each."""
    ts, tb = math.inf, math.inf
    for _ in range(repeat):
        ts = min(ts, _time(small, device)[0])
        tb = min(tb, _time(big, device)[0])
    return ts, tb


def _bank(lens, res, buf, film="fixed-fov", device="cpu", **kw):
    from cinelens.focus import build_psf_bank

    d = [buf.depth, buf.depth_open, buf.depth_close]
    return build_psf_bank(
        lens,
        Filmback(30.0, 30.0, res, res),
        float(min(x.min() for x in d)),
        float(max(x.max() for x in d)),
        film=film,
        device=device,
        **kw,
    )


def _mem_note(peak: _Peak) -> str:
    extra = peak.rss_mb - peak.base_mb
    s = f"peak RSS {peak.rss_mb:.0f} MB (+{extra:.0f} MB over {peak.base_mb:.0f} MB before)"
    if peak.cuda_mb is not None:
        s += f", CUDA peak {peak.cuda_mb:.0f} MB"
    return s


def run(report) -> None:
    from cinelens.focus import FocusProcessor
    from tests._splat_util import splat_arrays
    from tests.reference.focus import reference_splat

    dev = report.device
    quick = report.quick
    res = 128 if quick else 512
    buf = paper_standin(res, device=dev)
    cam = paper_camera(res)
    t_bank, bank = _time(lambda: _bank(cam.lens, res, buf, device=dev), dev)
    report.add(
        f"PSF bank build {res}² f/5.6 @290 (lommel, {len(bank.tables)} tables)",
        t_bank,
        "s",
        note="built once per lens setting; cached on disk by the renderer",
    )
    proc = FocusProcessor(mode="paper", bank=bank)
    with _Peak(dev) as pk:
        proc(buf, cam)  # the first frame: its peak memory, from a trimmed heap
    t_fast, res_fast = _time(lambda: proc(buf, cam), dev, repeat=1 if quick else 3)
    report.add(
        f"focus {res}² paper scene f/5.6 @290 mm, mode paper ({len(buf)} samples)",
        t_fast,
        "s",
        target=2.0,
        note=_mem_note(pk) + "; best of 3 after a first frame; tables prebuilt",
    )
    # The reference, on the same input: a strided subset, its time scaled up (the plain-Python twin walks
    # every cell each footprint overlaps: four per sample here, ~4 minutes for all of them).
    x, y = buf.film_xy[:, 0].cpu(), buf.film_xy[:, 1].cpu()
    stride = 16 if quick else 4
    sel = slice(0, None, stride)
    kw = dict(z_ref_mm=cam.lens.focus_distance_mm)
    t0 = time.perf_counter()
    ref = reference_splat(
        x[sel],
        y[sel],
        buf.rgb[sel].cpu(),
        buf.depth[sel].cpu(),
        buf.weight[sel].cpu(),
        bank.to("cpu") if hasattr(bank, "to") else bank,
        res,
        res,
        **kw,
    )
    t_ref = (time.perf_counter() - t0) * stride
    t_splat, acc = _time(
        lambda: splat_arrays(
            x[sel].to(dev),
            y[sel].to(dev),
            buf.rgb[sel],
            buf.depth[sel],
            buf.weight[sel],
            bank,
            res,
            res,
            **kw,
        ),
        dev,
    )
    acc = acc.double().cpu().numpy()
    err = abs(acc - ref)
    ok = err <= 1e-4 * abs(ref) + 1e-9 * abs(ref).max()
    report.add(
        f"reference (per-sample float64) on the same {res}² input",
        t_ref,
        "s",
        note="every sample" if stride == 1 else f"every {stride}th sample, time x{stride}",
    )
    report.add(
        "speed-up of the fast path over the reference", t_ref / t_fast, "x", target=20.0, better="higher"
    )
    rel = float((err / (abs(ref) + 1e-300))[abs(ref) > 1e-9 * abs(ref).max()].max())
    report.add(
        "fast vs reference: largest relative difference per pixel",
        rel,
        "",
        target=1e-4,
        note=f"{int((~ok).sum())} of {ok.size} values outside 1e-4 rel",
    )
    del ref, acc
    for mode, film in (("layered", "fixed-fov"), ("paper", "paper")):
        b = bank if film == "fixed-fov" else _bank(cam.lens, res, buf, film=film, device=dev)
        p = FocusProcessor(mode=mode, film=film, bank=b)
        with _Peak(dev) as pk:
            p(buf, cam)
        t, _ = _time(lambda p=p: p(buf, cam), dev, repeat=1 if quick else 3)
        report.add(f"focus {res}² mode {mode}, film {film}", t, "s", target=2.0, note=_mem_note(pk))
    p2 = FocusProcessor(mode="paper", subpixel=2)
    with _Peak(dev) as pk:
        t, _ = _time(lambda: p2(buf, cam), dev)
    report.add(
        f"focus {res}² with the paper's 2x2 sub-pixel eq. (20) (bank build included)",
        t,
        "s",
        note=_mem_note(pk),
    )
    # Blur-size independence: the same input at f/22 (CoCs 4x smaller).
    cam22 = paper_camera(res, 22.0)
    p22 = FocusProcessor(mode="paper", bank=_bank(cam22.lens, res, buf, device=dev))
    p22(buf, cam22)
    t22, _ = _time(lambda: p22(buf, cam22), dev, repeat=1 if quick else 3)
    report.add(
        f"focus {res}² at f/22 (4x smaller CoCs) / at f/5.6",
        t22 / t_fast,
        "x",
        note=f"{t22:.2f} s vs {t_fast:.2f} s; 1 = independent of blur size",
    )
    # Scaling with the output size (proportionally more samples).
    sizes = [128, 256] if quick else [1024, 2048]
    # Timings on this shared machine drift by 20% from minute to minute, so each ratio is the best of
    # three frames at each size, the sizes taken in turn.
    for r2 in sizes:
        frame, b2, bk = _paper_case(r2, dev)
        with _Peak(dev) as pk:
            frame()  # the first frame at this size: its peak memory
        t_small, t = _alternate(lambda: proc(buf, cam), frame, dev)
        n_ratio = (r2 / res) ** 2
        nlogn = n_ratio * math.log(r2 * r2) / math.log(res * res)
        report.add(
            f"focus {r2}² ({len(b2)} samples) / {res}²",
            t / t_small,
            "x",
            target=nlogn,
            note=f"{t:.2f} s vs {t_small:.2f} s, best of 3 each in turn; {len(bk.tables)} tables; target = "
            f"N log N ratio {nlogn:.2f}; {_mem_note(pk)}",
        )
        del frame, b2, bk
    # Blur-size dependence at the largest size, where the default bank's table count follows the blur.
    r2 = sizes[-1]
    f56, buf2, b56 = _paper_case(r2, dev)
    f22, _, b22 = _paper_case(r2, dev, f_number=22.0, buf=buf2)
    f56(), f22()  # first frames
    t56, t22 = _alternate(f56, f22, dev, repeat=2)
    report.add(
        f"focus {r2}² at f/22 / at f/5.6",
        t22 / t56,
        "x",
        note=f"{t22:.2f} s ({len(b22.tables)} tables) vs {t56:.2f} s ({len(b56.tables)} tables), best of 2 "
        "each in turn; 1 = independent of blur size",
    )
    del f56, f22, buf2, b56, b22
    # The same growth with the paper's own tables (10 mm apart: as many tables at every size), which
    # separates the work per table from the number of tables the error-bounded spacing adds.
    small, _, _ = _paper_case(res, dev, spacing="uniform")
    big, _, bk = _paper_case(r2, dev, spacing="uniform")
    small(), big()  # first frames
    t_small, t = _alternate(small, big, dev)
    del small, big
    nlogn = (r2 / res) ** 2 * math.log(r2 * r2) / math.log(res * res)
    report.add(
        f"focus {r2}² / {res}² with the paper's 10 mm tables ({len(bk.tables)} at both sizes)",
        t / t_small,
        "x",
        target=nlogn,
        note=f"{t:.2f} s vs {t_small:.2f} s, best of 3 each in turn",
    )
    # Motion: the cube slides 24 px and recedes 40 mm over the shutter, against the static frame.
    mb = paper_standin(res, device=dev, motion_px=24.0)
    camm = paper_camera(res, shutter=(0.0, 1.0))
    bm = _bank(camm.lens, res, mb, device=dev)
    pm = FocusProcessor(mode="paper", bank=bm)
    with _Peak(dev) as pk:
        tm, _ = _time(lambda: pm(mb, camm), dev, repeat=1 if quick else 2)
    t_static, _ = _time(lambda: pm(mb, paper_camera(res)), dev, repeat=1 if quick else 3)
    report.add(
        f"focus {res}² with motion (cube 24 px + 40 mm over the shutter) / static",
        tm / t_static,
        "x",
        note=f"{tm:.2f} s vs {t_static:.2f} s static; {_mem_note(pk)}",
    )
    _motion_shot(report, dev, quick)
    if str(dev).startswith("cuda"):
        hd = _hd_samples(dev)
        chd = Camera(Lens(55.0, 5.6, 290.0), Filmback(36.0, 20.25, 1920, 1080))
        php = FocusProcessor(mode="paper", bank=_bank_hd(chd, hd, dev))
        php(hd, chd)
        t, _ = _time(lambda: php(hd, chd), dev, repeat=5)
        report.add("CUDA: ms per 1920x1080 frame (paper layout, 2x2 samples per pixel)", t * 1000, "ms")


def _hd_samples(dev):
    b = paper_standin(1920, n=3841, device=dev)
    keep = b.film_xy[:, 1] <= 1080
    b = b.select(keep)
    return SampleBuffer(b.film_xy, b.rgb, b.depth, b.surface_id, 1920, 1080, weight=b.weight)


def _bank_hd(cam, buf, dev):
    from cinelens.focus import build_psf_bank

    return build_psf_bank(cam.lens, cam.filmback, float(buf.depth.min()), float(buf.depth.max()), device=dev)


def _motion_shot(report, dev, quick: bool) -> None:
    """The motion.usda shot's own samples (traced by cinelens's tracer): motion blur against static."""
    import dataclasses

    from cinelens.focus import FocusProcessor
    from cinelens.render import load_shot
    from cinelens.trace import Tracer

    shot_path = Path(__file__).resolve().parent.parent / "shots" / "motion.usda"
    try:
        frame = load_shot(shot_path).frame(24.0)
    except Exception as e:  # the shot reader or tracer not available: say so rather than fail the topic
        report.add("motion.usda frame 24: motion / static", "n/a", note=f"could not read the shot: {e}")
        return
    w = 128 if quick else 512
    fb = frame.camera.filmback
    h = max(1, round(w * fb.height_px / fb.width_px))

    def cam(c):
        return dataclasses.replace(c, filmback=dataclasses.replace(c.filmback, width_px=w, height_px=h))

    frame = dataclasses.replace(
        frame,
        camera=cam(frame.camera),
        camera_open=cam(frame.camera_open),
        camera_close=cam(frame.camera_close),
    )
    t0 = time.perf_counter()
    samples = Tracer(frame, overscan_px=24, device=dev).run().samples
    t_trace = time.perf_counter() - t0
    still = dataclasses.replace(frame.camera, shutter=Shutter(0.0, 0.0))
    proc = FocusProcessor(mode="layered")
    proc(samples, still)  # warm-up: the PSF bank is built (and reused: same lens and depth range)
    t_static, _ = _time(lambda: proc(samples, still), dev, repeat=1 if quick else 3)
    with _Peak(dev) as pk:
        t_motion, r = _time(lambda: proc(samples, frame.camera), dev, repeat=1 if quick else 2)
    moving = int(((samples.motion != 0).any(dim=-1)).sum())
    report.add(
        f"motion.usda frame 24 at {w}x{h} ({len(samples)} samples, {moving} moving): motion / static",
        t_motion / t_static,
        "x",
        note=f"{t_motion:.2f} s vs {t_static:.2f} s static, mode layered; shutter "
        f"{frame.camera.shutter.open:g}..{frame.camera.shutter.close:g}; traced in {t_trace:.1f} s; "
        + _mem_note(pk),
    )
