"""The extremes a careless or hostile user reaches, each in a memory- and time-limited child: an output
that is the input in every spelling (refused, the input untouched), motion paths and sub-pixels at their
extremes, a deep pixel of 10^5 samples, worker counts no machine holds. ``make fuzz`` draws more of them
(``extreme_cases``: 10^6-sample pixels, every command that writes over its input)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings

from tests.fuzz import generators as gen
from tests.fuzz._runner import Case, check


@pytest.mark.parametrize("spelling", gen.SAME_FILE_SPELLINGS)
@pytest.mark.parametrize("where", ["-o", "--preview", "--deep-out"])
def test_an_output_that_is_the_input_is_refused_in_every_spelling(case_dir, spelling, where):
    argv = list(gen.EXR_COMMANDS["focus"])
    if where == "-o":
        argv[argv.index("-o") + 1] = spelling
    else:
        argv += [where, spelling]
    files = {"in.exr": gen.exr_bytes(), "sub/.keep": ""}
    case = Case("focus", argv, files=files, links={"sl.exr": "{dir}/in.exr"}, hardlinks={"hl.exr": "in.exr"})
    r = check(case, folder=case_dir())  # the input unmodified is part of the invariant
    assert r.rc == 2, r.stderr


@pytest.mark.parametrize(("value", "sub"), [(1e6, "8"), (-1e6, "1"), (3e38, "4"), (1e-30, "16")])
def test_motion_and_sub_pixels_at_their_extremes(case_dir, value, sub):
    argv = [*gen.EXR_COMMANDS["focus"], "--motion-channels", "MX,MY", "--subpixel", sub]
    check(Case("focus", argv, files={"in.exr": gen.motion_exr_bytes(value)}), folder=case_dir())


def test_a_deep_pixel_of_a_hundred_thousand_samples(case_dir):
    argv = ["focus", "{dir}/in.exr", "-o", "{dir}/out.exr", "--focal-length", "50", "--f-stop", "2",
            "--focus", "600", "--gate", "36"]  # fmt: skip
    r = check(Case("focus", argv, files={"in.exr": gen.deep_pixel_bytes(100_000)}), folder=case_dir())
    assert r.rc == 0 and r.seconds < 30, r.stderr


@settings(gen.BOUNDED, max_examples=6)
@given(case=gen.extreme_cases())
def test_drawn_extremes(case_dir, case):
    check(case, folder=case_dir())
