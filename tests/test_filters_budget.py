"""``filter star`` / ``filter diffraction`` on values that would hang or fill the machine (refused at once,
one line naming the flag), the diffraction filter's sub-pixel fast path (within its stated tolerance of
the full kernel) and its progress bar (never on a non-terminal)."""

from __future__ import annotations

import io
import math
import time

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cinelens.budget import BudgetError, set_max_memory
from cinelens.camera.lens import ApertureShape
from cinelens.cli.app import app
from cinelens.cli.filter import _LazyProgress
from cinelens.filters import diffraction_filter
from cinelens.filters.kernels import (
    SUBPIXEL_TAIL_ENERGY,
    diffraction_kernel,
    star_kernel,
    subpixel_extent,
)
from cinelens.image import read_exr, write_exr
from cinelens.optics.aperture import fraunhofer_psf
from cinelens.optics.spectrum import band_wavelengths, spectral_weights

runner = CliRunner()
BAND = (400.0, 700.0, 50.0)


@pytest.fixture(autouse=True)
def _default_budget():
    yield
    set_max_memory()


def _image(tmp_path, w=64, h=48, name="in.exr"):
    img = np.full((h, w, 3), 0.02, np.float32)
    img[h // 2, w // 2] = 400.0
    return write_exr(tmp_path / name, {"R,G,B": img})


def _run(*args):
    t0 = time.perf_counter()
    res = runner.invoke(app, ["filter", *map(str, args)])
    return res, time.perf_counter() - t0


def _refused(res, elapsed, *fragments):
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cinelens: error: "), res.output
    for f in fragments:
        assert f in lines[0], lines[0]
    assert elapsed < 5.0


@pytest.mark.parametrize(
    "args,fragments",
    [
        (
            ["--size", "99999"],
            ["--size 99999: the star kernel would be 99 999 px across", "at most 65 536 px"],
        ),
        (["--length", "1e5"], ["--length 1e5: the first diffraction order would land"]),
        (["--length", "1e30"], ["--length 1e30: the first diffraction order would land"]),
        (["--spacing", "1e-30"], ["--spacing 1e-30: the diffraction orders of one grating would number"]),
        (["--f-stop", "1e6"], ["--f-stop 1e6: the iris pattern's Airy radius would be"]),
        (["--pixel-um", "1e-30"], ["--f-stop 8 with --pixel-um 1e-30: the iris pattern's Airy radius"]),
        # a pitch that is 0 in mm (the fuzzer's; it divided by zero in the pattern's scale)
        (["--pixel-um", "4.9e-324"], ["--pixel-um: invalid value '4.9e-324': expected a pixel pitch"]),
        (
            ["--size", "60001", "--length", "100", "--spacing", "2", "--max-memory", "1G"],
            ["--size 60001: the star kernel would need", "1 GiB"],
        ),
    ],
)
def test_star_refuses_at_once(tmp_path, args, fragments):
    src = _image(tmp_path)
    res, elapsed = _run("star", src, "-o", tmp_path / "o.exr", *args)
    _refused(res, elapsed, *fragments)
    assert not (tmp_path / "o.exr").exists()


def test_star_long_spikes_on_a_tiny_image_return_at_once(tmp_path):
    src = _image(tmp_path, 24, 16)
    res, elapsed = _run("star", src, "-o", tmp_path / "o.exr", "--length", "1000")
    _refused(res, elapsed, "--length 1000: the first diffraction order would land 56.7 px out")
    # with orders inside the frame, the kernel is at most twice the image's diagonal: built at once
    res, elapsed = _run("star", src, "-o", tmp_path / "o.exr", "--length", "1000", "--spacing", "2")
    assert res.exit_code == 0, res.output
    assert elapsed < 20.0


@pytest.mark.parametrize(
    "args,fragments",
    [
        (["--size", "99999"], ["--size 99999: the diffraction kernel would be 99 999 px across"]),
        (["--f-stop", "1e6"], ["--f-stop 1e6: the iris pattern's Airy radius would be"]),
        (["--scale", "1e30"], ["--scale 1e30: the iris pattern's Airy radius"]),
        (["--pixel-um", "4.9e-324"], ["--pixel-um: invalid value '4.9e-324': expected a pixel pitch"]),
        (["--size", "40001", "--max-memory", "64M"], ["--size 40001: the diffraction kernel would need"]),
    ],
)
def test_diffraction_refuses_at_once(tmp_path, args, fragments):
    src = _image(tmp_path)
    res, elapsed = _run("diffraction", src, "-o", tmp_path / "o.exr", *args)
    _refused(res, elapsed, *fragments)


def test_library_errors_name_parameters():
    with pytest.raises(BudgetError, match="^spacing_px 1e-30: "):
        star_kernel(4, length_px=20, spacing_px=1e-30, cache=None)
    with pytest.raises(BudgetError, match="^length_px 1e30: the star kernel would be"):
        star_kernel(4, length_px=1e30, spacing_px=2.0, cache=None)
    with pytest.raises(BudgetError, match="^scale_px 1 000 000: "):
        diffraction_kernel(6, size=31, scale_px=1e6, cache=None)


def _full_kernel(aperture, size, scale_px, band_nm):
    """The kernel without the fast path: every wavelength's pattern over the whole kernel."""
    wl = band_wavelengths(band_nm)
    w = spectral_weights(wl)
    acc = torch.zeros(3, size, size, dtype=torch.float64)
    for i, lam in enumerate(wl):
        psf = fraunhofer_psf(aperture, size, scale_px * lam / 550.0, dtype=torch.float64)
        acc += torch.as_tensor(w[i])[:, None, None] * psf
    return acc / acc.sum(dim=(1, 2), keepdim=True)


@pytest.mark.parametrize("aperture", [ApertureShape(0), ApertureShape(3, 10.0)])
def test_subpixel_fast_path_within_its_tolerance(aperture):
    size, scale = 41, 0.1  # Airy radius 0.06 px at 550 nm
    inner = subpixel_extent(size, scale, BAND)
    assert 1 < inner < size
    full = _full_kernel(aperture, size, scale, BAND)
    fast = diffraction_kernel(aperture, size=size, scale_px=scale, band_nm=BAND, cache=None).double()
    assert fast.shape == (3, size, size)
    torch.testing.assert_close(fast.sum(dim=(1, 2)), torch.ones(3, dtype=torch.float64))
    c, h = size // 2, inner // 2
    outside = 1.0 - full[:, c - h : c + h + 1, c - h : c + h + 1].sum(dim=(1, 2))
    assert float(outside.max()) <= SUBPIXEL_TAIL_ENERGY  # the bound the fast path is sized by
    img = torch.full((1, 3, 40, 50), 0.05)
    img[0, :, 20, 25] = 100.0
    img[0, :, 5:9, 30:44] = 3.0
    for strength in (1.0, 0.4):
        a = diffraction_filter(
            img,
            aperture,
            scale_px=scale,
            size=size,
            band_nm=BAND,
            strength=strength,
            border="zero",
            cache=None,
        )
        k = full.float()
        ref = (
            img
            - strength * img
            + strength
            * torch.nn.functional.conv2d(
                torch.nn.functional.pad(img, (c, c, c, c)), k.flip(-1, -2)[:, None], groups=3
            )
        )
        assert float((a - ref).abs().max()) <= 2 * strength * SUBPIXEL_TAIL_ENERGY * float(img.max())


def test_default_diffraction_on_a_480_frame_is_fast(tmp_path):
    src = _image(tmp_path, 480, 270)
    res, elapsed = _run("diffraction", src, "-o", tmp_path / "o.exr", "--cache-dir", tmp_path / "k")
    assert res.exit_code == 0, res.output
    assert len(res.output.strip().splitlines()) == 1  # no progress bar off a terminal
    assert "Airy radius 0.0715 px" in res.output
    assert elapsed < 15.0
    out = read_exr(tmp_path / "o.exr").pixels
    assert math.isclose(float(out.sum()), float(read_exr(src).pixels.sum()), rel_tol=1e-4)


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_progress_shows_only_after_a_second_and_only_when_enabled():
    from rich.console import Console

    clock = _Clock()
    buf = io.StringIO()
    bar = _LazyProgress("kernel", enabled=True, console=Console(file=buf, force_terminal=True), clock=clock)
    clock.t = 0.5
    bar(1, 21)
    assert bar._bar is None
    clock.t = 1.5
    bar(2, 21)
    assert bar._bar is not None
    bar(21, 21)
    bar.close()
    assert "kernel" in buf.getvalue()
    quiet = _LazyProgress("kernel", enabled=False, clock=clock)
    clock.t = 10.0
    quiet(1, 21)
    assert quiet._bar is None
