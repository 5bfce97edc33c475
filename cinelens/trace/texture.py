"""Filtered texture lookups and Blinn (1978) bump mapping.

Textures are read once through :func:`cinelens.image.read_texture` (decoded to linear), kept on
the tracer's device as a mip pyramid (2x2 box reduction per level), and looked up trilinearly:
bilinear within the two levels that bracket the sample's footprint, blended linearly between
them (Williams 1983). The footprint is the width in ``uv`` units of the film area a sample
stands for, projected onto the surface; it picks the level ``log2(footprint * texels)``.

Orientation: USD's ``st`` puts ``t = 0`` at the **bottom** row of the image; texel row
``(1 - t) * height`` is read, so an image maps upright.
"""

from __future__ import annotations

import numpy as np
import torch

from cinelens.errors import ShotError
from cinelens.image import read_texture
from cinelens.scene.types import Texture


class MipTexture:
    """A texture's mip pyramid on a device.

    Parameters
    ----------
    image : numpy.ndarray, (H, W, C) linear float
    device : torch.device
    """

    def __init__(self, image: np.ndarray, device: torch.device | str = "cpu"):
        a = torch.as_tensor(np.ascontiguousarray(image, dtype=np.float32), device=device)
        if a.dim() == 2:
            a = a[..., None]
        self.levels: list[torch.Tensor] = [a]
        while max(a.shape[0], a.shape[1]) > 1:
            h, w = a.shape[0], a.shape[1]
            a2 = a
            if h > 1:
                a2 = a2[: h // 2 * 2].reshape(h // 2, 2, a2.shape[1], -1).mean(1)
            if w > 1:
                a2 = a2[:, : w // 2 * 2].reshape(a2.shape[0], w // 2, 2, -1).mean(2)
            a = a2
            self.levels.append(a)

    @property
    def height(self) -> int:
        return int(self.levels[0].shape[0])

    @property
    def width(self) -> int:
        return int(self.levels[0].shape[1])

    @property
    def channels(self) -> int:
        return int(self.levels[0].shape[2])

    @staticmethod
    def _wrap(i: torch.Tensor, n: int, mode: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Integer texel indices wrapped by ``mode``; second value: False where 'black' leaves the image."""
        inside = (i >= 0) & (i < n)
        if mode == "clamp":
            return i.clamp(0, n - 1), torch.ones_like(inside)
        if mode == "mirror":
            m = torch.remainder(i, 2 * n)
            return torch.where(m >= n, 2 * n - 1 - m, m), torch.ones_like(inside)
        if mode == "black":
            return i.clamp(0, n - 1), inside
        return torch.remainder(i, n), torch.ones_like(inside)

    def _bilinear(
        self, level: int, u: torch.Tensor, v: torch.Tensor, wrap_s: str, wrap_t: str
    ) -> torch.Tensor:
        img = self.levels[level]
        h, w = img.shape[0], img.shape[1]
        x = u * w - 0.5
        y = (1.0 - v) * h - 0.5  # USD st: t = 0 is the bottom row
        x0 = torch.floor(x)
        y0 = torch.floor(y)
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        x0 = x0.long()
        y0 = y0.long()
        out = 0
        for dy, wy in ((0, 1 - fy), (1, fy)):
            yi, oky = self._wrap(y0 + dy, h, wrap_t)
            for dx, wx in ((0, 1 - fx), (1, fx)):
                xi, okx = self._wrap(x0 + dx, w, wrap_s)
                val = img[yi, xi] * (okx & oky)[:, None].to(img.dtype)
                out = out + wx * wy * val
        return out

    def lookup(
        self,
        uv: torch.Tensor,
        footprint: torch.Tensor | None = None,
        wrap_s: str = "repeat",
        wrap_t: str = "repeat",
    ) -> torch.Tensor:
        """Trilinear filtered lookup.

        Parameters
        ----------
        uv : torch.Tensor, (N, 2)
        footprint : torch.Tensor or None, (N,)
            Filter width in uv units (None: the finest level, bilinear).

        Returns
        -------
        torch.Tensor, (N, C)
        """
        u, v = uv[:, 0], uv[:, 1]
        if footprint is None or len(self.levels) == 1:
            return self._bilinear(0, u, v, wrap_s, wrap_t)
        lod = torch.log2((footprint * max(self.width, self.height)).clamp_min(1e-8)).clamp(
            0, len(self.levels) - 1
        )
        l0 = torch.floor(lod).long()
        frac = (lod - l0.to(lod.dtype))[:, None]
        out = torch.zeros(uv.shape[0], self.channels, dtype=self.levels[0].dtype, device=uv.device)
        for lv in torch.unique(l0).tolist():
            sel = torch.nonzero(l0 == lv).flatten()
            a = self._bilinear(lv, u[sel], v[sel], wrap_s, wrap_t)
            b = self._bilinear(min(lv + 1, len(self.levels) - 1), u[sel], v[sel], wrap_s, wrap_t)
            out[sel] = a * (1 - frac[sel]) + b * frac[sel]
        return out


class TextureCache:
    """Loads each texture file once per device."""

    def __init__(self, device: torch.device | str = "cpu"):
        self.device = torch.device(device)
        self._cache: dict[tuple[str, str], MipTexture] = {}

    def get(self, tex: Texture) -> MipTexture:
        key = (tex.path, tex.color_space)
        if key not in self._cache:
            img = read_texture(tex.path, tex.color_space)
            self._cache[key] = MipTexture(img, self.device)
        return self._cache[key]

    def evaluate(
        self, tex: Texture, uv: torch.Tensor, footprint: torch.Tensor | None, n_out: int
    ) -> torch.Tensor:
        """Look up ``tex`` and apply ``scale``/``bias`` and the output channel selection.

        Returns (N, n_out): ``n_out`` 3 for colours, 1 for scalars.
        """
        mt = self.get(tex)
        val = mt.lookup(uv, footprint, tex.wrap_s, tex.wrap_t)
        c = val.shape[1]
        if c == 1:
            rgba = torch.cat([val.expand(-1, 3), torch.ones_like(val)], 1)
        elif c == 2:
            rgba = torch.cat([val[:, :1].expand(-1, 3), val[:, 1:2]], 1)
        elif c == 3:
            rgba = torch.cat([val, torch.ones_like(val[:, :1])], 1)
        else:
            rgba = val[:, :4]
        scale = torch.as_tensor(np.asarray(tex.scale, np.float64), dtype=rgba.dtype, device=rgba.device)
        bias = torch.as_tensor(np.asarray(tex.bias, np.float64), dtype=rgba.dtype, device=rgba.device)
        rgba = rgba * scale + bias
        ch = tex.channel.lower()
        if ch == "rgb":
            out = rgba[:, :3]
        elif ch in "rgba" and len(ch) == 1:
            out = rgba[:, "rgba".index(ch)][:, None]
        else:
            raise ShotError(f"texture {tex.path}: unknown output channel {tex.channel!r}")
        if n_out == 3 and out.shape[1] == 1:
            out = out.expand(-1, 3)
        if n_out == 1 and out.shape[1] == 3:
            out = out[:, :1]
        return out


def blinn_bump(
    normal: torch.Tensor, dpdu: torch.Tensor, dpdv: torch.Tensor, f_u: torch.Tensor, f_v: torch.Tensor
) -> torch.Tensor:
    """Blinn's (1978) perturbed normal, normalised.

    Blinn: ``N' = N + D``, ``D = (F_u (N x P_v) - F_v (N x P_u)) / |N|`` with ``N = P_u x P_v``, the
    normal of the displaced surface ``P + F N/|N|`` to first order. Here ``normal`` is the unit
    (possibly face-forwarded) normal, so ``D`` is divided by ``|P_u x P_v|`` once more and its sign
    follows the orientation of ``P_u x P_v`` relative to ``normal``.

    Parameters
    ----------
    normal : torch.Tensor, (N, 3)
        Unit world normals.
    dpdu, dpdv : torch.Tensor, (N, 3)
        World tangents, mm per unit uv.
    f_u, f_v : torch.Tensor, (N,)
        Height derivatives, mm per unit uv.
    """
    cr = torch.linalg.cross(dpdu, dpdv, dim=-1)
    area = torch.linalg.norm(cr, dim=-1, keepdim=True).clamp_min(1e-20)
    s = torch.where((cr * normal).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(normal.dtype)
    d = f_u[:, None] * torch.linalg.cross(normal, dpdv, dim=-1) - f_v[:, None] * torch.linalg.cross(
        normal, dpdu, dim=-1
    )
    n2 = normal + s * d / area
    return n2 / torch.linalg.norm(n2, dim=-1, keepdim=True).clamp_min(1e-20)


def bump_normal(
    cache: TextureCache,
    tex: Texture,
    amplitude_mm: float,
    uv: torch.Tensor,
    footprint: torch.Tensor | None,
    normal: torch.Tensor,
    dpdu: torch.Tensor,
    dpdv: torch.Tensor,
) -> torch.Tensor:
    """Perturb unit world ``normal`` (N, 3) by a height texture (Blinn 1978); returns unit normals.

    Height derivatives are central differences of the filtered lookup, ``max(footprint, 1 texel)``
    apart in uv, so the wrinkles are filtered like any texture; ``amplitude_mm`` is the world
    height of a unit texture value.
    """
    mt = cache.get(tex)
    texel = 1.0 / max(mt.width, mt.height)
    h = torch.full_like(uv[:, 0], texel) if footprint is None else footprint.clamp_min(texel)
    zero = torch.zeros_like(h)
    du = torch.stack([h, zero], -1)
    dv = torch.stack([zero, h], -1)

    def height(q):
        return cache.evaluate(tex, q, footprint, 1)[:, 0]

    f_u = amplitude_mm * (height(uv + du) - height(uv - du)) / (2 * h)
    f_v = amplitude_mm * (height(uv + dv) - height(uv - dv)) / (2 * h)
    return blinn_bump(normal, dpdu, dpdv, f_u, f_v)


def footprint_uv(
    distance_mm: torch.Tensor,
    cos_theta: torch.Tensor,
    pixel_angle: float,
    dpdu: torch.Tensor,
    dpdv: torch.Tensor,
) -> torch.Tensor:
    """Width of a sample's footprint in uv units.

    ``distance * pixel_angle / |cos theta|`` is the world width of the film area of one sample
    projected on the surface (capped at 8x at grazing angles); dividing by the tangent lengths
    turns it into uv units (the larger of the two directions).
    """
    w = distance_mm * pixel_angle / cos_theta.abs().clamp_min(0.125)
    lu = torch.linalg.norm(dpdu, dim=-1).clamp_min(1e-20)
    lv = torch.linalg.norm(dpdv, dim=-1).clamp_min(1e-20)
    return torch.maximum(w / lu, w / lv)


__all__ = ["MipTexture", "TextureCache", "blinn_bump", "bump_normal", "footprint_uv"]
