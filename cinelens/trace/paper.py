"""The paper's test scene (P&C 1981, §4, Fig. 10) built directly as scene values, without USD.

A 100 mm cube with an image mapped on its sides at about 550 mm, a brown sphere of radius 20 mm
with Blinn wrinkles at about 290 mm, a large blue background sphere at about 980 mm that encloses
the camera, the objects and the point light; a 55 mm lens on a 30 x 30 mm gate. The mandrill
image is not redistributable here: a procedural colour image (rings, stripes and a gradient,
with an orientation mark in its top-left corner) takes its place; the wrinkle height field is
smoothed seeded noise. Used by the tests and benchmarks so that they do not depend on the USD
reader; ``shots/potmesil1981.usda`` is the same scene as a shot.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from cinelens.camera import Camera, Filmback, Lens, Shutter
from cinelens.image import write_exr
from cinelens.scene.types import Frame, Light, Material, Primitive, Scene, Texture


def translate(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def rotate(axis: str, deg: float) -> np.ndarray:
    """Rotation about a coordinate axis, degrees, column-vector convention."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis.lower()]
    m = np.eye(4)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def paper_texture(size: int = 256) -> np.ndarray:
    """The stand-in for the mandrill: (size, size, 3) linear RGB with an upright orientation mark.

    The top-left eighth of the image (as stored: row 0 is the top) is pure red, so tests can see
    where it lands.
    """
    y, x = np.mgrid[0:size, 0:size] / size
    r = np.hypot(x - 0.5, y - 0.5)
    img = np.stack([0.5 + 0.5 * np.sin(40 * r), 0.5 + 0.5 * np.cos(25 * x + 10 * y), 0.3 + 0.6 * y], -1)
    img = 0.05 + 0.8 * img
    k = size // 8
    img[:k, :k] = (1.0, 0.0, 0.0)
    return img.astype(np.float32)


def wrinkle_texture(size: int = 128, seed: int = 1981) -> np.ndarray:
    """Smoothed, periodic noise heights in [0, 1], (size, size, 1)."""
    rng = np.random.default_rng(seed)
    h = gaussian_filter(rng.standard_normal((size, size)), 2.0, mode="wrap")
    h = (h - h.min()) / (h.max() - h.min())
    return h[..., None].astype(np.float32)


def write_paper_textures(directory: str | os.PathLike | None = None) -> tuple[Path, Path]:
    """Write the two textures as EXR files (linear, float) once; returns their paths."""
    d = Path(directory) if directory else Path(tempfile.gettempdir()) / "cinelens-paper-textures"
    d.mkdir(parents=True, exist_ok=True)
    a, b = d / "paper_cube.exr", d / "paper_wrinkle.exr"
    if not a.exists():
        write_exr(a, {"R,G,B": paper_texture()})
    if not b.exists():
        write_exr(b, {"Y": wrinkle_texture()[..., 0]})
    return a, b


def paper_frame(
    width_px: int = 512,
    height_px: int | None = None,
    *,
    texture_dir: str | os.PathLike | None = None,
    f_number: float = 5.6,
    focus_mm: float = 550.0,
    shutter: tuple[float, float] = (0.0, 0.0),
    cube_motion_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Frame:
    """The paper's Fig. 10 scene as a :class:`Frame` (world mm, camera at the origin looking down -z).

    Parameters
    ----------
    width_px, height_px : int
        Raster (the paper: 512 x 512; a non-square raster widens the 30 mm gate to keep square pixels).
    cube_motion_mm : tuple
        World translation of the cube from shutter open to close (for motion-vector tests).
    """
    height_px = width_px if height_px is None else height_px
    cube_tex, wrinkle_tex = write_paper_textures(texture_dir)
    gate_h = 30.0
    gate_w = 30.0 * width_px / height_px
    cam = Camera(
        Lens(55.0, f_number, focus_mm),
        Filmback(gate_w, gate_h, width_px, height_px),
        Shutter(*shutter),
        np.eye(4),
        clipping_range_mm=(1.0, 1.0e5),
    )
    cube_M = translate(35.0, -5.0, -550.0) @ rotate("y", 35.0) @ rotate("x", 25.0)
    half = 0.5 * np.asarray(cube_motion_mm, float)
    cube = Primitive(
        0,
        "/World/Cube",
        "cube",
        {"size": 100.0},
        cube_M,
        Material(
            diffuse_color=Texture(str(cube_tex), color_space="raw"),
            roughness=0.6,
            path="/World/Looks/Mandrill",
        ),
        world_from_object_open=translate(*(-half)) @ cube_M,
        world_from_object_close=translate(*half) @ cube_M,
    )
    sphere = Primitive(
        1,
        "/World/BrownSphere",
        "sphere",
        {"radius": 20.0},
        translate(-45.0, -25.0, -290.0),
        Material(
            diffuse_color=np.array([0.30, 0.13, 0.05]),
            roughness=0.35,
            bump=Texture(str(wrinkle_tex), color_space="raw", channel="r"),
            bump_scale=2.0,
            path="/World/Looks/Brown",
        ),
    )
    background = Primitive(
        2,
        "/World/Background",
        "sphere",
        {"radius": 700.0},
        translate(0.0, 0.0, -280.0),
        Material(diffuse_color=np.array([0.05, 0.12, 0.45]), roughness=0.9, path="/World/Looks/Blue"),
    )
    light = Light("/World/Light", "point", np.array([1.0, 1.0, 1.0]), translate(-250.0, 300.0, 50.0))
    prims = [cube, sphere, background]
    scene = Scene(prims, [light], {p.surface_id: p.path for p in prims}, np.zeros(3))
    return Frame(12.0, cam, scene)
