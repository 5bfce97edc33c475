"""Mutated shots and scene layers under ``shot info|validate|render`` and ``trace``: the invariant holds."""

from __future__ import annotations

from hypothesis import given, settings

from tests.fuzz import generators as gen
from tests.fuzz._runner import check


@settings(gen.BOUNDED, max_examples=25)
@given(case=gen.shot_cases(gen.SHOT_COMMANDS[:4]))
def test_mutated_shots_under_info_and_validate(case_dir, case):
    check(case, folder=case_dir())


@settings(gen.BOUNDED, max_examples=5)
@given(case=gen.shot_cases(("shot render", "trace")))
def test_mutated_shots_under_render_and_trace(case_dir, case):
    check(case, folder=case_dir())
