"""Hidden layers' cost: the paper's scene at 512x512 traced with one hidden layer against its first-hit
trace, and the focus stage (mode layered) with that deep input against flat input (docs/trace.md, "Hidden
layers"; docs/validation.md, "Deep input")."""

from __future__ import annotations

import time

#: The hidden layers measured: one hidden surface per ray (``layers=2``), the limit the measurements in
#: docs/trace.md and docs/validation.md recommend (more add nothing on the paper's scene).
LAYERS = 2


def _clock(fn):
    """(wall s, CPU s of this process, result) of one call."""
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w, time.process_time() - c, out


def run(report) -> None:
    import dataclasses

    from cinelens.focus import FocusProcessor, samples_from_image
    from cinelens.render.focus_banks import cached_bank_builder
    from cinelens.render.frame import overscan_px
    from cinelens.trace import Tracer, paper_frame

    dev = report.device
    quick = report.quick
    n = 128 if quick else 512
    repeat = 1 if quick else 3
    frame = paper_frame(n)
    margin = overscan_px(frame, "fixed-fov", dev)
    Tracer(paper_frame(32), device=dev, layers=LAYERS).run()  # warm-up (imports, texture files)

    # The trace: first hits and layers=2 interleaved (the machine's load moves both alike), best of each.
    best = {1: [float("inf")] * 2, LAYERS: [float("inf")] * 2}
    results = {}
    for _ in range(repeat):
        for layers in (1, LAYERS):
            w, c, results[layers] = _clock(
                lambda layers=layers: Tracer(frame, device=dev, layers=layers, overscan_px=margin).run()
            )
            best[layers] = [min(best[layers][0], w), min(best[layers][1], c)]
    hidden = int((results[LAYERS].samples.layer > 0).sum())
    (w1, c1), (w2, c2) = best[1], best[LAYERS]
    report.add(
        f"paper scene {n}x{n}: trace with layers={LAYERS} / first hits",
        w2 / w1,
        "x",
        target=1.5,
        note=f"wall {w2:.2f} s vs {w1:.2f} s, CPU {c2 / c1:.2f}x ({c2:.2f} vs {c1:.2f} s); "
        f"{hidden} hidden samples ({100 * hidden / len(results[1].samples):.0f} % more); overscan "
        f"{margin:.1f} px; f/5.6 at 550 mm; best of {repeat}, interleaved",
    )

    # The focus stage on the same frame: flat input (the pin-hole image and its depth AOV through the
    # flat-image path, as `cinelens focus` reads an EXR), the first hits, and the deep samples.
    cam = dataclasses.replace(
        frame.camera, shutter=dataclasses.replace(frame.camera.shutter, open=0.0, close=0.0)
    )
    first = results[1]
    flat = samples_from_image(
        first.rgb.cpu().numpy(), first.depth.cpu().numpy(), camera=cam, film="fixed-fov"
    )
    inputs = {
        "flat": flat,
        "first hits": first.samples,
        "deep": results[LAYERS].samples,
        "deep EXR": _standard_deep(results[LAYERS], cam),
    }
    proc = FocusProcessor(mode="layered", bank_builder=cached_bank_builder)
    for (
        buf
    ) in inputs.values():  # warm-up: each depth range's PSF bank is built once and kept, as the CLI does
        proc(buf, cam)
    t = {k: float("inf") for k in inputs}
    cpu = dict(t)
    for _ in range(repeat):
        for k, buf in inputs.items():
            w, c, _ = _clock(lambda buf=buf: proc(buf, cam))
            t[k], cpu[k] = min(t[k], w), min(cpu[k], c)
    report.add(
        f"paper scene {n}x{n}: focus (layered), deep input (layers={LAYERS}) / flat input",
        t["deep"] / t["flat"],
        "x",
        target=1.5,
        note=f"{t['deep']:.2f} s ({len(inputs['deep'])} samples) vs {t['flat']:.2f} s flat "
        f"({len(flat)} samples), CPU {cpu['deep'] / cpu['flat']:.2f}x; first hits {t['first hits']:.2f} s "
        f"({len(first.samples)} samples), deep / first hits {t['deep'] / t['first hits']:.2f}x (CPU "
        f"{cpu['deep'] / cpu['first hits']:.2f}x); PSF banks built beforehand; best of {repeat}, interleaved",
    )
    report.add(
        f"paper scene {n}x{n}: focus (layered), a standard deep EXR (layers={LAYERS}) / the flat EXR",
        t["deep EXR"] / t["flat"],
        "x",
        target=1.5,
        note=f"{t['deep EXR']:.2f} s ({len(inputs['deep EXR'])} samples) vs {t['flat']:.2f} s; CPU "
        f"{cpu['deep EXR'] / cpu['flat']:.2f}x; the deep file as a renderer writes it (per pixel its first "
        "hit and the hidden surface behind it: the pin-hole image plus the tracer's hidden sample at the "
        "pixel's corner), written and read back through cinelens focus's deep reader",
    )
    _shot_layers(report, dev, quick, 1 if quick else 2)


def _standard_deep(result, cam):
    """The traced frame as a renderer's standard deep EXR holds it: per pixel the pin-hole image's sample
    and, where the tracer found one at the pixel's top-left corner, the hidden surface behind it; written
    with cinelens's deep writer and read back as `cinelens focus deep.exr` reads it."""
    import tempfile
    from pathlib import Path

    import torch

    from cinelens.focus.deep_layers import deep_layers
    from cinelens.image.deep_out import write_deep_layers
    from cinelens.render.focus_input import standard_deep_samples
    from cinelens.render.focus_job import FocusJob
    from cinelens.samples.deep_input import read_deep_image

    H, W = result.rgb.shape[:2]
    rgb0 = result.rgb.cpu().permute(2, 0, 1).float()
    front = (torch.cat([rgb0, torch.ones(1, H, W)]), result.depth.cpu().float())
    s = result.samples
    hid = torch.nonzero((s.layer == 1).cpu()).flatten()
    xy = s.film_xy[hid].cpu()
    j, i = xy[:, 0].long(), xy[:, 1].long()
    ok = (xy[:, 0] == j) & (xy[:, 1] == i) & (j >= 0) & (j < W) & (i >= 0) & (i < H)  # pixel corners
    hid, j, i = hid[ok], j[ok], i[ok]
    rgba1 = torch.zeros(4, H, W)
    z1 = torch.zeros(H, W)
    rgba1[:3, i, j] = s.rgb[hid].cpu().float().T
    rgba1[3, i, j] = 1.0
    z1[i, j] = s.depth[hid].cpu().float()
    z1 = torch.where(rgba1[3] > 0, z1, front[1])  # (no sample there: deep_layers leaves it out)
    deep = deep_layers([front, (rgba1, z1)], W, H)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_deep_layers(Path(tmp) / "deep.exr", deep)
        px = read_deep_image(path)
        job = FocusJob(film="fixed-fov")
        return standard_deep_samples(px, 1.0, "mm", str(path), job, cam)


def _edge_band(depth, radius_px: float):
    """Pixels (H, W) bool within ``radius_px`` of a depth discontinuity of ``depth`` (H, W): 4-neighbours
    whose depths differ by more than 2 % of the larger (docs/validation.py's edge band)."""
    import math

    import torch

    z = depth.double()
    edge = torch.zeros_like(z, dtype=torch.bool)
    for za, zb, ea, eb in (
        (z[:, :-1], z[:, 1:], edge[:, :-1], edge[:, 1:]),
        (z[:-1, :], z[1:, :], edge[:-1, :], edge[1:, :]),
    ):
        step = (za - zb).abs() > 0.02 * torch.maximum(za, zb)
        ea |= step
        eb |= step
    r = int(math.floor(radius_px))
    off = torch.arange(-r, r + 1, dtype=torch.float64)
    disk = ((off[:, None] ** 2 + off[None, :] ** 2) <= radius_px**2).double()
    hit = torch.nn.functional.conv2d(edge.double()[None, None], disk[None, None], padding=r)[0, 0]
    return hit > 0.5


def _psnr(a, b, mask) -> float:
    """PSNR (dB, peak 1, clipped to [0, 1]) of images (3, H, W) over ``mask`` (H, W)."""
    import math

    err = (a.clamp(0, 1) - b.clamp(0, 1)).double().square().mean(0)[mask]
    return 10 * math.log10(1.0 / max(float(err.mean()), 1e-12))


def _shot_layers(report, dev, quick: bool, repeat: int) -> None:
    """What 1, 2 and 4 layers change and cost on two shots at a small size: hidden samples, trace and focus
    time against the first hits, and the layered result in the edge band against the 4-layer one."""
    from pathlib import Path

    import torch

    from cinelens.focus import FocusProcessor
    from cinelens.render import load_shot
    from cinelens.render.focus_banks import cached_bank_builder
    from cinelens.render.frame import overscan_px
    from cinelens.trace import Tracer, resize_frame

    root = Path(__file__).resolve().parent.parent / "shots"
    w = 96 if quick else 256
    for name, t in (("focus_pull.usda", 24.0), ("motion.usda", 24.0)):
        frame = load_shot(root / name).frame(t)
        fb = frame.camera.filmback
        frame = resize_frame(frame, w, max(1, round(w * fb.height_px / fb.width_px)))
        margin = overscan_px(frame, "fixed-fov", dev)
        proc = FocusProcessor(mode="layered", bank_builder=cached_bank_builder)
        out, tt, tf, hid = {}, {}, {}, {}
        for layers in (1, 2, 4):
            tr = Tracer(frame, device=dev, layers=layers, overscan_px=margin)
            tt[layers], _, res = min((_clock(tr.run) for _ in range(repeat)), key=lambda v: v[0])
            proc(res.samples, frame.camera)  # the bank
            tf[layers], _, r = min(
                (_clock(lambda p=proc, s=res.samples, c=frame.camera: p(s, c)) for _ in range(repeat)),
                key=lambda v: v[0],
            )
            out[layers] = r.rgb[0].cpu()
            hid[layers] = int((res.samples.layer > 0).sum())
            if layers == 1:
                n1 = len(res.samples)
                d = res.depth.cpu()
                radius = float(tr.coc_px(torch.tensor([float(d.min()), float(d.max())])).max())
                band = _edge_band(d, radius)
        report.add(
            f"{name} frame {t:g} at {w} px: hidden samples, layers 2 / 4",
            f"{hid[2]} / {hid[4]}",
            "",
            note=f"{100 * hid[2] / n1:.1f} % / {100 * hid[4] / n1:.1f} % of {n1} first hits",
        )
        report.add(
            f"{name} frame {t:g} at {w} px: trace time, layers 2 / 1 and 4 / 1",
            f"{tt[2] / tt[1]:.2f} / {tt[4] / tt[1]:.2f}",
            "x",
            note=f"{tt[1]:.2f} s first hits, best of {repeat}",
        )
        report.add(
            f"{name} frame {t:g} at {w} px: focus time, layers 2 / 1 and 4 / 1",
            f"{tf[2] / tf[1]:.2f} / {tf[4] / tf[1]:.2f}",
            "x",
            note=f"{tf[1]:.2f} s first hits, mode layered, best of {repeat}",
        )
        report.add(
            f"{name} frame {t:g} at {w} px: edge band, layers 1 and 2 against 4",
            f"{_psnr(out[1], out[4], band):.1f} / {_psnr(out[2], out[4], band):.1f}",
            "dB",
            note=f"PSNR in the edge band ({100 * float(band.double().mean()):.0f} % of the frame, "
            f"{radius:.1f} px); no ground truth: how much the hidden samples change the result",
        )
