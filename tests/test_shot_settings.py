"""``ShotSettings``: the typed ``cinelens:`` settings, one field per row of ``SETTINGS``."""

from __future__ import annotations

import dataclasses

import pytest

from cinelens.scene import Frame, Scene, ShotSettings
from cinelens.shot import SETTINGS, read_shot
from tests._shot_util import SHOTS


def test_one_field_per_setting_with_its_default():
    fields = dataclasses.fields(ShotSettings)
    assert [(f.name, f.default) for f in fields] == [(s.key, s.default) for s in SETTINGS]
    s = ShotSettings()
    assert s.as_dict() == {row.key: row.default for row in SETTINGS}
    assert list(s.as_dict()) == [row.key for row in SETTINGS]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.film = "paper"  # type: ignore[misc]


def test_read_by_key_and_from_a_mapping():
    s = ShotSettings.from_mapping({"fade_amount": 0.5, "cinelens:star_points": 6, "exposure": 2.0})
    assert s.fade_amount == s["fade_amount"] == 0.5 and s.star_points == 6
    assert s.film == "fixed-fov"  # not named: the default
    plain_first = ShotSettings.from_mapping({"cinelens:fade_amount": 1.0, "fade_amount": 0.25})
    assert plain_first.fade_amount == 0.25
    assert ShotSettings.from_mapping(None) == ShotSettings()
    with pytest.raises(KeyError):
        s["exposure"]


def test_frames_carry_typed_settings():
    frame = read_shot(SHOTS / "highlights.usda").frame(1)
    assert isinstance(frame.settings, ShotSettings)
    assert frame.settings.star_points == 6 and frame.settings.aperture_blades == 6
    assert Frame(1.0, frame.camera, Scene()).settings == ShotSettings()
