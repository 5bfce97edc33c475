"""Exposure, fades, cross-dissolves, distortion/undistortion, ST maps, cos⁴ vignetting, per-frame filters."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cinelens.camera import Camera, Filmback, Lens
from cinelens.camera.lens import ApertureShape
from cinelens.errors import InputError, OptionError
from cinelens.filters import (
    BrownConrady,
    apply_frame_filters,
    apply_st_map,
    cos4_factor,
    cross_dissolve,
    dissolve_plan,
    distort_image,
    exposure,
    fade,
    fade_amount,
    source_map,
    st_map,
    undistort_image,
    vignette,
)
from cinelens.filters.distortion import map_compression, warp_image
from tests.reference.filters import source_map_reference

ROOT = Path(__file__).resolve().parent.parent


def _smooth(h=120, w=160, b=1):
    yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    base = 0.5 + 0.3 * torch.sin(5 * xx + 1) * torch.cos(4 * yy)
    return torch.stack([base, base * 0.5 + 0.1, 1.0 - base], dim=0)[None].expand(b, -1, -1, -1).contiguous()


class TestExposureFade:
    def test_exposure_scales_by_stops(self):
        img = torch.rand(2, 3, 4, 5)
        assert torch.allclose(exposure(img, 1.0), img * 2)
        assert torch.allclose(exposure(img, -2.0), img / 4)
        per = exposure(img, torch.tensor([0.0, 1.0]))
        assert torch.equal(per[0], img[0]) and torch.allclose(per[1], img[1] * 2)

    def test_fade_end_points_are_exact(self):
        img = torch.rand(1, 3, 8, 8) * 100
        img[0, 0, 0, 0] = math.inf
        assert torch.equal(fade(img, 1.0), img)  # identity at 1, bit for bit (even inf)
        black = fade(img, 0.0)
        assert torch.equal(black, torch.zeros_like(img))  # exact black at 0, even where the image is inf
        white = fade(img, 0.0, (1.0, 1.0, 1.0))
        assert torch.equal(white, torch.ones_like(img))

    def test_fade_is_linear_and_scales_energy(self):
        img = torch.rand(1, 3, 8, 8)
        half = fade(img, 0.25)
        assert torch.allclose(half, 0.25 * img)
        assert float(half.sum()) == pytest.approx(0.25 * float(img.sum()), rel=1e-6)
        col = fade(img, 0.5, (0.2, 0.4, 0.6))
        assert torch.allclose(col[0, 2], 0.5 * img[0, 2] + 0.3)

    def test_per_image_amounts(self):
        img = torch.rand(3, 3, 4, 4)
        out = fade(img, torch.tensor([1.0, 0.5, 0.0]))
        assert torch.equal(out[0], img[0]) and torch.equal(out[2], torch.zeros_like(img[2]))
        assert torch.allclose(out[1], img[1] * 0.5)

    def test_fade_amount_curve(self):
        assert fade_amount(1, 1, 11) == 0.0 and fade_amount(11, 1, 11) == 1.0
        assert fade_amount(6, 1, 11) == pytest.approx(0.5)
        assert fade_amount(3, 1, 11, "out") == pytest.approx(0.8)
        assert fade_amount(3.5, 1, 11, curve="smooth") == pytest.approx(0.25 * 0.25 * (3 - 0.5))
        assert fade_amount(0, 1, 11) == 0.0 and fade_amount(99, 1, 11) == 1.0

    def test_errors(self):
        img = torch.rand(1, 3, 4, 4)
        with pytest.raises(OptionError, match="fade"):
            fade(img, 1.5)
        with pytest.raises(OptionError, match="fade colour"):
            fade(img, 0.5, (1.0, 2.0))
        with pytest.raises(OptionError, match="fade"):
            fade(img, torch.tensor([0.5, 0.5]))
        with pytest.raises(OptionError, match="exposure"):
            exposure(img, math.nan)
        with pytest.raises(OptionError, match="direction"):
            fade_amount(1, 1, 2, "sideways")
        with pytest.raises(OptionError, match="range"):
            fade_amount(1, 3, 2)
        with pytest.raises(InputError, match="B, C, H, W"):
            fade(torch.rand(3, 4, 4), 0.5)


class TestDissolve:
    def test_end_points_and_mix(self):
        a, b = torch.rand(1, 3, 5, 5), torch.rand(1, 3, 5, 5)
        assert torch.equal(cross_dissolve(a, b, 0.0), a)
        assert torch.equal(cross_dissolve(a, b, 1.0), b)
        m = cross_dissolve(a, b, 0.25)
        assert torch.allclose(m, 0.75 * a + 0.25 * b)
        assert float(m.sum()) == pytest.approx(0.75 * float(a.sum()) + 0.25 * float(b.sum()), rel=1e-6)

    def test_plan(self):
        plan = dissolve_plan(5, 4, 2)
        assert len(plan) == 7
        assert plan[:3] == [(0, None, 0.0), (1, None, 0.0), (2, None, 0.0)]
        assert plan[3] == (3, 0, pytest.approx(1 / 3)) and plan[4] == (4, 1, pytest.approx(2 / 3))
        assert plan[5:] == [(None, 2, 1.0), (None, 3, 1.0)]
        assert len(dissolve_plan(3, 3, 0)) == 6

    def test_errors(self):
        with pytest.raises(InputError, match="shape"):
            cross_dissolve(torch.rand(1, 3, 4, 4), torch.rand(1, 3, 4, 5), 0.5)
        with pytest.raises(OptionError, match="overlap"):
            dissolve_plan(3, 2, 3)
        with pytest.raises(InputError, match="frames"):
            dissolve_plan(0, 2, 0)


MODELS = [BrownConrady(-0.08, 0.01), BrownConrady(0.06), BrownConrady(-0.05, 0.0, 0.0, 0.002, -0.003)]


class TestDistortion:
    @pytest.mark.parametrize("model", MODELS)
    def test_newton_inverts_the_model(self, model):
        g = torch.Generator().manual_seed(3)
        x = (torch.rand(2000, generator=g, dtype=torch.float64) - 0.5) * 1.6
        y = (torch.rand(2000, generator=g, dtype=torch.float64) - 0.5) * 1.0
        xd, yd = model.distort(x, y)
        ux, uy = model.undistort(xd, yd)
        assert torch.allclose(ux, x, atol=1e-9) and torch.allclose(uy, y, atol=1e-9)

    def test_jacobian_matches_finite_differences(self):
        m = BrownConrady(-0.1, 0.03, 0.01, 0.002, -0.004)
        x = torch.tensor([0.3, -0.5, 0.1], dtype=torch.float64)
        y = torch.tensor([0.2, 0.4, -0.6], dtype=torch.float64)
        a, b, c, d = m.jacobian(x, y)
        e = 1e-6
        fx1, fy1 = m.distort(x + e, y)
        fx0, fy0 = m.distort(x - e, y)
        assert torch.allclose(a, (fx1 - fx0) / (2 * e), atol=1e-6) and torch.allclose(
            c, (fy1 - fy0) / (2 * e), atol=1e-6
        )
        fx1, fy1 = m.distort(x, y + e)
        fx0, fy0 = m.distort(x, y - e)
        assert torch.allclose(b, (fx1 - fx0) / (2 * e), atol=1e-6) and torch.allclose(
            d, (fy1 - fy0) / (2 * e), atol=1e-6
        )

    @pytest.mark.parametrize("direction", ["distort", "undistort"])
    @pytest.mark.parametrize("model", MODELS)
    def test_fast_map_matches_reference(self, model, direction):
        fast = source_map(90, 120, model, direction)
        ref = source_map_reference(90, 120, model, direction)
        assert float((fast - ref).abs().max()) < 0.05  # px

    def test_barrel_pulls_corners_in(self):
        m = BrownConrady(-0.1)
        src = source_map(60, 80, m, "distort")
        # the distorted image's corner shows a point farther out in the ideal image
        assert float(src[0, 0, 0]) < 0.5 and float(src[0, 0, 1]) < 0.5
        assert float(src[30, 40, 0]) == pytest.approx(40.5, abs=0.01)

    @pytest.mark.parametrize("model", MODELS)
    def test_round_trip(self, model):
        img = _smooth()
        back = undistort_image(distort_image(img, model), model)
        inner = (slice(None), slice(None), slice(15, -15), slice(20, -20))
        assert float((back - img)[inner].abs().max()) < 0.01

    def test_uniform_stays_uniform(self):
        flat = torch.full((1, 3, 60, 80), 0.7)
        for model in MODELS:
            for direction in ("distort", "undistort"):
                out = warp_image(flat, model, direction, supersample=2)
                src = source_map(60, 80, model, direction)
                inside = (src[..., 0] > 2) & (src[..., 0] < 78) & (src[..., 1] > 2) & (src[..., 1] < 58)
                assert torch.allclose(out[0, :, inside], torch.full_like(out[0, :, inside], 0.7), atol=1e-5)

    def test_supersample_filters_minification(self):
        # a fine checker shrunk by strong barrel distortion: supersampling averages it towards its mean
        yy, xx = torch.meshgrid(torch.arange(120), torch.arange(160), indexing="ij")
        checker = ((xx + yy) % 2).float()[None, None].expand(1, 3, -1, -1).contiguous()
        m = BrownConrady(-0.25, 0.05)
        src = source_map(120, 160, m, "distort")
        assert map_compression(src) > 1.25
        one = warp_image(checker, m, "distort", supersample=1)
        many = warp_image(checker, m, "distort", supersample=3)
        corner = (slice(None), slice(None), slice(20, 35), slice(25, 45))
        assert float(many[corner].std()) < 0.5 * float(one[corner].std())

    def test_st_map_reproduces_the_warp(self):
        img = _smooth(60, 80)
        m = MODELS[2]
        st = st_map(60, 80, m, "distort")
        assert st.shape == (60, 80, 2)
        ident = st_map(60, 80, BrownConrady(1e-12), "undistort")
        assert float(ident[0, 0, 0]) == pytest.approx(0.5 / 80, abs=1e-6)
        assert float(ident[0, 0, 1]) == pytest.approx(1 - 0.5 / 60, abs=1e-6)  # v up: top row near 1
        a = apply_st_map(img, st)
        b = warp_image(img, m, "distort", supersample=1)
        assert torch.allclose(a, b, atol=1e-5)

    def test_identity_model_is_a_copy(self):
        img = torch.rand(1, 3, 8, 8)
        assert torch.equal(distort_image(img, BrownConrady()), img)

    def test_errors(self):
        with pytest.raises(OptionError, match="distortion"):
            BrownConrady.from_sequence([1, 2, 3, 4, 5, 6])
        with pytest.raises(OptionError, match="k1"):
            BrownConrady(math.inf)
        with pytest.raises(OptionError, match="direction"):
            source_map(4, 4, BrownConrady(0.1), "sideways")
        with pytest.raises(OptionError, match="filter"):
            warp_image(torch.rand(1, 3, 4, 4), BrownConrady(0.1), "distort", filter="sinc")
        with pytest.raises(OptionError, match="supersample"):
            warp_image(torch.rand(1, 3, 4, 4), BrownConrady(0.1), "distort", supersample=0)
        with pytest.raises(OptionError, match="focal_px"):
            source_map(4, 4, BrownConrady(0.1), focal_px=-1)
        with pytest.raises(InputError, match="ST map"):
            apply_st_map(torch.rand(1, 3, 4, 4), torch.rand(4, 4))


class TestVignetting:
    def test_cos4(self):
        k = cos4_factor(11, 21, focal_length_mm=20.0, filmback_width_mm=42.0)  # 2 mm pixels
        assert float(k.max()) <= 1.0
        # pixel (5, 20): centre at x = 20.5 - 10.5 = 10 px = 20 mm from the axis: cos^4 = (20²/(20²+20²))²
        assert float(k[5, 20]) == pytest.approx(0.25, rel=1e-6)
        assert float(k[5, 10]) == pytest.approx(1.0)

    def test_vignette_multiplies_exactly(self):
        img = torch.rand(1, 3, 11, 21)
        out = vignette(img, focal_length_mm=20.0, filmback_width_mm=42.0)
        k = cos4_factor(11, 21, focal_length_mm=20.0, filmback_width_mm=42.0)
        assert torch.allclose(out, img * k)
        with pytest.raises(OptionError, match="focal_length_mm"):
            vignette(img, focal_length_mm=0.0, filmback_width_mm=36.0)


def _camera(**lens_kw):
    lens = Lens(50.0, 2.8, 3000.0, aperture=ApertureShape(6, 15.0))
    return Camera(lens=lens, filmback=Filmback(36.0, 24.0, 96, 64), **lens_kw)


class TestFrameFilters:
    def test_empty_settings_is_identity(self):
        img = torch.rand(1, 3, 64, 96)
        out = apply_frame_filters(img, {}, camera=_camera())
        assert torch.equal(out, img) and out is not img

    def test_exposure_and_fade_from_the_shot(self):
        img = torch.rand(1, 3, 64, 96)
        out = apply_frame_filters(img, {"fade_amount": 0.25}, camera=_camera(exposure=1.0))
        assert torch.allclose(out, img * 2 * 0.75)
        black = apply_frame_filters(img, {"fade_amount": 1.0}, camera=_camera(exposure=1.0))
        assert torch.equal(black, torch.zeros_like(img))
        white = apply_frame_filters(img, {"cinelens:fade_amount": 1.0, "fade_color": (1, 1, 1)})
        assert torch.equal(white, torch.ones_like(img))

    def test_star_and_diffraction_conserve_energy(self):
        img = torch.zeros(1, 3, 64, 96)
        img[0, :, 32, 48] = 500.0
        s = {
            "star_points": 6,
            "star_strength": 0.2,
            "star_rotation_deg": 15.0,
            "diffraction_strength": 0.5,
            "star_length_px": 12.0,
            "star_spacing_px": 1.5,
        }
        out = apply_frame_filters(img, s, camera=_camera())
        assert float(out.sum()) == pytest.approx(float(img.sum()), rel=1e-4)
        assert float(out[0, 1, 32, 48]) < 0.85 * 500

    def test_distortion_and_vignetting(self):
        img = _smooth(64, 96)
        s = {"distortion_k1": -0.05, "vignetting": True}
        out = apply_frame_filters(img, s, camera=_camera())
        cam = _camera()
        ref = distort_image(img, BrownConrady(-0.05), focal_px=50.0 / cam.filmback.pixel_pitch_mm)
        ref = vignette(ref, focal_length_mm=50.0, filmback_width_mm=36.0)
        assert torch.allclose(out, ref, atol=1e-6)
        with pytest.raises(OptionError, match="vignetting"):
            apply_frame_filters(img, {"vignetting": True})

    def test_rgba_keeps_alpha_through_optical_filters(self):
        img = torch.rand(1, 4, 32, 32)
        out = apply_frame_filters(img, {"fade_amount": 1.0})
        assert torch.equal(out[:, 3], img[:, 3]) and torch.equal(out[:, :3], torch.zeros_like(img[:, :3]))


@settings(max_examples=30, deadline=None)
@given(a=st.floats(0, 1), stops=st.floats(-4, 4))
def test_fade_exposure_properties(a, stops):
    img = torch.rand(1, 3, 6, 6, generator=torch.Generator().manual_seed(0))
    out = fade(exposure(img, stops), a)
    assert np.allclose(out.numpy(), (img * 2.0**stops * a).numpy(), rtol=1e-5, atol=1e-7)


class TestRealShots:
    """apply_frame_filters on the settings the shot reader gives for the bundled shots (real USD)."""

    def test_highlights_star_from_the_camera(self):
        from cinelens.shot import read_shot

        frame = read_shot(ROOT / "shots" / "highlights.usda").frame(1)
        assert frame.settings["star_points"] == 6 and frame.camera.lens.aperture.blades == 6
        img = torch.zeros(1, 3, 270, 480)
        img[0, :, 135, 240] = 1000.0
        out = apply_frame_filters(img, frame.settings, camera=frame.camera)
        assert float(out.sum()) == pytest.approx(float(img.sum()), rel=1e-4)  # star + diffraction move light
        # a spike at the shot's 15°: along (cos 15°, -sin 15°) in raster axes, at 10 px
        x = 240 + round(10 * math.cos(math.radians(15)))
        y = 135 - round(10 * math.sin(math.radians(15)))
        off = 240 + round(10 * math.cos(math.radians(45))), 135 - round(10 * math.sin(math.radians(45)))
        assert float(out[0, 1, y, x]) > 5 * float(out[0, 1, off[1], off[0]])

    def test_fade_shot_end_points(self):
        from cinelens.shot import read_shot

        shot = read_shot(ROOT / "shots" / "fade.usda")
        img = torch.rand(1, 3, 16, 16) + 0.1
        first, held = shot.frame(1), shot.frame(24)
        assert first.settings["fade_amount"] == 1.0 and held.settings["fade_amount"] == 0.0
        assert torch.equal(
            apply_frame_filters(img, first.settings, camera=first.camera), torch.zeros_like(img)
        )
        assert torch.equal(apply_frame_filters(img, held.settings, camera=held.camera), img)
