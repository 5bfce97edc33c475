"""The scene at a time t: geometry, materials, textures and lights with stable surface ids, and the
camera's ``cinelens:`` settings (:class:`ShotSettings`)."""

from cinelens.scene.settings import SETTINGS, Setting, ShotSettings
from cinelens.scene.types import Frame, Light, Material, MeshData, PatchData, Primitive, Scene, Texture

__all__ = [
    "SETTINGS",
    "Frame",
    "Light",
    "Material",
    "MeshData",
    "PatchData",
    "Primitive",
    "Scene",
    "Setting",
    "ShotSettings",
    "Texture",
]
