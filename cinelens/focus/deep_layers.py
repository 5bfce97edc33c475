"""The layered composite's layers as deep samples: one sample per layer per pixel, front to back.

The layered composite (:mod:`.composite`) resolves each depth layer ``k`` into its own premultiplied image
``(c_k, a_k)`` and composites them front to back with "over":

    out = sum_k T_k c_k,   alpha = sum_k T_k a_k,   T_k = prod_{j<k} (1 - a_j),

which is exactly how OpenEXR flattens a pixel's deep samples sorted front to back ("Interpreting OpenEXR
Deep Pixels": point samples, ``ZBack = Z``, composited with "over"). So each layer that adds anything to
a pixel becomes one deep sample there, with its premultiplied colour, its alpha and its depth; the deep
file flattens to the flat output, to float32 rounding. A layer hidden behind an opaque nearer one keeps
its sample (a deep compositor can put something between the two).

With ``subpixel = s > 1`` the flat output is the average of the composite over each pixel's ``s x s``
squares, and "over" does not commute with that average: the squares' average of the layers' own images
would not flatten to it. There, layer ``k``'s sample is its part of the average, ``V_k = mean(T_k c_k,
T_k a_k)`` over the squares, put behind the pixel's nearer samples: alpha ``V_k^a / T'_k`` and colour
``V_k^c / T'_k`` with ``T'_k = prod_{j<k} (1 - alpha_j)`` the transmittance of those samples, so that the
flattening ``sum_k T'_k (colour_k, alpha_k) = sum_k V_k`` is the flat output again. (Where the nearer
layers cover every square, the layer's sample is left out.) Its depth is the squares' mean weighted by the
part seen, ``T_k a_k``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

#: Below this transmittance of the nearer samples a farther layer's part of a pixel is rounding, not light
#: (``subpixel > 1``: its alpha would be a quotient of rounding errors).
MIN_TRANSMITTANCE = 1e-7


def visible_layers(layers: list, s: int) -> list:
    """The layers of an ``s``-times raster as the deep samples of the output's pixels (module docstring).

    Parameters
    ----------
    layers : list of (rgba (4, s H, s W), depth (s H, s W) mm), front to back
        Each layer's own premultiplied image on the sub-pixel raster.
    s : int
        Squares per pixel along each axis.

    Returns
    -------
    list of (rgba (4, H, W) float32, depth (H, W) float32 mm)
        Flattening them front to back gives the squares' average of the composite.
    """
    if not layers:
        return []
    trans = torch.ones_like(layers[0][0][3])  # T_k on the squares, as the composite multiplies it
    T = None  # T'_k: the pixel's transmittance of the nearer samples, as OpenEXR's flattening has it
    out = []
    for rgba, z in layers:
        seen = trans * rgba  # (4, sH, sW): the layer's part of the composite
        trans = trans * (1.0 - rgba[3])
        v = F.avg_pool2d(seen[None], s)[0]  # (4, H, W)
        w = v[3]
        zw = F.avg_pool2d((seen[3] * z)[None, None], s)[0, 0]
        zm = F.avg_pool2d(z[None, None], s)[0, 0]
        depth = torch.where(w > 0, zw / torch.where(w > 0, w, torch.ones_like(w)), zm)
        if T is None:
            T = torch.ones_like(w)
        ok = T > MIN_TRANSMITTANCE
        inv = torch.where(ok, 1.0 / torch.where(ok, T, torch.ones_like(T)), torch.zeros_like(T))
        sample = v * inv
        sample[3].clamp_(0.0, 1.0)
        out.append((sample.float(), depth.float()))
        T = T * (1.0 - sample[3])
    return out


@dataclass
class DeepLayers:
    """Deep samples of a frame, sorted front to back within each pixel (numpy-ready torch tensors, CPU).

    Attributes
    ----------
    width, height : int
        The frame, px.
    pixel : (N,) int64
        Each sample's pixel, ``row * width + column``; non-decreasing.
    rgba : (N, 4) float32
        Premultiplied colour and alpha.
    depth : (N,) float32
        Depth, mm (``Z = ZBack``: point samples).
    layer : (N,) int64
        The composite's layer the sample comes from (0 the nearest).
    """

    width: int
    height: int
    pixel: torch.Tensor
    rgba: torch.Tensor
    depth: torch.Tensor
    layer: torch.Tensor

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    @property
    def counts(self) -> torch.Tensor:
        """(H * W,) int64 samples per pixel."""
        return torch.bincount(self.pixel, minlength=self.width * self.height)

    def flatten(self) -> torch.Tensor:
        """OpenEXR's flattening, front-to-back "over" of each pixel's samples: (H, W, 4) float64."""
        n = len(self)
        counts = self.counts
        first = torch.cumsum(counts, 0) - counts
        rank = torch.arange(n) - first[self.pixel]
        trans = torch.ones(self.width * self.height, dtype=torch.float64)
        out = torch.zeros(self.width * self.height, 4, dtype=torch.float64)
        rgba = self.rgba.double()
        for r in range(int(rank.max()) + 1 if n else 0):  # one pass per sample rank, vectorised over pixels
            at = rank == r
            p = self.pixel[at]
            out[p] += trans[p, None] * rgba[at]
            trans[p] = trans[p] * (1.0 - rgba[at, 3])
        return out.view(self.height, self.width, 4)


def deep_layers(layers: list, width: int, height: int) -> DeepLayers:
    """Each layer's sample in every pixel it adds anything to (alpha > 0 or any colour), front to back.

    ``layers``: per layer, front to back, ``(rgba (4, H, W), depth (H, W) mm)``
    (:attr:`cinelens.focus.processor.FocusResult.layers`). Within a pixel the samples are sorted by depth
    (the layers are disjoint depth ranges, so this is their order; ties keep it).
    """
    if not layers:
        e = torch.zeros(0, dtype=torch.int64)
        return DeepLayers(width, height, e, torch.zeros(0, 4), torch.zeros(0), e)
    rgba = torch.stack([r.detach().float().cpu() for r, _ in layers])  # (L, 4, H, W)
    depth = torch.stack([z.detach().float().cpu() for _, z in layers])  # (L, H, W)
    if rgba.shape[-2:] != (height, width):
        raise ValueError(f"layers are {tuple(rgba.shape[-2:])}, the frame is {(height, width)}")
    keep = (rgba[:, 3] > 0) | (rgba[:, 0:3] != 0).any(dim=1)  # (L, H, W)
    k, i, j = torch.nonzero(keep, as_tuple=True)
    pix = i * width + j
    z = depth[k, i, j]
    # front to back within each pixel: by depth, ties in layer order (stable sorts, last key first)
    order = torch.argsort(k, stable=True)
    order = order[torch.argsort(z[order], stable=True)]
    order = order[torch.argsort(pix[order], stable=True)]
    k, i, j, pix, z = k[order], i[order], j[order], pix[order], z[order]
    return DeepLayers(width, height, pix, rgba[k, :, i, j].contiguous(), z.contiguous(), k)
