"""Every option of every command with hostile values: the invariant holds."""

from __future__ import annotations

from hypothesis import given, settings

from tests.fuzz import generators as gen
from tests.fuzz._runner import check


def test_every_command_and_option_is_covered():
    """The generator reads the click tree: every leaf command has a base line, every option a pool."""
    tree = gen._tree()
    assert set(tree) == set(gen.BASES), set(tree) ^ set(gen.BASES)
    flags = {o[0] for opts in tree.values() for o in opts}
    for needle in (
        "--f-stop",
        "--gate",
        "--device",
        "--exposure",
        "--size",
        "--length",
        "--spacing",
        "--plot",
    ):
        assert needle in flags


@settings(gen.BOUNDED, max_examples=30)
@given(case=gen.option_cases())
def test_hostile_option_values(case_dir, case):
    check(case, folder=case_dir())
