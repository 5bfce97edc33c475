"""Occlusion per lens sector: where the automatic composite makes sectors, what they change, what they cost.

* The threshold: a striped plane (period 5 px) behind an opaque edge, both blurred by the CoC radii given,
  the largest difference 8 sectors make against one (docs/focus.md, "Automatic sectors": 1 px).
* The cost, steady state (the bank kept, as a sequence keeps it): the automatic composite and 8 sectors
  against one sector, on frames without a blurred surface over another (highlights.usda frame 1,
  potmesil1981.usda frame 12, the paper scene at f/22: target 1.25x) and with (the paper scene at f/5.6
  and f/2, focus_pull.usda and motion.usda frame 24), with the share of the frame the sectors cover and
  the largest difference they make; the validation's deep scenes (target 2x) are read from
  docs/validation/results_deep.json, which ``python docs/validation.py --part deep`` writes.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import torch

from bench.bench_accuracy import traced_shot_frame
from bench.bench_production import _case
from tests._lens_util import depth_for_coc_radius

ROOT = Path(__file__).resolve().parent.parent


def _edge_scene(n: int, r_near: float, r_far: float):
    """(samples, camera): a striped plane behind an opaque half-plane (x < n / 2), CoC radii in px."""
    from cinelens.camera import Camera, Filmback, Lens
    from cinelens.samples import SampleBuffer

    fb = Filmback(12.0, 12.0, n, n)
    lens = Lens(50.0, 2.0, 1000.0)

    m = 16
    ys, xs = torch.meshgrid(torch.arange(-m, n + m) + 0.5, torch.arange(-m, n + m) + 0.5, indexing="ij")
    xy = torch.stack([xs.flatten(), ys.flatten()], 1).float()
    stripes = 0.5 + 0.5 * torch.sin(xy[:, 0] * 2 * math.pi / 5.0)
    far_rgb = torch.stack([stripes, 0.3 * torch.ones_like(stripes), 1 - stripes], 1)
    near = xy[:, 0] < n / 2
    k = int(near.sum())
    film = torch.cat([xy, xy[near]])
    rgb = torch.cat([torch.where(near[:, None], torch.tensor([0.9, 0.1, 0.1]), far_rgb), far_rgb[near]])
    zf, zb = depth_for_coc_radius(lens, fb, r_near, True), depth_for_coc_radius(lens, fb, r_far, False)
    depth = torch.cat([torch.where(near, zf, zb), torch.full((k,), zb)])
    layer = torch.cat([torch.zeros(len(xy), dtype=torch.int32), torch.ones(k, dtype=torch.int32)])
    sid = torch.cat([near.int(), torch.zeros(k, dtype=torch.int32)])
    return SampleBuffer(film, rgb, depth, sid, n, n, layer=layer, overscan_px=m), Camera(lens, fb)


def _threshold(report) -> None:
    from cinelens.focus import FocusProcessor

    for r_near, r_far in [(6, 0.5), (6, 1), (6, 1.5), (6, 2), (0.5, 6), (1, 6), (2, 6), (6, 6)]:
        buf, cam = _edge_scene(64, r_near, r_far)
        one = FocusProcessor(mode="layered", aperture_sectors=1)(buf, cam).rgb
        eight = FocusProcessor(mode="layered", aperture_sectors=8)(buf, cam).rgb
        report.add(
            f"edge over stripes, CoC {r_near:g} / {r_far:g} px: 8 sectors vs 1, largest difference",
            float((one - eight).abs().max()),
            note="occluder / background CoC radius; period 5 px, contrast 1",
        )


def _region_spy():
    """A wrapper of the composite's region search that records the share of the frame it returns."""
    import cinelens.focus.composite as composite

    found = {}
    search = composite.__dict__.get("_bench_search") or composite._sector_region
    composite._bench_search = search

    def spy(plan, height, width):
        region = search(plan, height, width)
        found["share"] = 0.0 if region is None else region.area_px / (height * width)
        return region

    composite._sector_region = spy
    return found


def _compare(report, name: str, samples, cam, options: dict, overlaps: bool) -> None:
    """Steady-state seconds of one sector, auto and 8 sectors on one frame (best of 2, in turn)."""
    from cinelens.focus import FocusOptions, FocusProcessor

    found = _region_spy()
    procs = {s: FocusProcessor(FocusOptions(aperture_sectors=s, **options)) for s in (1, "auto", 8)}
    bank = procs[1](samples, cam).bank
    for p in procs.values():
        p.bank = bank
        p(samples, cam)  # (a first frame: tables prepared and split)
    best = {s: math.inf for s in procs}
    out = {}
    for _ in range(2):
        for s, p in procs.items():
            t0 = time.perf_counter()
            out[s] = p(samples, cam).rgb
            best[s] = min(best[s], time.perf_counter() - t0)
    procs["auto"](samples, cam)
    share = found.get("share", 0.0)
    diff = float((out[1] - out["auto"]).abs().max())
    note = (
        f"{best[1]:.2f} s one sector, {best['auto']:.2f} s auto; sectors over {100 * share:.1f} % of the "
        f"frame, changing pixels by up to {diff:.3f}; 8 sectors everywhere {best[8] / best[1]:.2f}x"
    )
    report.add(
        f"{name}: automatic sectors / one sector",
        best["auto"] / best[1],
        "x",
        target=None if overlaps else 1.25,
        note=note,
    )


def _validation(report) -> None:
    path = ROOT / "docs" / "validation" / "results_deep.json"
    if not path.is_file():
        report.add(
            "validation deep scenes: automatic sectors / one sector", "n/a", note="no results_deep.json"
        )
        return
    rows = json.loads(path.read_text())["rows"]
    ratios = []
    for r in rows:
        ins = r["inputs"]
        if "deep 2, auto sectors" in ins and "deep 2" in ins:
            ratios.append(ins["deep 2, auto sectors"]["seconds"] / ins["deep 2"]["seconds"])
    if not ratios:
        report.add("validation deep scenes: automatic sectors / one sector", "n/a", note="no auto column")
        return
    spheres = [
        r["inputs"]["deep 2, auto sectors"]["seconds"] / r["inputs"]["deep 2"]["seconds"]
        for r in rows
        if r["scene"] == "spheres" and "deep 2, auto sectors" in r["inputs"]
    ]
    report.add(
        "validation spheres (deep 2): automatic sectors / one sector, worst setting",
        max(spheres),
        "x",
        target=2.0,
        note=f"all 10 settings {min(ratios):.2f}-{max(ratios):.2f}x; from docs/validation/results_deep.json",
    )


def run(report) -> None:
    _threshold(report)
    w = 128 if report.quick else 512
    for f_number, overlaps in ((22.0, False), (5.6, True), (2.0, True)):
        samples, cam = _case(w, w, 290.0, f_number)
        _compare(report, f"paper scene {w}² f/{f_number:g} @ 290 mm", samples, cam, {}, overlaps)
    if not report.quick:
        samples, cam = _case(1920, 1080, 290.0, 5.6)
        _compare(report, "paper scene 1920x1080 f/5.6 @ 290 mm", samples, cam, {}, True)
    width = 128 if report.quick else 480
    for shot, t, overlaps in (
        ("highlights", 1.0, False),
        ("potmesil1981", 12.0, False),
        ("focus_pull", 24.0, True),
        ("motion", 24.0, True),
    ):
        frame, samples, opts = traced_shot_frame(shot, t, width)
        cam = frame.camera
        _compare(report, f"{shot}.usda frame {t:g} at {width} px", samples, cam, opts, overlaps)
    _validation(report)
