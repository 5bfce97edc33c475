"""The scene at a time t: geometry, materials, textures and lights with stable surface ids."""

from cinelens.scene.types import Frame, Light, Material, MeshData, PatchData, Primitive, Scene, Texture

__all__ = ["Frame", "Light", "Material", "MeshData", "PatchData", "Primitive", "Scene", "Texture"]
