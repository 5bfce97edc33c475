"""Damaged and odd EXRs under ``focus`` and ``filter *``: the invariant holds, outputs read back."""

from __future__ import annotations

from hypothesis import given, settings

from tests.fuzz import generators as gen
from tests.fuzz._runner import check


@settings(gen.BOUNDED, max_examples=20)
@given(case=gen.exr_cases())
def test_damaged_exrs(case_dir, case):
    check(case, folder=case_dir())
