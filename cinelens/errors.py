"""The errors cinelens raises.

Every error a user can cause is a :class:`CinelensError` whose message says what is wrong
and where (file, prim, attribute, frame, option) and what was expected. Only ``cli/`` turns
them into exit codes (:attr:`CinelensError.exit_code`): 2 for everything a user can cause (bad
input, a file that cannot be read or written); exit code 1 is left to internal errors (an
exception that is not a :class:`CinelensError` nor an ``OSError``: a bug).
"""

from __future__ import annotations

from collections.abc import Iterable


class CinelensError(Exception):
    """Base class of every error cinelens reports to a user. Exit code 2."""

    exit_code: int = 2


class InputError(CinelensError, ValueError):
    """The user's input (an option, a file, a shot) is invalid. Exit code 2."""

    exit_code = 2


class OptionError(InputError):
    """A command-line option or function argument has an invalid value."""

    def __init__(self, option: str, value: object, expected: str):
        self.option, self.value, self.expected = option, value, expected
        super().__init__(f"{option}: invalid value {value!r}: expected {expected}")


class LensError(InputError):
    """A physically impossible lens setting (focus inside the focal length, f-stop <= 0, ...)."""


class ShotError(InputError):
    """A shot (USD file) is malformed or asks for something the renderer cannot do."""


class ImageIOError(CinelensError):
    """An image or cache file could not be read or written (missing file, corrupt file, full disk, a
    folder that is missing or read-only). Exit code 2.

    Readers raise :class:`ImageReadError` (an input error); writers raise this class itself
    (:func:`cinelens.image.atomic.write_error`).
    """


class ImageReadError(ImageIOError, InputError):
    """An input image could not be read: missing, empty, truncated, corrupt, or the wrong kind."""


class SampleError(InputError):
    """A sample buffer or depth image holds invalid data (NaN, inf, negative depth, ...)."""


def check_choice(name: str, value, choices: Iterable[str]):
    """Return ``value`` if it is one of ``choices``; else raise :class:`OptionError` listing them.

    ``name`` is the field or option as the caller knows it (a library field such as ``mode``; the
    CLI passes its flag, ``--mode``).
    """
    choices = tuple(choices)
    if value not in choices:
        raise OptionError(name, value, "one of " + ", ".join(choices))
    return value
