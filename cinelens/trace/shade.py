"""Whitted shading of world rays: materials, direct light with shadow rays, reflection and refraction.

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
from dataclasses import fields

import numpy as np
import torch

from cinelens.scene.types import Material, Texture
from cinelens.trace.compile import SceneTables
from cinelens.trace.intersect import Hits, intersect, normalize, transmittance
from cinelens.trace.settings import TraceSettings
from cinelens.trace.texture import TextureCache, bump_normal, footprint_uv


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


def material_input(
    textures: TextureCache, value, sel_uv: torch.Tensor, fp: torch.Tensor, n_out: int
) -> torch.Tensor:
    """A material input at the hits, (N, n_out): a texture lookup, or a constant broadcast."""
    if isinstance(value, Texture):
        return textures.evaluate(value, sel_uv, fp, n_out)
    a = torch.as_tensor(
        np.atleast_1d(np.asarray(value, np.float64)), dtype=torch.float32, device=sel_uv.device
    )
    if n_out == 3 and a.numel() == 1:
        a = a.expand(3)
    return a[:n_out].expand(sel_uv.shape[0], n_out)


def material_terms(
    scene: SceneTables, hits: Hits, d: torch.Tensor, path_mm: torch.Tensor, pixel_angle: float
) -> dict[str, torch.Tensor]:
    """Per-hit material inputs (evaluated textures) and the bumped shading normal."""
    n = hits.t.shape[0]
    dev = hits.t.device
    out = {k: torch.zeros(n, 3, device=dev) for k in ("diffuse", "specular", "emissive")}
    for k in ("roughness", "metallic", "opacity", "ior", "spec_wf"):
        out[k] = torch.zeros(n, device=dev)
    ns = hits.ns.clone()
    cos = (d * hits.ng).sum(-1)
    fp = footprint_uv(path_mm, cos, pixel_angle, hits.dpdu, hits.dpdv)
    for i in torch.unique(hits.prim).tolist():
        if i < 0:
            continue
        m: Material = scene.prims[i].material
        sel = torch.nonzero(hits.prim == i).flatten()
        suv, sfp = hits.uv[sel], fp[sel]
        out["diffuse"][sel] = material_input(scene.textures, m.diffuse_color, suv, sfp, 3)
        out["specular"][sel] = material_input(scene.textures, m.specular_color, suv, sfp, 3)
        out["emissive"][sel] = material_input(scene.textures, m.emissive_color, suv, sfp, 3)
        out["roughness"][sel] = material_input(scene.textures, m.roughness, suv, sfp, 1)[:, 0]
        out["metallic"][sel] = material_input(scene.textures, m.metallic, suv, sfp, 1)[:, 0]
        out["opacity"][sel] = material_input(scene.textures, m.opacity, suv, sfp, 1)[:, 0]
        out["ior"][sel] = float(m.ior)
        out["spec_wf"][sel] = float(bool(m.use_specular_workflow))
        if m.bump is not None:
            M = np.asarray(scene.prims[i].world_from_object, np.float64)
            scale = abs(np.linalg.det(M[:3, :3])) ** (1 / 3)
            ns[sel] = bump_normal(
                scene.textures,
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


def direct_light(
    scene: SceneTables,
    settings: TraceSettings,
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
    eps = settings.ray_epsilon_mm
    origin = p + eps * ng
    for L, lp in zip(scene.lights, scene.light_points, strict=True):
        pts, w, distant = lp.points, lp.weights, lp.distant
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
            if settings.shadows:
                sel = torch.nonzero(lit).flatten()
                target = None if distant else pts[k].to(p.dtype)
                vis[sel] = transmittance(scene, origin[sel], ldir[sel], dist[sel] - eps, target)
            e = w[k] * vis
            if settings.light_falloff == "inverse_square" and not distant:
                e = e * (1000.0 / dist.clamp_min(1e-6)) ** 2
            h = normalize(ldir + v)
            spec = ((n * h).sum(-1).clamp_min(0) ** expo)[:, None] * ks
            out = out + e[:, None] * col * (kd * ndl.clamp_min(0)[:, None] + spec)
    return out


def shade(
    scene: SceneTables,
    settings: TraceSettings,
    o: torch.Tensor,
    d: torch.Tensor,
    pixel_angle: float,
    first: Hits | None = None,
    path0: torch.Tensor | None = None,
) -> tuple[torch.Tensor, Hits]:
    """Whitted radiance along world rays, (N, 3), and the primary hits.

    ``first``: the rays' nearest hits when already known (not intersected again). ``path0``: (N,) mm
    already travelled from the eye to ``o`` (0 by default; a ray continued past a nearer surface starts
    there), for the texture filter's footprint.
    """
    n = o.shape[0]
    dev = o.device
    rgb = torch.zeros(n, 3, device=dev)
    bg = torch.as_tensor(scene.background, dtype=torch.float32, device=dev)
    owner = torch.arange(n, device=dev)
    weight = torch.ones(n, 3, device=dev)
    path = torch.zeros(n, device=dev) if path0 is None else path0.to(dev, torch.float32)
    primary = None
    eps = settings.ray_epsilon_mm
    for bounce in range(settings.max_depth + 1):
        if o.shape[0] == 0:
            break
        hits = first if (bounce == 0 and first is not None) else intersect(scene, o, d)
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
        mat = material_terms(scene, hs, dh, ph, pixel_angle)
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
        local = mat["emissive"] + settings.ambient * kd
        if scene.lights:
            local = local + direct_light(scene, settings, hs.p, ns, ng_f, v, kd, f0, expo)
        rgb.index_add_(0, own, wh * local * opac)
        if bounce == settings.max_depth:
            break
        cosi = (v * ns).sum(-1).clamp(0, 1)
        schlick = f0 + (1 - f0) * (1 - cosi)[:, None] ** 5
        kr = schlick * ((1 - rough) ** 2)[:, None] * opac
        # Dielectric interface for transparent surfaces (exact unpolarised Fresnel).
        eta = torch.where(front, 1.0 / mat["ior"].clamp_min(1e-3), mat["ior"].clamp_min(1e-3))
        fr, cost, tir = fresnel_dielectric(cosi, eta)
        kr = kr + (1 - opac) * fr[:, None]
        kt = (1 - opac) * (1 - fr)[:, None]
        refl_d = normalize(dh + 2 * cosi[:, None] * ns)
        refr_d = normalize(eta[:, None] * dh + (eta * cosi - cost)[:, None] * ns)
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
