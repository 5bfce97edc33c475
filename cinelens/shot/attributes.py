"""The ``cinelens:`` camera attribute names cinelens knows; the table itself is
:mod:`cinelens.scene.settings`.
"""

from __future__ import annotations

from typing import Any

from cinelens.scene.settings import SETTINGS, Setting

#: The relationship that makes the focus follow a prim (focus tracking).
FOCUS_TARGET = "cinelens:focusTarget"
#: Optional point, in the focus target's object space (authored units), to focus on instead of
#: the centre of its bounding box.
FOCUS_TARGET_POINT = "cinelens:focusTarget:point"


SETTINGS_BY_NAME: dict[str, Setting] = {s.usd_name: s for s in SETTINGS}

#: ``cinelens:`` properties on the camera that are not settings but are understood.
OTHER_NAMES = (FOCUS_TARGET, FOCUS_TARGET_POINT)


def default_settings() -> dict[str, Any]:
    """The settings dict of a camera with no ``cinelens:`` attributes."""
    return {s.key: s.default for s in SETTINGS}
