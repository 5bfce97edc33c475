"""Opening a USD stage with one-line, located errors (the pxr side of ``cinelens.shot``).

USD reports problems three ways: ``Tf.ErrorException`` (a ``RuntimeError``) with several
"Error in '...' at line N in file X.cpp : '<message>'" parts, of which the useful ones start with
``<file>:<line>:<col>:``; Tf *warnings* printed straight to the process's stderr (missing sublayers,
references); and silence (missing textures). This module turns the first two into
:class:`~cinelens.errors.ShotError` lines and keeps USD's own stderr noise off the terminal;
:func:`guarded` turns whatever else a malformed shot makes ``pxr`` throw into one such line.
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from pxr import Sdf, Tf, Usd

from cinelens.errors import CinelensError, ShotError
from cinelens.native_stderr import quiet_stderr

_PART = re.compile(r"Error in '[^']*' at line \d+ in file [^:]+ : '(.*?)'\s*(?=Error in '|$)", re.S)
_LOCATED = re.compile(r"^(?P<file>/?[^:\n]+):(?P<line>\d+):(?P<col>\d+): (?P<msg>.*)$", re.S)


def usd_error_text(exc: BaseException) -> tuple[str, str | None]:
    """The most useful one-line message in a USD exception, and its ``line:col`` if any.

    Returns
    -------
    message : str
        Without USD's C++ function and file names.
    location : str or None
        ``"<line>:<col>"`` when USD gave one.
    """
    text = str(exc)
    parts = [p.strip() for p in _PART.findall(text)] or [text.strip()]
    for p in parts:
        m = _LOCATED.match(p)
        if m:
            return " ".join(m.group("msg").split()), f"{m.group('line')}:{m.group('col')}"
    # Prefer the first (innermost) message; the last one is usually "Failed to open layer".
    return " ".join(parts[0].split()), None


def open_stage(path: str | os.PathLike):
    """Open a USD stage for reading; raise :class:`ShotError` for every way that can fail.

    The file must exist and be a readable USD layer; sublayers and references must resolve
    (USD itself only prints a warning and carries on without them).
    """
    p = Path(path)
    try:
        st = os.stat(p)  # follows links: a link loop or an unreadable folder on the way fails here
    except FileNotFoundError:
        raise ShotError(f"{p}: no such file") from None
    except (OSError, ValueError) as e:
        raise ShotError(f"{p}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise ShotError(f"{p}: is a directory, not a USD file")
    try:
        with open(p, "rb") as fh:
            fh.read(1)
    except OSError as e:
        raise ShotError(f"{p}: cannot read: {e.strerror or e}") from None
    real = os.path.realpath(p)
    with quiet_stderr():
        try:
            # A layer already open in this process (an earlier read, a test that just wrote
            # it) would be reused as it was in memory: reload it from disk.
            layer = Sdf.Layer.Find(real)
            if layer is not None:
                layer.Reload(force=True)
            stage = Usd.Stage.Open(real, Usd.Stage.LoadAll)
        except (Tf.ErrorException, RuntimeError) as e:
            msg, loc = usd_error_text(e)
            where = f"{p}:{loc}" if loc else str(p)
            raise ShotError(f"{where}: not a valid USD shot: {msg}") from None
        if stage is None:
            raise ShotError(f"{p}: not a valid USD shot")
        errors = list(stage.GetCompositionErrors())
    if errors:
        first = " ".join(str(errors[0]).split())
        more = f" (and {len(errors) - 1} more composition errors)" if len(errors) > 1 else ""
        raise ShotError(f"{p}: missing or broken layer: {first}{more}")
    return stage


def authored_layer(attr_or_prop, time=None) -> str | None:
    """The file of the strongest layer holding an opinion for a property (or None)."""
    try:
        stack = attr_or_prop.GetPropertyStack(time) if time is not None else attr_or_prop.GetPropertyStack()
    except Exception:  # noqa: BLE001 - only a nicety for error messages
        return None
    for spec in stack:
        layer = spec.layer
        if layer is not None and layer.realPath:
            return layer.realPath
    return None


def prim_layer(prim) -> str | None:
    """The file of the strongest layer defining (or overriding) a prim (or None)."""
    try:
        for spec in prim.GetPrimStack():
            if spec.layer is not None and spec.layer.realPath:
                return spec.layer.realPath
    except Exception:  # noqa: BLE001
        return None
    return None


def guarded(file, fn, *args, **kwargs):
    """Call ``fn``; turn anything USD or numpy throws that is not a cinelens error into a ShotError.

    Malformed shots reach corners of ``pxr`` that raise ``RuntimeError``, ``Boost.Python``
    argument errors, ``TypeError`` ...; the user must see one line naming the file, never a
    traceback.
    """
    try:
        return fn(*args, **kwargs)
    except CinelensError:
        raise
    except (Exception, ArithmeticError) as e:  # noqa: BLE001 - the boundary of the USD layer
        msg, loc = usd_error_text(e)
        where = f"{file}:{loc}" if loc else str(file)
        raise ShotError(f"{where}: cannot evaluate the shot: {type(e).__name__}: {msg}") from e
