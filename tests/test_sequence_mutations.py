"""Planted mutations: bugs a user would call a regression, each of which must make a reference frame fail.

Each mutation is applied for one test by monkeypatching (never by editing the source): a wrapper around the
function or the option it breaks. The reference frames named beside it are rendered with it in place (with
empty PSF caches, so nothing built before the mutation is reused), and at least one must fail its comparison
with ``tests/golden/`` (:func:`tests.sequences.compare`); the test prints the frame that caught it and by how
much. Whenever a bug is fixed that this suite did not catch, add its mutation here.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable

import numpy as np
import pytest
import torch

from tests import sequences


def _everywhere(monkeypatch, original: Callable, replacement: Callable) -> None:
    """Replace ``original`` wherever a cinelens module holds it (``from x import f`` copies the name)."""
    hit = 0
    for name, mod in list(sys.modules.items()):
        if name == "cinelens" or name.startswith("cinelens."):
            for attr, value in list(vars(mod).items()):
                if value is original:
                    monkeypatch.setattr(mod, attr, replacement)
                    hit += 1
    assert hit, f"{original.__name__} is not held by any cinelens module"


def coc_radius_times_1_02(mp):
    from cinelens.optics import thin_lens

    orig = thin_lens.coc_radius_on_film
    _everywhere(mp, orig, lambda *a, **k: 1.02 * orig(*a, **k))


def focus_distance_one_frame_late(mp):
    from cinelens.shot.reader import Shot

    orig = Shot.frame

    def late(self, t):
        f = orig(self, t)
        before = orig(self, max(self.start, float(t) - self.frame_step))
        lens = dataclasses.replace(f.camera.lens, focus_distance_mm=before.camera.lens.focus_distance_mm)
        return dataclasses.replace(f, camera=dataclasses.replace(f.camera, lens=lens))

    mp.setattr(Shot, "frame", late)


def breathing_off_on_the_paper_film(mp):
    from cinelens.camera.lens import Lens

    mp.setattr(Lens, "film_magnification", lambda self, film: 1.0)


def _focus_option(mp, **changes):
    from cinelens.render import frame

    orig = frame._focus_options
    mp.setattr(frame, "_focus_options", lambda *a: dataclasses.replace(orig(*a), **changes))


def paper_depth_attenuation_on(mp):
    _focus_option(mp, depth_attenuation=True)


def continuation_under_nearer_layers_off(mp):
    _focus_option(mp, hole_fill=False)


def hidden_layers_dropped(mp):
    from cinelens.render import frame

    orig = frame.Tracer
    mp.setattr(frame, "Tracer", lambda *a, **k: orig(*a, **{**k, "layers": 1}))


def mixed_pixel_split_flipped(mp):
    from cinelens.focus.image_input import samples_from_image

    def flipped(*a, split_edges=True, **k):
        return samples_from_image(*a, split_edges=not split_edges, **k)

    _everywhere(mp, samples_from_image, flipped)


def motion_vectors_times_0_9(mp):
    from cinelens.render import frame

    orig = frame.Tracer

    class Slower:
        def __init__(self, *a, **k):
            self.tracer = orig(*a, **k)

        def run(self):
            res = self.tracer.run()
            res.samples.motion = res.samples.motion * 0.9
            return res

    mp.setattr(frame, "Tracer", Slower)


def alpha_left_straight(mp):
    from cinelens.render import frame

    orig = frame._apply_filters

    def straight(*a):
        rgb, alpha = orig(*a)
        return torch.where(alpha > 0, rgb / alpha.clamp(min=1e-12), rgb), alpha

    mp.setattr(frame, "_apply_filters", straight)


def srgb_preview_as_a_2_2_power(mp):
    from cinelens.image import io  # the previews' encoding (the tracer's contrast test has its own)

    mp.setattr(io, "encode_srgb", lambda x, *a, **k: np.clip(x, 0, None) ** (1 / 2.2))


def star_filter_strength_times_1_05(mp):
    from cinelens.filters import frame
    from cinelens.filters.star import star_filter

    mp.setattr(
        frame, "star_filter", lambda *a, strength=0.1, **k: star_filter(*a, strength=1.05 * strength, **k)
    )


#: (mutation, the reference frames it is checked on, cheapest or likeliest first)
MUTATIONS: list[tuple[Callable, list[str]]] = [
    (coc_radius_times_1_02, ["defocus_ramp.0048", "focus_pull.0048"]),
    (focus_distance_one_frame_late, ["focus_pull.0024", "focus_pull.0030"]),
    (breathing_off_on_the_paper_film, ["focus_pull-paper.0030"]),
    (paper_depth_attenuation_on, ["focus_pull.0001"]),
    (continuation_under_nearer_layers_off, ["focus_pull.0048", "defocus_ramp.0048"]),
    (hidden_layers_dropped, ["focus_pull.0048", "defocus_ramp.0048"]),
    (mixed_pixel_split_flipped, ["focus_pull-flat.0001"]),
    (motion_vectors_times_0_9, ["motion.0024"]),
    (alpha_left_straight, ["highlights.0001"]),
    (srgb_preview_as_a_2_2_power, ["potmesil1981.0001"]),
    (star_filter_strength_times_1_05, ["highlights.0001"]),
]


@pytest.fixture
def fresh_caches(tmp_path, monkeypatch):
    """No PSF bank, table or shot read before the mutation is reused, nor one read under it kept."""
    from cinelens.render import focus_banks, focus_lens, frame

    def clear():
        focus_banks.clear_banks()
        frame._cached_shot.cache_clear()
        focus_lens._SHOTS.clear()

    monkeypatch.setenv("CINELENS_CACHE_DIR", str(tmp_path / "cache"))
    clear()
    yield
    clear()


@pytest.mark.parametrize(("mutation", "frames"), MUTATIONS, ids=[m.__name__ for m, _ in MUTATIONS])
def test_a_planted_mutation_fails_a_reference_frame(mutation, frames, fresh_caches, monkeypatch, tmp_path):
    with monkeypatch.context() as mp:
        mutation(mp)
        for name in frames:
            c = sequences.case(name)
            expected, png = sequences.read_golden(c)
            result = sequences.compare(sequences.render(c, tmp_path / name), expected, png)
            if not result.ok:
                print(f"{mutation.__name__}: caught by {name}: {result}")
                return
    pytest.fail(f"{mutation.__name__} passed every frame it was checked on: {frames}")
