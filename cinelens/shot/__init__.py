"""Shots as USD: ``read_shot(path) -> Shot`` and ``Shot.frame(t) -> Frame``.

The only package of cinelens that imports ``pxr``; every USD unit and axis is converted here.
"""

from cinelens.scene.settings import SETTINGS, Setting, ShotSettings
from cinelens.shot.attributes import FOCUS_TARGET, FOCUS_TARGET_POINT
from cinelens.shot.camera_eval import CameraSample
from cinelens.shot.frames import FrameRange, parse_frames
from cinelens.shot.ids import ID_LIMIT, assign_ids, path_hash_id
from cinelens.shot.problems import ShotProblem
from cinelens.shot.reader import Shot, ShotWarning, read_shot
from cinelens.shot.render_setup import MAX_RESOLUTION

__all__ = [
    "FOCUS_TARGET",
    "FOCUS_TARGET_POINT",
    "ID_LIMIT",
    "MAX_RESOLUTION",
    "SETTINGS",
    "CameraSample",
    "FrameRange",
    "Setting",
    "Shot",
    "ShotProblem",
    "ShotSettings",
    "ShotWarning",
    "assign_ids",
    "parse_frames",
    "path_hash_id",
    "read_shot",
]
