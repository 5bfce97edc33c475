"""The scene at one time: primitives, materials, textures and lights, in world millimetres.

These are plain values filled by ``cinelens.shot`` (the only package that reads USD) and read
by ``cinelens.trace``. Conventions:

* ``world_from_object`` maps a prim's object space, in its *authored* units, to world space in
  **millimetres** (the stage's ``metersPerUnit`` is folded in), column-vector convention
  ``p_world = M @ [p, 1]``. Shape parameters (``radius``, ``size`` ...) stay in object units.
* ``*_open`` / ``*_close`` are the same quantity at shutter open / close, for motion vectors.
* Colours are scene-linear Rec.709. Surface ids are stable integers >= 0 for a prim path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from cinelens.camera import Camera
from cinelens.scene.settings import ShotSettings

ShapeKind = Literal["sphere", "cube", "cylinder", "cone", "capsule", "plane", "mesh", "patch"]
LightKind = Literal["point", "sphere", "distant", "rect"]


@dataclass
class Texture:
    """A ``UsdUVTexture`` file texture.

    Attributes
    ----------
    path : str
        Resolved absolute path of the image file (checked to exist by ``shot/``).
    color_space : str
        ``"sRGB"`` or ``"raw"`` (USD ``sourceColorSpace``; ``auto`` resolved by ``shot/``).
    scale, bias : numpy.ndarray, shape (4,)
        ``inputs:scale`` / ``inputs:bias`` applied to the looked-up RGBA value.
    wrap_s, wrap_t : str
        ``repeat``, ``clamp``, ``mirror`` or ``black``.
    channel : str
        Which output is used: ``rgb``, ``r``, ``g``, ``b`` or ``a``.
    """

    path: str
    color_space: str = "sRGB"
    scale: np.ndarray = field(default_factory=lambda: np.ones(4))
    bias: np.ndarray = field(default_factory=lambda: np.zeros(4))
    wrap_s: str = "repeat"
    wrap_t: str = "repeat"
    channel: str = "rgb"


@dataclass
class Material:
    """``UsdPreviewSurface`` inputs; each may be a constant or a :class:`Texture`."""

    diffuse_color: np.ndarray | Texture = field(default_factory=lambda: np.array([0.18, 0.18, 0.18]))
    specular_color: np.ndarray | Texture = field(default_factory=lambda: np.zeros(3))
    emissive_color: np.ndarray | Texture = field(default_factory=lambda: np.zeros(3))
    use_specular_workflow: bool = False
    roughness: float | Texture = 0.5
    metallic: float | Texture = 0.0
    opacity: float | Texture = 1.0
    ior: float = 1.5
    normal: Texture | None = None
    #: cinelens extension ``inputs:cinelens:bump`` — a height texture for Blinn (1978) bump
    #: mapping, and its amplitude in object units (``inputs:cinelens:bumpScale``).
    bump: Texture | None = None
    bump_scale: float = 1.0
    path: str = ""


@dataclass
class MeshData:
    """A triangulated mesh in object space.

    Attributes
    ----------
    points : numpy.ndarray, (P, 3) float64, object units
    triangles : numpy.ndarray, (T, 3) int64, indices into ``points``
    normals : numpy.ndarray or None, (T, 3, 3)
        Per-triangle-corner normals (any USD interpolation flattened), or None (faceted).
    uv : numpy.ndarray or None, (T, 3, 2)
        Per-triangle-corner ``primvars:st``, or None.
    points_open, points_close : numpy.ndarray or None, (P, 3)
        Points at shutter open / close for deforming meshes (None: rigid).
    """

    points: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray | None = None
    uv: np.ndarray | None = None
    points_open: np.ndarray | None = None
    points_close: np.ndarray | None = None


@dataclass
class PatchData:
    """A bicubic (or other order) NURBS patch, as ``UsdGeom.NurbsPatch`` describes it."""

    points: np.ndarray  # (v_count * u_count, 3), u fastest
    u_count: int
    v_count: int
    u_order: int
    v_order: int
    u_knots: np.ndarray
    v_knots: np.ndarray
    weights: np.ndarray | None = None
    u_range: tuple[float, float] | None = None
    v_range: tuple[float, float] | None = None


@dataclass
class Primitive:
    """One renderable prim.

    Attributes
    ----------
    surface_id : int
        Stable id (>= 0) of this prim; ``Scene.id_to_path`` maps it back.
    path : str
        USD prim path.
    kind : ShapeKind
    params : dict
        Shape parameters in object units: sphere ``radius``; cube ``size``; cylinder / cone /
        capsule ``radius``, ``height``, ``axis`` ("X" | "Y" | "Z"); plane ``width``, ``length``,
        ``axis``, ``double_sided``.
    world_from_object : numpy.ndarray, (4, 4)
        At the frame time; object units -> world mm.
    world_from_object_open, world_from_object_close : numpy.ndarray, (4, 4)
        At shutter open / close.
    material : Material
    mesh : MeshData or None
        For ``kind == "mesh"``.
    patch : PatchData or None
        For ``kind == "patch"``.
    """

    surface_id: int
    path: str
    kind: ShapeKind
    params: dict
    world_from_object: np.ndarray
    material: Material = field(default_factory=Material)
    world_from_object_open: np.ndarray | None = None
    world_from_object_close: np.ndarray | None = None
    mesh: MeshData | None = None
    patch: PatchData | None = None

    def __post_init__(self) -> None:
        if self.world_from_object_open is None:
            self.world_from_object_open = self.world_from_object
        if self.world_from_object_close is None:
            self.world_from_object_close = self.world_from_object


@dataclass
class Light:
    """A ``UsdLux`` light.

    Attributes
    ----------
    path : str
    kind : LightKind
        ``point`` is a ``SphereLight`` of radius 0 (or ``treatAsPoint``), the paper's point light.
    color : numpy.ndarray, (3,)
        ``intensity * 2**exposure * color`` (times the blackbody colour when enabled), linear.
    world_from_light : numpy.ndarray, (4, 4)
        Light space -> world mm; lights emit along their local -z.
    radius_mm : float
        Sphere lights.
    width_mm, height_mm : float
        Rect lights.
    angle_deg : float
        Distant lights: angular diameter.
    normalize : bool
        USD ``normalize``: power independent of the light's size.
    surface_id : int
        Stable id of the light's prim path (same table as the primitives'); -1 if unset.
    """

    path: str
    kind: LightKind
    color: np.ndarray
    world_from_light: np.ndarray
    radius_mm: float = 0.0
    width_mm: float = 0.0
    height_mm: float = 0.0
    angle_deg: float = 0.0
    normalize: bool = False
    surface_id: int = -1

    @property
    def position_mm(self) -> np.ndarray:
        return np.asarray(self.world_from_light)[:3, 3].copy()

    @property
    def direction(self) -> np.ndarray:
        """Unit world direction the light emits along (its local -z)."""
        d = -np.asarray(self.world_from_light)[:3, 2]
        return d / np.linalg.norm(d)


@dataclass
class Scene:
    """Everything the tracer needs besides the camera, at one time."""

    primitives: list[Primitive] = field(default_factory=list)
    lights: list[Light] = field(default_factory=list)
    id_to_path: dict[int, str] = field(default_factory=dict)
    #: Colour of rays that hit nothing (scene-linear).
    background: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class Frame:
    """A shot evaluated at one time code: what one rendered frame needs.

    Attributes
    ----------
    time : float
        USD time code of the frame.
    camera : cinelens.camera.Camera
        The render camera at ``time``.
    scene : Scene
        Geometry and lights at ``time`` (with transforms at shutter open / close inside).
    camera_open, camera_close : cinelens.camera.Camera
        The camera at shutter open / close (for motion vectors from camera moves); ``camera``
        when not given.
    settings : ShotSettings
        The camera's ``cinelens:`` attributes evaluated at ``time`` (fade, PSF model, filters...).
    focus_source : str
        ``"attribute"`` (``focusDistance``) or ``"target:<prim path>"`` (``cinelens:focusTarget``).
    """

    time: float
    camera: Camera
    scene: Scene
    camera_open: Camera | None = None
    camera_close: Camera | None = None
    settings: ShotSettings = field(default_factory=ShotSettings)
    focus_source: str = "attribute"

    def __post_init__(self) -> None:
        if self.camera_open is None:
            self.camera_open = self.camera
        if self.camera_close is None:
            self.camera_close = self.camera
