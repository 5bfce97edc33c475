"""Shots as USD: ``read_shot(path) -> Shot`` and ``Shot.frame(t) -> Frame``.

The only package of cinelens that imports ``pxr``; every USD unit and axis is converted here.
"""

from cinelens.shot.attributes import FOCUS_TARGET, FOCUS_TARGET_POINT, SETTINGS, Setting, default_settings
from cinelens.shot.frames import parse_frames
from cinelens.shot.ids import ID_LIMIT, assign_ids, path_hash_id
from cinelens.shot.problems import ShotProblem
from cinelens.shot.reader import MAX_RESOLUTION, CameraSample, Shot, ShotWarning, read_shot

__all__ = [
    "FOCUS_TARGET",
    "FOCUS_TARGET_POINT",
    "ID_LIMIT",
    "MAX_RESOLUTION",
    "SETTINGS",
    "CameraSample",
    "Setting",
    "Shot",
    "ShotProblem",
    "ShotWarning",
    "assign_ids",
    "default_settings",
    "parse_frames",
    "path_hash_id",
    "read_shot",
]
