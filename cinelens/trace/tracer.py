"""The hidden-surface processor: a Whitted ray tracer that emits point samples (P&C 1981, §3.1).

``Tracer(frame).trace()`` traces pin-hole rays through the pixel corners of the frame (plus an
overscan margin), subdivides busy pixels adaptively (:mod:`cinelens.trace.sampler`) and returns a
:class:`~cinelens.samples.SampleBuffer`: film position, scene-linear RGB, axial depth, surface id
and the motion vector of every sample.

Everything is batched: each pass of the sampler traces all its rays as tensors; analytic shapes
are intersected one primitive at a time over the whole batch (:mod:`cinelens.trace.shapes`),
meshes and patches through one Embree BVH (:mod:`cinelens.trace.meshes`).

Shading (Whitted 1980, as the paper's program): for every hit

``I = E + a * C_d + sum_lights V_l L_l (C_d max(0, N.L) + C_s max(0, N.H)^n) + k_r I_r + k_t I_t``

with ``C_d`` the diffuse colour (times ``1 - metallic``), ``C_s`` the specular colour (the specular
workflow's ``specularColor``, else ``0.04`` blended to ``C_d`` by ``metallic``), ``n`` the Blinn-Phong
exponent of the GGX-style roughness ``alpha = roughness^2`` (``n = 2 / alpha^2 - 2``), ``V_l`` the
shadow-ray visibility, ``a`` the ambient level, ``k_r`` the Fresnel reflectance (Schlick from
``C_s`` for opaque surfaces, times ``(1 - roughness)^2`` so that rough surfaces are not mirrors;
exact dielectric Fresnel with ``ior`` for transparent ones), ``k_t = (1 - opacity)(1 - F)``. ``I_r``
and ``I_t`` are traced recursively up to ``max_depth`` bounces, batched per bounce.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch

from cinelens.errors import OptionError, ShotError
from cinelens.samples.buffer import SampleBuffer
from cinelens.scene.types import Frame, Light, Material, Primitive, Texture
from cinelens.trace.meshes import EmbreeMeshes
from cinelens.trace.sampler import AdaptiveResult, adaptive_sample, pixel_image
from cinelens.trace.shapes import ANALYTIC_KINDS, bounding_radius, intersect_shape
from cinelens.trace.texture import TextureCache, bump_normal, footprint_uv


@dataclass
class TraceSettings:
    """How the tracer samples and shades.

    Attributes
    ----------
    aa_levels : int
        Maximum adaptive subdivision depth (0: pixel corners only). Default 2 (quarter-pixel).
    aa_threshold : float
        Split a pixel whose corners differ from its mean by more than this many 8-bit display
        levels (P&C 1981, §4: 25).
    overscan_px : float
        Margin traced around the frame, px (rounded up to whole pixels); the renderer sets it to
        the largest CoC radius.
    max_depth : int
        Reflection / refraction bounces (0: primary rays and shadows only).
    shadows : bool
        Trace shadow rays.
    light_samples : int
        Shadow samples per area light (a stratified grid; rounded to a square).
    ambient : float
        Whitted's ambient term, a fraction of the diffuse colour.
    light_falloff : str
        ``"none"`` (Whitted 1980, the paper's point lights: irradiance = light colour) or
        ``"inverse_square"`` (irradiance = colour * (1000 mm / d)^2: the colour is the irradiance at 1 m).
    ray_epsilon_mm : float
        Offset of secondary ray origins from the surface, mm.
    patch_resolution : int
        Parametric grid per NURBS patch (R x R points) for its triangulation.
    miss_depth_mm : float or None
        Depth given to rays that hit nothing (None: the camera's far clipping distance, capped at 1e7 mm).
    chunk_rays : int
        Rays traced per batch (bounds memory).
    device : str or None
        Torch device (None: cuda if available else cpu).
    threads : int or None
        Torch CPU threads while tracing (restored afterwards); None leaves torch's setting. The
        default is 1: the tracer's element-wise passes gain little from intra-op threads, and on a
        busy machine they lose badly (measured on 2 shared cores: 0.85 s with 1 thread, 11-21 s
        with 2, for the same 256x256 frame).
    """

    aa_levels: int = 2
    aa_threshold: float = 25.0
    overscan_px: float = 0.0
    max_depth: int = 1
    shadows: bool = True
    light_samples: int = 16
    ambient: float = 0.1
    light_falloff: str = "none"
    ray_epsilon_mm: float = 1e-2
    patch_resolution: int = 48
    miss_depth_mm: float | None = None
    chunk_rays: int = 1 << 19
    device: str | None = None
    threads: int | None = 1

    def __post_init__(self) -> None:
        if not (isinstance(self.aa_levels, int) and 0 <= self.aa_levels <= 8):
            raise OptionError("aa_levels", self.aa_levels, "an integer 0..8")
        if not self.aa_threshold >= 0:
            raise OptionError("aa_threshold", self.aa_threshold, "a number of 8-bit levels >= 0")
        if not (math.isfinite(self.overscan_px) and self.overscan_px >= 0):
            raise OptionError("overscan_px", self.overscan_px, "a margin >= 0 px")
        if not (isinstance(self.max_depth, int) and 0 <= self.max_depth <= 16):
            raise OptionError("max_depth", self.max_depth, "an integer 0..16")
        if self.light_falloff not in ("none", "inverse_square"):
            raise OptionError("light_falloff", self.light_falloff, "'none' or 'inverse_square'")
        if self.threads is not None and int(self.threads) < 1:
            raise OptionError("threads", self.threads, "an integer >= 1 (or None)")
        if self.light_samples < 1:
            raise OptionError("light_samples", self.light_samples, "an integer >= 1")


@dataclass
class Hits:
    """Nearest hits of a batch of world rays.

    ``prim`` is the primitive index (-1: miss); ``t`` the distance (mm, inf on miss); ``p`` world
    points; ``ng`` unit geometric normals (outward); ``ns`` unit shading normals; ``uv``;
    ``dpdu``/``dpdv`` world tangents; ``tri``/``bary`` the triangle and barycentrics of mesh hits.
    """

    t: torch.Tensor
    prim: torch.Tensor
    p: torch.Tensor
    ng: torch.Tensor
    ns: torch.Tensor
    uv: torch.Tensor
    dpdu: torch.Tensor
    dpdv: torch.Tensor
    tri: torch.Tensor
    bary: torch.Tensor


@dataclass
class TraceResult:
    """What :meth:`Tracer.run` returns: the samples and the pin-hole image with its AOVs.

    Attributes
    ----------
    samples : SampleBuffer
    rgb : torch.Tensor, (H, W, 3) — the pin-hole image (P&C 1981, Fig. 10), scene-linear.
    depth, surface_id, motion : torch.Tensor, (H, W), (H, W), (H, W, 2) — AOVs from the sample nearest
        each pixel centre (the centre sample where the pixel was split, else its top-left corner).
    counts : list[int] — samples traced per subdivision level.
    seconds : float — wall time of the trace.
    """

    samples: SampleBuffer
    rgb: torch.Tensor
    depth: torch.Tensor
    surface_id: torch.Tensor
    motion: torch.Tensor
    counts: list[int] = field(default_factory=list)
    seconds: float = 0.0


def fresnel_dielectric(
    cos_i: torch.Tensor, eta: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unpolarised Fresnel reflectance of a dielectric interface (Whitted's F weighting).

    Parameters
    ----------
    cos_i : torch.Tensor
        Cosine of the angle of incidence (>= 0).
    eta : torch.Tensor
        Ratio of refractive indices n_incident / n_transmitted.

    Returns
    -------
    reflectance, cos_t, total_internal_reflection : torch.Tensor
        ``R = (r_s^2 + r_p^2) / 2`` with ``r_s = (eta cos_i - cos_t) / (eta cos_i + cos_t)``,
        ``r_p = (cos_i - eta cos_t) / (cos_i + eta cos_t)`` (Snell: ``sin_t = eta sin_i``); 1 under
        total internal reflection.
    """
    sin2t = eta * eta * (1 - cos_i * cos_i)
    tir = sin2t > 1
    cost = torch.sqrt((1 - sin2t).clamp_min(0))
    rs = (eta * cos_i - cost) / (eta * cos_i + cost).clamp_min(1e-12)
    rp = (cos_i - eta * cost) / (cos_i + eta * cost).clamp_min(1e-12)
    return torch.where(tir, torch.ones_like(cos_i), 0.5 * (rs * rs + rp * rp)), cost, tir


def scale_frame(frame: Frame, factor: float) -> Frame:
    """The same frame with the raster scaled by ``factor`` (same gate: a proxy resolution)."""
    from dataclasses import replace as _replace

    def sc(cam):
        fb = cam.filmback
        w = max(1, round(fb.width_px * factor))
        h = max(1, round(fb.height_px * factor))
        return _replace(cam, filmback=_replace(fb, width_px=w, height_px=h))

    return _replace(
        frame, camera=sc(frame.camera), camera_open=sc(frame.camera_open), camera_close=sc(frame.camera_close)
    )


def _mat(m, device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(m, np.float64), dtype=torch.float32, device=device)


def _normalize(v: torch.Tensor) -> torch.Tensor:
    return v / torch.linalg.norm(v, dim=-1, keepdim=True).clamp_min(1e-30)


class Tracer:
    """Trace one :class:`~cinelens.scene.types.Frame` into point samples.

    Parameters
    ----------
    frame : Frame
        Camera (and camera at shutter open / close) and scene.
    settings : TraceSettings, optional
    **overrides
        Fields of :class:`TraceSettings` to change, e.g. ``Tracer(frame, overscan_px=12)``.
    """

    def __init__(self, frame: Frame, settings: TraceSettings | None = None, **overrides: Any):
        settings = settings or TraceSettings()
        names = {f.name for f in fields(TraceSettings)}
        for k in overrides:
            if k not in names:
                raise OptionError(k, overrides[k], "a TraceSettings field: " + ", ".join(sorted(names)))
        self.settings = replace(settings, **overrides)
        self.frame = frame
        self.camera = frame.camera
        dev = self.settings.device or ("cuda" if torch.cuda.is_available() else "cpu")
        self.device = torch.device(dev)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise OptionError("device", dev, "cpu (no CUDA device is available)")
        self.textures = TextureCache(self.device)
        prims = list(frame.scene.primitives)
        self.prims: list[Primitive] = prims
        for p in prims:
            if p.kind not in (*ANALYTIC_KINDS, "mesh", "patch"):
                raise ShotError(f"{p.path}: unsupported shape kind {p.kind!r}")
        self.analytic = [i for i, p in enumerate(prims) if p.kind in ANALYTIC_KINDS]
        self._M = [_mat(p.world_from_object, self.device) for p in prims]
        for p in prims:
            M = np.asarray(p.world_from_object, np.float64)
            if M.shape != (4, 4) or not np.all(np.isfinite(M)) or abs(np.linalg.det(M[:3, :3])) < 1e-300:
                raise ShotError(f"{p.path}: world_from_object must be a finite invertible 4x4 matrix")
        self._Minv = [
            _mat(np.linalg.inv(np.asarray(p.world_from_object, np.float64)), self.device) for p in prims
        ]
        self._bounds = {}
        for i in self.analytic:
            M = np.asarray(prims[i].world_from_object, np.float64)
            r = bounding_radius(prims[i].kind, prims[i].params) * np.linalg.norm(M[:3, :3], 2)
            self._bounds[i] = (
                torch.as_tensor(M[:3, 3], dtype=torch.float32, device=self.device),
                float(r) * 1.0001,
            )
        self.meshes = (
            EmbreeMeshes(prims, self.settings.patch_resolution)
            if any(p.kind in ("mesh", "patch") for p in prims)
            else None
        )
        self._mesh_tables()
        self.surface_ids = torch.tensor(
            [p.surface_id for p in prims] or [0], dtype=torch.int32, device=self.device
        )
        self.lights = list(frame.scene.lights)
        self._light_points = [self._light_samples(L) for L in self.lights]
        fb = self.camera.filmback
        self.pixel_angle = fb.pixel_pitch_mm / self.camera.lens.focal_length_mm
        far = float(self.camera.clipping_range_mm[1])
        self.miss_depth = float(self.settings.miss_depth_mm or min(far, 1e7))

    # ------------------------------------------------------------------ scene tables
    def _mesh_tables(self) -> None:
        self._tri_offset = None
        if self.meshes is None or len(self.meshes) == 0:
            return
        dev = self.device
        offs, off = [], 0
        wtri, nrm, uvs, has_n = [], [], [], []
        for g, wp in zip(self.meshes.geoms, self.meshes.world_points, strict=True):
            offs.append(off)
            off += len(g.triangles)
            wtri.append(wp[g.triangles])
            prim = self.prims[g.prim_index]
            if g.normals is not None:
                Minv = np.linalg.inv(np.asarray(prim.world_from_object, np.float64))
                nrm.append(g.normals @ Minv[:3, :3])  # n_world = Minv^T n (row vectors: n @ Minv)
                has_n.append(np.ones(len(g.triangles), bool))
            else:
                nrm.append(np.zeros((len(g.triangles), 3, 3)))
                has_n.append(np.zeros(len(g.triangles), bool))
            if g.uv is not None:
                uvs.append(g.uv)
            else:
                uvs.append(
                    np.broadcast_to(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), (len(g.triangles), 3, 2))
                )
        self._tri_offset = torch.tensor(offs, dtype=torch.int64, device=dev)
        self._tri_world = torch.as_tensor(np.concatenate(wtri), dtype=torch.float32, device=dev)
        self._tri_normal = torch.as_tensor(np.concatenate(nrm), dtype=torch.float32, device=dev)
        self._tri_has_n = torch.as_tensor(np.concatenate(has_n), device=dev)
        self._tri_uv = torch.as_tensor(np.concatenate(uvs), dtype=torch.float32, device=dev)
        self._geom_prim = torch.as_tensor(self.meshes.prim_of_geom, device=dev)

    def _light_samples(self, L: Light) -> tuple[torch.Tensor, torch.Tensor, bool]:
        """World sample points of a light (K, 3), their weights (K,), and whether it is distant."""
        dev = self.device
        M = np.asarray(L.world_from_light, np.float64)
        if L.kind == "distant":
            return _mat(-L.direction[None, :], dev)[:, :3].reshape(1, 3), torch.ones(1, device=dev), True
        k = max(1, round(math.sqrt(self.settings.light_samples)))
        g = (np.arange(k) + 0.5) / k
        if L.kind == "rect" and (L.width_mm > 0 or L.height_mm > 0):
            # Light-space rect in z = 0, centred; widths in world mm (scale folded by shot/).
            gx, gy = np.meshgrid((g - 0.5) * L.width_mm, (g - 0.5) * L.height_mm)
            loc = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], -1)
            lx = M[:3, 0] / np.linalg.norm(M[:3, 0])
            ly = M[:3, 1] / np.linalg.norm(M[:3, 1])
            pts = M[:3, 3] + loc[:, :1] * lx + loc[:, 1:2] * ly
        elif L.kind == "sphere" and L.radius_mm > 0:
            n = k * k
            i = np.arange(n) + 0.5
            z = 1 - 2 * i / n
            phi = math.pi * (1 + 5**0.5) * i
            r = np.sqrt(1 - z * z)
            pts = M[:3, 3] + L.radius_mm * np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)
        else:
            pts = M[:3, 3][None, :]
        w = np.full(len(pts), 1.0 / len(pts))
        return _mat(pts, dev), torch.as_tensor(w, dtype=torch.float32, device=dev), False

    # ------------------------------------------------------------------ intersection
    def intersect(self, o: torch.Tensor, d: torch.Tensor) -> Hits:
        """Nearest hits of world rays ``o + t d`` (``d`` unit), (N, 3) each, against every primitive."""
        n = o.shape[0]
        dev = o.device
        inf = torch.full((n,), math.inf, device=dev)
        t = inf.clone()
        prim = torch.full((n,), -1, dtype=torch.int64, device=dev)
        z3 = torch.zeros(n, 3, device=dev)
        ng, uv, dpdu, dpdv = z3.clone(), torch.zeros(n, 2, device=dev), z3.clone(), z3.clone()
        for i in self.analytic:
            P = self.prims[i]
            cand = self._bound_candidates(i, o, d, t)
            if cand.numel() == 0:
                continue
            Minv = self._Minv[i]
            oc, dc = o[cand], d[cand]
            h = intersect_shape(P.kind, P.params, oc @ Minv[:3, :3].T + Minv[:3, 3], dc @ Minv[:3, :3].T)
            better = h.t < t[cand]
            if not bool(better.any()):
                continue
            sel = cand[better]
            M = self._M[i]
            t[sel] = h.t[better]
            prim[sel] = i
            ng[sel] = h.normal[better] @ Minv[:3, :3]  # n_world = Minv^T n
            uv[sel] = h.uv[better]
            dpdu[sel] = h.dpdu[better] @ M[:3, :3].T
            dpdv[sel] = h.dpdv[better] @ M[:3, :3].T
        tri = torch.full((n,), -1, dtype=torch.int64, device=dev)
        bary = torch.zeros(n, 2, device=dev)
        ns = ng
        if self._tri_offset is not None:
            r = self.meshes.intersect(o, d)
            mt = torch.as_tensor(r["t"], dtype=torch.float32, device=dev)
            better = mt < t
            if bool(better.any()):
                sel = torch.nonzero(better).flatten()
                geom = torch.as_tensor(r["geom"], device=dev)[sel]
                gt = self._tri_offset[geom] + torch.as_tensor(r["tri"], device=dev)[sel]
                bu = torch.as_tensor(r["u"], dtype=torch.float32, device=dev)[sel]
                bv = torch.as_tensor(r["v"], dtype=torch.float32, device=dev)[sel]
                V = self._tri_world[gt]
                e1, e2 = V[:, 1] - V[:, 0], V[:, 2] - V[:, 0]
                ngm = torch.linalg.cross(e1, e2, dim=-1)
                w = torch.stack([1 - bu - bv, bu, bv], -1)
                T = self._tri_uv[gt]
                uvm = (w[:, :, None] * T).sum(1)
                du1, du2 = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
                det = du1[:, 0] * du2[:, 1] - du1[:, 1] * du2[:, 0]
                ok = det.abs() > 1e-12
                sdet = torch.where(ok, det, torch.ones_like(det))
                pu = (du2[:, 1:2] * e1 - du1[:, 1:2] * e2) / sdet[:, None]
                pv = (-du2[:, 0:1] * e1 + du1[:, 0:1] * e2) / sdet[:, None]
                pu = torch.where(ok[:, None], pu, e1)
                pv = torch.where(ok[:, None], pv, e2)
                nsm = (w[:, :, None] * self._tri_normal[gt]).sum(1)
                nsm = torch.where(self._tri_has_n[gt][:, None], nsm, ngm)
                t = t.clone()
                t[sel] = mt[sel]
                prim = prim.clone()
                prim[sel] = self._geom_prim[geom]
                ng = ng.clone()
                ng[sel] = ngm
                uv = uv.clone()
                uv[sel] = uvm
                dpdu = dpdu.clone()
                dpdu[sel] = pu
                dpdv = dpdv.clone()
                dpdv[sel] = pv
                ns = ng.clone()
                ns[sel] = nsm
                tri[sel] = gt
                bary[sel] = torch.stack([bu, bv], -1)
        ng = _normalize(ng)
        ns = _normalize(ns) if ns is not ng else ng
        p = o + torch.nan_to_num(t, posinf=0.0)[:, None] * d
        return Hits(t, prim, p, ng, ns, uv, dpdu, dpdv, tri, bary)

    def _bound_candidates(
        self, i: int, o: torch.Tensor, d: torch.Tensor, t_max: torch.Tensor
    ) -> torch.Tensor:
        """Indices of the rays that meet primitive ``i``'s bounding sphere before ``t_max``."""
        c, r = self._bounds[i]
        oc = o - c
        b = (oc * d).sum(-1)
        cc = (oc * oc).sum(-1) - r * r
        disc = b * b - cc
        sq = torch.sqrt(disc.clamp_min(0))
        ok = (disc >= 0) & (-b + sq > 0) & (-b - sq < t_max)
        return torch.nonzero(ok).flatten()

    def transmittance(self, o: torch.Tensor, d: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
        """Fraction of light passing ``o + t d`` for ``0 < t < dist`` (shadow rays), (N,).

        Opaque surfaces block the ray. An analytic shape whose material has a constant
        ``opacity < 1`` lets ``1 - opacity`` through (once per shape, without refraction: the
        classic filtered shadow of Whitted-style tracers); meshes and textured opacity block.
        """
        trans = torch.ones(o.shape[0], dtype=o.dtype, device=o.device)
        for i in self.analytic:
            P = self.prims[i]
            cand = self._bound_candidates(i, o, d, dist)
            if cand.numel() == 0:
                continue
            Minv = self._Minv[i]
            oc, dc = o[cand], d[cand]
            h = intersect_shape(P.kind, P.params, oc @ Minv[:3, :3].T + Minv[:3, 3], dc @ Minv[:3, :3].T)
            op = P.material.opacity
            through = 0.0 if isinstance(op, Texture) else min(max(1.0 - float(op), 0.0), 1.0)
            trans[cand] = torch.where(h.t < dist[cand], trans[cand] * through, trans[cand])
        if self._tri_offset is not None:
            occ = torch.as_tensor(self.meshes.occluded(o, d, dist), device=o.device)
            trans = torch.where(occ, torch.zeros_like(trans), trans)
        return trans

    def occluded(self, o: torch.Tensor, d: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
        """True where no light passes ``o + t d`` for ``0 < t < dist``."""
        return self.transmittance(o, d, dist) <= 0

    # ------------------------------------------------------------------ materials
    def _input(self, value, sel_uv: torch.Tensor, fp: torch.Tensor, n_out: int) -> torch.Tensor:
        if isinstance(value, Texture):
            return self.textures.evaluate(value, sel_uv, fp, n_out)
        a = torch.as_tensor(
            np.atleast_1d(np.asarray(value, np.float64)), dtype=torch.float32, device=sel_uv.device
        )
        if n_out == 3 and a.numel() == 1:
            a = a.expand(3)
        return a[:n_out].expand(sel_uv.shape[0], n_out)

    def _material_terms(self, hits: Hits, d: torch.Tensor, path_mm: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-hit material inputs (evaluated textures) and the bumped shading normal."""
        n = hits.t.shape[0]
        dev = hits.t.device
        out = {k: torch.zeros(n, 3, device=dev) for k in ("diffuse", "specular", "emissive")}
        for k in ("roughness", "metallic", "opacity", "ior", "spec_wf"):
            out[k] = torch.zeros(n, device=dev)
        ns = hits.ns.clone()
        cos = (d * hits.ng).sum(-1)
        fp = footprint_uv(path_mm, cos, self.pixel_angle, hits.dpdu, hits.dpdv)
        for i in torch.unique(hits.prim).tolist():
            if i < 0:
                continue
            m: Material = self.prims[i].material
            sel = torch.nonzero(hits.prim == i).flatten()
            suv, sfp = hits.uv[sel], fp[sel]
            out["diffuse"][sel] = self._input(m.diffuse_color, suv, sfp, 3)
            out["specular"][sel] = self._input(m.specular_color, suv, sfp, 3)
            out["emissive"][sel] = self._input(m.emissive_color, suv, sfp, 3)
            out["roughness"][sel] = self._input(m.roughness, suv, sfp, 1)[:, 0]
            out["metallic"][sel] = self._input(m.metallic, suv, sfp, 1)[:, 0]
            out["opacity"][sel] = self._input(m.opacity, suv, sfp, 1)[:, 0]
            out["ior"][sel] = float(m.ior)
            out["spec_wf"][sel] = float(bool(m.use_specular_workflow))
            if m.bump is not None:
                M = np.asarray(self.prims[i].world_from_object, np.float64)
                scale = abs(np.linalg.det(M[:3, :3])) ** (1 / 3)
                ns[sel] = bump_normal(
                    self.textures,
                    m.bump,
                    float(m.bump_scale) * scale,
                    suv,
                    sfp,
                    ns[sel],
                    hits.dpdu[sel],
                    hits.dpdv[sel],
                )
        out["ns"] = ns
        return out

    # ------------------------------------------------------------------ shading
    def _direct(
        self,
        p: torch.Tensor,
        n: torch.Tensor,
        ng: torch.Tensor,
        v: torch.Tensor,
        kd: torch.Tensor,
        ks: torch.Tensor,
        expo: torch.Tensor,
    ) -> torch.Tensor:
        """Sum over lights of visibility x (diffuse + Blinn-Phong specular); (N, 3)."""
        out = torch.zeros_like(p)
        eps = self.settings.ray_epsilon_mm
        origin = p + eps * ng
        for L, (pts, w, distant) in zip(self.lights, self._light_points, strict=True):
            col = torch.as_tensor(np.asarray(L.color, np.float64), dtype=torch.float32, device=p.device)
            for k in range(pts.shape[0]):
                if distant:
                    ldir = pts[k].expand_as(p)
                    dist = torch.full_like(p[:, 0], math.inf)
                else:
                    dl = pts[k] - origin
                    dist = torch.linalg.norm(dl, dim=-1)
                    ldir = dl / dist.clamp_min(1e-20)[:, None]
                ndl = (n * ldir).sum(-1)
                lit = (ndl > 0) & ((ng * ldir).sum(-1) > 0)
                if not bool(lit.any()):
                    continue
                vis = lit.to(p.dtype)
                if self.settings.shadows:
                    sel = torch.nonzero(lit).flatten()
                    vis[sel] = self.transmittance(origin[sel], ldir[sel], dist[sel] - eps)
                e = w[k] * vis
                if self.settings.light_falloff == "inverse_square" and not distant:
                    e = e * (1000.0 / dist.clamp_min(1e-6)) ** 2
                h = _normalize(ldir + v)
                spec = ((n * h).sum(-1).clamp_min(0) ** expo)[:, None] * ks
                out = out + e[:, None] * col * (kd * ndl.clamp_min(0)[:, None] + spec)
        return out

    def shade(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, Hits]:
        """Whitted radiance along world rays, (N, 3), and the primary hits."""
        n = o.shape[0]
        dev = o.device
        rgb = torch.zeros(n, 3, device=dev)
        bg = torch.as_tensor(
            np.asarray(self.frame.scene.background, np.float64), dtype=torch.float32, device=dev
        )
        owner = torch.arange(n, device=dev)
        weight = torch.ones(n, 3, device=dev)
        path = torch.zeros(n, device=dev)
        primary = None
        eps = self.settings.ray_epsilon_mm
        for bounce in range(self.settings.max_depth + 1):
            if o.shape[0] == 0:
                break
            hits = self.intersect(o, d)
            if primary is None:
                primary = hits
            miss = hits.prim < 0
            if bool(miss.any()):
                rgb.index_add_(0, owner[miss], weight[miss] * bg)
            hit = torch.nonzero(~miss).flatten()
            if hit.numel() == 0:
                break
            hs = Hits(*(getattr(hits, f.name)[hit] for f in fields(Hits)))
            dh, wh, own = d[hit], weight[hit], owner[hit]
            ph = path[hit] + hs.t
            mat = self._material_terms(hs, dh, ph)
            ng = hs.ng
            front = (dh * ng).sum(-1) < 0
            ng_f = torch.where(front[:, None], ng, -ng)
            ns = mat["ns"]
            ns = torch.where(front[:, None], ns, -ns)
            # Keep the shading normal in the visible hemisphere.
            ns = torch.where(((ns * dh).sum(-1) > 0)[:, None], ng_f, ns)
            v = -dh
            metal = mat["metallic"][:, None]
            base = mat["diffuse"]
            f0 = torch.where(mat["spec_wf"][:, None] > 0, mat["specular"], 0.04 * (1 - metal) + base * metal)
            kd = base * (1 - metal)
            rough = mat["roughness"].clamp(0.02, 1.0)
            alpha = rough * rough
            expo = (2.0 / (alpha * alpha) - 2.0).clamp(1.0, 1.0e4)
            opac = mat["opacity"].clamp(0, 1)[:, None]
            local = mat["emissive"] + self.settings.ambient * kd
            if self.lights:
                local = local + self._direct(hs.p, ns, ng_f, v, kd, f0, expo)
            rgb.index_add_(0, own, wh * local * opac)
            if bounce == self.settings.max_depth:
                break
            cosi = (v * ns).sum(-1).clamp(0, 1)
            schlick = f0 + (1 - f0) * (1 - cosi)[:, None] ** 5
            kr = schlick * ((1 - rough) ** 2)[:, None] * opac
            # Dielectric interface for transparent surfaces (exact unpolarised Fresnel).
            eta = torch.where(front, 1.0 / mat["ior"].clamp_min(1e-3), mat["ior"].clamp_min(1e-3))
            fr, cost, tir = fresnel_dielectric(cosi, eta)
            kr = kr + (1 - opac) * fr[:, None]
            kt = (1 - opac) * (1 - fr)[:, None]
            refl_d = _normalize(dh + 2 * cosi[:, None] * ns)
            refr_d = _normalize(eta[:, None] * dh + (eta * cosi - cost)[:, None] * ns)
            new_o, new_d, new_w, new_own, new_path = [], [], [], [], []
            wr = wh * kr
            m_r = wr.amax(-1) > 1e-3
            if bool(m_r.any()):
                new_o.append((hs.p + eps * ng_f)[m_r])
                new_d.append(refl_d[m_r])
                new_w.append(wr[m_r])
                new_own.append(own[m_r])
                new_path.append(ph[m_r])
            wt = wh * kt
            m_t = (wt.amax(-1) > 1e-3) & ~tir
            if bool(m_t.any()):
                new_o.append((hs.p - eps * ng_f)[m_t])
                new_d.append(refr_d[m_t])
                new_w.append(wt[m_t])
                new_own.append(own[m_t])
                new_path.append(ph[m_t])
            if not new_o:
                break
            o, d, weight, owner, path = (torch.cat(x) for x in (new_o, new_d, new_w, new_own, new_path))
        return rgb, primary

    # ------------------------------------------------------------------ motion
    def _motion(self, hits: Hits) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """World points of the primary hits at shutter open and close, (N, 3) each."""
        p_open = hits.p.clone()
        p_close = hits.p.clone()
        for i in torch.unique(hits.prim).tolist():
            if i < 0:
                continue
            P = self.prims[i]
            sel = torch.nonzero(hits.prim == i).flatten()
            Mo = _mat(P.world_from_object_open, self.device)
            Mc = _mat(P.world_from_object_close, self.device)
            deforming = False
            if (
                P.kind in ("mesh", "patch")
                and P.mesh is not None
                and (P.mesh.points_open is not None or P.mesh.points_close is not None)
            ):
                deforming = True
            if deforming:
                g = next(g for g in self.meshes.geoms if g.prim_index == i)
                gi = self.meshes.geoms.index(g)
                local_tri = (hits.tri[sel] - self._tri_offset[gi]).cpu().numpy()
                b = hits.bary[sel].cpu().numpy().astype(np.float64)
                w = np.stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], -1)
                corners = g.triangles[local_tri]
                po = (w[:, :, None] * g.points_open[corners]).sum(1)
                pc = (w[:, :, None] * g.points_close[corners]).sum(1)
                po_t = torch.as_tensor(po, dtype=torch.float32, device=self.device)
                pc_t = torch.as_tensor(pc, dtype=torch.float32, device=self.device)
            else:
                Minv = self._Minv[i]
                pobj = hits.p[sel] @ Minv[:3, :3].T + Minv[:3, 3]
                po_t = pc_t = pobj
            p_open[sel] = po_t @ Mo[:3, :3].T + Mo[:3, 3]
            p_close[sel] = pc_t @ Mc[:3, :3].T + Mc[:3, 3]
        return p_open, p_close

    # ------------------------------------------------------------------ samples
    def trace_points(self, x_px: torch.Tensor, y_px: torch.Tensor) -> dict[str, torch.Tensor]:
        """Trace pin-hole rays through raster positions (N,) px; per-sample fields (not yet a buffer)."""
        outs: list[dict[str, torch.Tensor]] = []
        cs = self.settings.chunk_rays
        for s in range(0, x_px.shape[0], cs):
            outs.append(self._trace_chunk(x_px[s : s + cs], y_px[s : s + cs]))
        if not outs:
            return self._trace_chunk(x_px, y_px)
        return {k: torch.cat([o[k] for o in outs]) for k in outs[0]}

    def _trace_chunk(self, x_px: torch.Tensor, y_px: torch.Tensor) -> dict[str, torch.Tensor]:
        cam = self.camera
        x64 = x_px.to(self.device, torch.float64)
        y64 = y_px.to(self.device, torch.float64)
        o, d = cam.pinhole_rays(x64, y64)
        o, d = o.to(torch.float32).contiguous(), d.to(torch.float32).contiguous()
        rgb, hits = self.shade(o, d)
        miss = hits.prim < 0
        _, _, depth = cam.project(hits.p.to(torch.float64))
        depth = torch.where(miss, torch.full_like(depth, self.miss_depth), depth).to(torch.float32)
        sid = torch.where(
            miss, torch.full_like(hits.prim, -1), self.surface_ids[hits.prim.clamp_min(0)].to(torch.int64)
        ).to(torch.int32)
        sh = cam.shutter
        n = x_px.shape[0]
        motion = torch.zeros(n, 2, device=self.device)
        d_open = depth.clone()
        d_close = depth.clone()
        cam_o, cam_c = self.frame.camera_open, self.frame.camera_close
        if sh.duration > 0:
            p_open, p_close = self._motion(hits)
            far = 1e4 * self.miss_depth
            # Rays that miss: a point (almost) at infinity along the frame's ray, so only the
            # camera's rotation moves it.
            p_open = torch.where(miss[:, None], o + far * d, p_open).to(torch.float64)
            p_close = torch.where(miss[:, None], o + far * d, p_close).to(torch.float64)
            xo, yo, zo = cam_o.project(p_open)
            xc, yc, zc = cam_c.project(p_close)
            motion = torch.stack([xc - xo, yc - yo], -1).to(torch.float32)
            d_open = torch.where(miss, depth, zo.to(torch.float32))
            d_close = torch.where(miss, depth, zc.to(torch.float32))
        return {
            "rgb": rgb,
            "depth": depth,
            "surface_id": sid,
            "motion": motion,
            "depth_open": d_open,
            "depth_close": d_close,
        }

    def run(self) -> TraceResult:
        """Trace the frame: samples plus the pin-hole image and its AOVs."""
        threads = self.settings.threads
        if threads is None or self.device.type != "cpu":
            return self._run()
        old = torch.get_num_threads()
        torch.set_num_threads(int(threads))
        try:
            return self._run()
        finally:
            torch.set_num_threads(old)

    def _run(self) -> TraceResult:
        t0 = time.perf_counter()
        fb = self.camera.filmback
        W, H = fb.width_px, fb.height_px
        margin = int(math.ceil(self.settings.overscan_px - 1e-9))
        res: AdaptiveResult = adaptive_sample(
            W, H, margin, self.settings.aa_levels, self.settings.aa_threshold, self.trace_points, self.device
        )
        v = res.values
        img = pixel_image(res, v["rgb"], W, H)
        S = res.scale
        # AOVs: the centre sample of a split pixel, else the pixel's top-left corner.
        jy, jx = torch.meshgrid(
            torch.arange(H, device=self.device), torch.arange(W, device=self.device), indexing="ij"
        )
        X = (jx.flatten() + margin) * S
        Y = (jy.flatten() + margin) * S
        ic = res.lookup(X + S // 2, Y + S // 2) if S > 1 else torch.full_like(X, -1)
        it = res.lookup(X, Y)
        idx = torch.where(ic >= 0, ic, it)
        depth_img = v["depth"][idx].reshape(H, W)
        sid_img = v["surface_id"][idx].reshape(H, W)
        mot_img = v["motion"][idx].reshape(H, W, 2)
        # Pixel-major order (the deep file's order): pixel of floor(x), floor(y), then lattice order.
        fxy = res.film_xy()
        kx = torch.remainder(res.keys, res.stride)
        ky = torch.div(res.keys, res.stride, rounding_mode="floor")
        Wt = W + 2 * margin + 1
        pix = torch.div(ky, S, rounding_mode="floor") * Wt + torch.div(kx, S, rounding_mode="floor")
        sub = torch.remainder(ky, S) * S + torch.remainder(kx, S)
        order = torch.argsort(pix * S * S + sub)
        weight = res.weights()
        samples = SampleBuffer(
            film_xy=fxy[order],
            rgb=v["rgb"][order],
            depth=v["depth"][order],
            surface_id=v["surface_id"][order],
            width_px=W,
            height_px=H,
            motion=v["motion"][order],
            depth_open=v["depth_open"][order],
            depth_close=v["depth_close"][order],
            weight=weight[order],
            overscan_px=float(margin),
            shutter=(float(self.camera.shutter.open), float(self.camera.shutter.close)),
            id_to_path=dict(self.frame.scene.id_to_path) or {p.surface_id: p.path for p in self.prims},
            metadata=self.metadata(),
        )
        secs = time.perf_counter() - t0
        samples.metadata["trace_seconds"] = round(secs, 3)
        samples.metadata["samples_per_level"] = list(res.counts)
        return TraceResult(samples, img, depth_img, sid_img, mot_img, list(res.counts), secs)

    def trace(self) -> SampleBuffer:
        """Trace the frame into point samples (see :meth:`run` for the image as well)."""
        return self.run().samples

    def metadata(self) -> dict[str, Any]:
        """Camera, lens, frame and settings values (JSON-serialisable)."""
        cam = self.camera
        lens, fb = cam.lens, cam.filmback
        return {
            "frame": float(self.frame.time),
            "camera": {
                "world_from_camera": np.asarray(cam.world_from_camera, np.float64).tolist(),
                "filmback_mm": [fb.width_mm, fb.height_mm],
                "offset_mm": [fb.offset_x_mm, fb.offset_y_mm],
                "resolution_px": [fb.width_px, fb.height_px],
                "shutter": [cam.shutter.open, cam.shutter.close],
                "exposure": cam.exposure,
                "clipping_range_mm": list(cam.clipping_range_mm),
            },
            "lens": {
                "focal_length_mm": lens.focal_length_mm,
                "f_number": lens.f_number,
                "focus_distance_mm": lens.focus_distance_mm,
                "aperture_blades": lens.aperture.blades,
            },
            "trace": {
                "aa_levels": self.settings.aa_levels,
                "aa_threshold": self.settings.aa_threshold,
                "max_depth": self.settings.max_depth,
                "overscan_px": self.settings.overscan_px,
                "light_falloff": self.settings.light_falloff,
            },
        }
