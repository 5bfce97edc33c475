"""``--help`` says what each option takes: FLOAT, INT, PATH, TEXT, a choice list; flags take nothing.

typer labels an option by its Python annotation, and cinelens declares its numbers ``str`` (for its
own located parse errors), so every number read ``<str>`` and every flag ``<bool>``; the group
gives each option its word from ``cinelens.cli._common`` before it runs.
"""

from __future__ import annotations

import re

import pytest
import typer.main
from typer.testing import CliRunner

from cinelens.cli import app
from cinelens.cli._common import OPTION_METAVARS, UNITS_MM

WIDE = {"COLUMNS": "240", "TERM": "dumb"}


def _commands() -> list[list[str]]:
    out = []

    def walk(cmd, path):  # every command and group, the root ([]) included
        out.append(path)
        for name, sub in (getattr(cmd, "commands", None) or {}).items():
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), [])
    return out


COMMANDS = _commands()


def _help(path: list[str]) -> str:
    res = CliRunner().invoke(app, [*path, "--help"], env=WIDE)
    assert res.exit_code == 0, res.output
    return res.output


def _option_rows(text: str) -> dict[str, str]:
    """``{long flag: the rest of its help row}`` from the rich options panel."""
    rows = {}
    for line in text.splitlines():
        m = re.match(r"^│\s*\*?\s*(--[\w-]+)(.*)│$", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def test_every_command_is_covered():
    names = {" ".join(p) for p in COMMANDS}
    assert {
        "",
        "filter",
        "shot",
        "dof",
        "psf",
        "focus",
        "trace",
        "shot info",
        "shot render",
        "filter dissolve",
    } <= names


@pytest.mark.parametrize("path", COMMANDS, ids=[" ".join(p) or "cinelens" for p in COMMANDS])
def test_no_command_shows_untyped_placeholders(path):
    text = _help(path)
    for placeholder in ("<str>", "<bool>", "<int>", "<float>", "<path>"):
        assert placeholder not in text, (path, placeholder)
    rows = _option_rows(text)
    assert rows and "--help" in rows
    help_row = rows["--help"].split()
    assert help_row[:2] == ["-h", "Show"], rows["--help"]  # the help flag takes no value


def test_trace_help_names_each_type():
    rows = _option_rows(_help(["trace"]))

    def word(flag):  # the first word after the short flag, if any
        return next(w for w in rows[flag].split() if not w.startswith("-"))

    assert word("--threshold") == "FLOAT"
    assert word("--scale") == "FLOAT"
    assert word("--aa-levels") == "INT"
    assert word("--output") == "PATH"
    assert word("--camera") == "PRIM"
    assert word("--device") == "[cpu|cuda|cuda:N]"
    assert word("--max-memory") == "SIZE"
    # flags: the next word is already the help text
    assert rows["--shadows"].split()[:2] == ["--no-shadows", "Trace"]
    assert rows["--json"].split()[0] == "Print"


def test_arguments_and_lists():
    text = _help(["filter", "dissolve"])
    assert re.search(r"first\s+PATTERN", text) and re.search(r"--output\s+-o\s+PATTERN", text)
    assert re.search(r"shot\s+PATH", _help(["shot", "info"]))
    dof = _option_rows(_help(["dof"]))
    assert "FLOAT[,FLOAT...]" in dof["--f-stop"] and "[coc|paper]" in dof["--criterion"]
    focus = _option_rows(_help(["focus"]))
    assert "INT" in focus["--subpixel"] and "PATH" in focus["--cache-dir"]
    assert "FLOAT" in focus["--focal-length"] and "CH,CH,CH" in focus["--rgb-channels"]


def _choices(metavar: str) -> list[str]:
    return [c for c in metavar.strip("[]").split("|") if c != "..."]


def test_choice_lists_are_the_domains():
    from cinelens.filters.distortion import FILTERS
    from cinelens.focus import MODES, PSF_MODELS
    from cinelens.optics import CRITERIA
    from cinelens.optics.thin_lens import FILMS

    assert sorted(_choices(OPTION_METAVARS["--units"])) == sorted(UNITS_MM)
    assert sorted(_choices(OPTION_METAVARS["--depth-units"])) == sorted(UNITS_MM)
    assert sorted(_choices(OPTION_METAVARS["--film"])) == sorted(FILMS)
    assert sorted(_choices(OPTION_METAVARS["--mode"])) == sorted(MODES)
    assert sorted(_choices(OPTION_METAVARS["--compositing"])) == sorted(MODES)
    assert sorted(_choices(OPTION_METAVARS["--criterion"])) == sorted(CRITERIA)
    assert sorted(_choices(OPTION_METAVARS["--filter"])) == sorted(FILTERS)
    from cinelens.focus.psf_models import BUILT_IN_MODELS

    built_in = _choices(OPTION_METAVARS["--psf"])
    assert built_in == list(BUILT_IN_MODELS) and set(built_in) <= set(PSF_MODELS)  # exactly the built-in ones
    assert OPTION_METAVARS["--model"] == OPTION_METAVARS["--psf"]


def test_the_subject_limit_in_help_is_the_domains():
    from cinelens.shot.focus_chart import SUBJECT_LIMIT

    assert f"prims, {SUBJECT_LIMIT} in all" in " ".join(_help(["shot", "info"]).split())


@pytest.mark.parametrize("path", COMMANDS, ids=[" ".join(p) or "cinelens" for p in COMMANDS])
def test_help_text_wraps_at_80_columns_without_ragged_lines(path):
    """The description is reflowed to the terminal: no short line continued by the next one."""
    res = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": "80", "TERM": "dumb"})
    assert res.exit_code == 0, res.output
    lines = res.output.split("╭")[0].splitlines()  # the text above the first panel
    for line, nxt in zip(lines, lines[1:], strict=False):
        body, after = line.strip(), nxt.strip()
        ragged = 0 < len(body) < 56 and after[:1].islower() and not body.endswith(":")
        assert not ragged, (path, line, nxt)


def test_reflow_keeps_lists_and_examples():
    from cinelens.cli.app import reflow_paragraphs

    text = "One line\ncontinued:\n    indented\n\nItems:\n- one\n- two\n\n$ cinelens dof\n\n\b\nkept\nas is"
    assert reflow_paragraphs(text) == (
        "One line continued:\n    indented\n\nItems:\n- one\n- two\n\n$ cinelens dof\n\n\b\nkept\nas is"
    )
