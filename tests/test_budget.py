"""The work budget (cinelens.budget): sizes, the memory budget, the one-line checks, and --max-memory on
every command that allocates."""

from __future__ import annotations

import contextlib
import re

import pytest
from typer.testing import CliRunner

from cinelens import budget
from cinelens.budget import (
    MAX_EXTENT_PX,
    BudgetError,
    check_count,
    check_extent,
    check_memory,
    format_bytes,
    format_number,
    memory_limit,
    parse_memory,
    set_max_memory,
)
from cinelens.cli.app import app
from cinelens.errors import InputError, OptionError

runner = CliRunner()


@pytest.fixture(autouse=True)
def _default_budget():
    yield
    set_max_memory()


@pytest.mark.parametrize(
    "text,expected",
    [
        ("4G", 4 * 2**30),
        ("4g", 4 * 2**30),
        ("512M", 512 * 2**20),
        ("2GiB", 2 * 2**30),
        ("1.5T", int(1.5 * 2**40)),
        ("64k", 65536),
        ("2e9", 2_000_000_000),
        ("1000", 1000),
        ("0", None),
        ("none", None),
    ],
)
def test_parse_memory(text, expected):
    assert parse_memory(text) == expected


def test_parse_memory_percent_is_of_the_machine():
    assert parse_memory("50%") == int(budget.machine_memory() * 0.5)


@pytest.mark.parametrize("text", ["lots", "", "-1G", "4X", "nanG", "inf", "0.5", "200%", "0%", "1e400"])
def test_parse_memory_rejects(text):
    with pytest.raises(OptionError, match="^--max-memory: invalid value"):
        parse_memory(text)


def test_default_budget_is_half_the_machine():
    mem = budget.machine_memory()
    assert mem > 2**28
    assert budget.default_budget() == int(budget.DEFAULT_FRACTION * mem)
    assert budget.max_memory() == budget.default_budget()


def test_limit_setting_and_context():
    set_max_memory(2**20)
    assert budget.max_memory() == 2**20
    with memory_limit(None):
        assert budget.max_memory() is None
        check_memory("x", "y", 1e15)  # no limit: only non-finite estimates fail
    assert budget.max_memory() == 2**20
    set_max_memory()
    assert budget.max_memory() == budget.default_budget()
    with pytest.raises(OptionError):
        set_max_memory(0)


def test_formats():
    assert format_bytes(58.6 * 2**30) == "58.6 GiB"
    assert format_bytes(512) == "512 B"
    assert format_number(65536) == "65 536"
    assert format_number(3e31) == "3e31"
    assert format_number(1.5e-30) == "1.5e-30"
    assert format_number(0.07) == "0.07"


@contextlib.contextmanager
def memory_of_machine(nbytes: int):
    """The machine's memory as :func:`cinelens.budget.machine_memory` reports it, within the block."""
    import cinelens.budget as budget

    real = budget.machine_memory
    budget.machine_memory = lambda: nbytes
    try:
        yield
    finally:
        budget.machine_memory = real


def test_what_the_budget_would_allow_is_a_value_the_option_takes():
    from cinelens.budget import memory_option, parse_memory

    for n in (1000, 5.31 * 2**30, 812.3 * 2**20, 13.2 * 2**30, 2**30, 3.01 * 2**30, 99.99 * 2**20):
        text = memory_option(n)
        assert n <= parse_memory(text) <= 1.11 * n + 1024, (n, text)
    assert memory_option(5.31 * 2**30) == "5.4G" and memory_option(812.3 * 2**20) == "820M"


def test_checks_are_one_line_input_errors():
    with pytest.raises(BudgetError) as e:
        check_extent("f_number 1e-30", "the CoC", 3e31)
    assert str(e.value) == "f_number 1e-30: the CoC would be 3e31 px across; at most 65 536 px is supported"
    assert isinstance(e.value, InputError) and e.value.exit_code == 2
    assert str(e.value.at("--f-stop 1e-30")).startswith("--f-stop 1e-30: the CoC would be 3e31 px")
    check_extent("x", "y", MAX_EXTENT_PX)
    for bad in (float("nan"), float("inf"), MAX_EXTENT_PX + 1):
        with pytest.raises(BudgetError):
            check_extent("x", "y", bad)
    with pytest.raises(BudgetError, match="^n: the orders would number 2 000; at most 1 000 are supported$"):
        check_count("n", "the orders", 2000, 1000)
    with pytest.raises(BudgetError) as e, memory_of_machine(64 * 2**30):
        check_memory("focus", "the PSF tables", 58.6 * 2**30, 12 * 2**30)
    assert str(e.value) == (
        "focus: the PSF tables would need 58.6 GiB; the memory budget is 12 GiB (--max-memory): "
        "--max-memory 59G would allow it"
    )
    assert "\n" not in str(e.value)
    with pytest.raises(BudgetError) as e, memory_of_machine(24 * 2**30):
        check_memory("focus", "the PSF tables", 58.6 * 2**30, 12 * 2**30)
    assert str(e.value).endswith(
        "the memory budget is 12 GiB (--max-memory), and this machine has 24 GiB of memory"
    )
    check_memory("focus", "the PSF tables", 11 * 2**30, 12 * 2**30)
    with pytest.raises(BudgetError, match="cannot be allocated"):
        check_memory("x", "y", float("inf"), None)


@pytest.mark.parametrize(
    "command",
    [["focus"], ["filter", "star"], ["filter", "diffraction"], ["trace"], ["shot", "render"]],
)
def test_every_allocating_command_has_max_memory(command):
    res = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "--max-memory" in res.output


def test_bad_max_memory_is_one_line_exit_2(tmp_path):
    res = runner.invoke(
        app, ["filter", "star", str(tmp_path / "x.exr"), "-o", "o.exr", "--max-memory", "lots"]
    )
    assert res.exit_code == 2, res.output
    assert "--max-memory: invalid value 'lots'" in res.output


def test_tracer_checks_its_first_pass_before_tracing():
    from cinelens.trace.tracer import check_trace

    check_trace(1920, 1080, 8)
    with pytest.raises(BudgetError, match="^resolution 100000x10: the traced raster would be 100 000 px"):
        check_trace(100_000, 10, 0)
    with memory_limit(2**20), pytest.raises(BudgetError) as e:
        check_trace(1920, 1080, 4)
    assert str(e.value).startswith("resolution 1920x1080 with 4 px overscan: the tracer's first pass")
    assert "the memory budget is 1 MiB (--max-memory)" in str(e.value)


def test_trace_command_refuses_over_its_budget(tmp_path):
    from tests._shot_util import simple_shot

    shot = tmp_path / "s.usda"
    simple_shot(shot, resolution=(64, 48))
    res = runner.invoke(app, ["trace", str(shot), "-o", str(tmp_path / "out"), "--max-memory", "64K"])
    assert res.exit_code == 2, res.output
    # the margin shot render would trace (trace's default) is part of the frame's first pass
    assert re.search(
        r"resolution 64x48 with \d+ px overscan: the tracer's first pass \([\d ]+ points\) would", res.output
    )
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
