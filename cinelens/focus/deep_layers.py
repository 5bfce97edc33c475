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

import numpy as np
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
    """Deep samples of a frame, sorted front to back within each pixel (numpy arrays).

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
    pixel: np.ndarray
    rgba: np.ndarray
    depth: np.ndarray
    layer: np.ndarray

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    @property
    def counts(self) -> np.ndarray:
        """(H * W,) int64 samples per pixel."""
        return np.bincount(self.pixel, minlength=self.width * self.height)

    def flatten(self) -> np.ndarray:
        """OpenEXR's flattening, front-to-back "over" of each pixel's samples: (H, W, 4) float64."""
        n = len(self)
        counts = self.counts
        rank = np.arange(n) - (np.cumsum(counts) - counts)[self.pixel]
        trans = np.ones(self.width * self.height)
        out = np.zeros((self.width * self.height, 4))
        rgba = self.rgba.astype(np.float64)
        for r in range(int(rank.max()) + 1 if n else 0):  # one pass per sample rank, vectorised over pixels
            at = rank == r
            p = self.pixel[at]  # one sample per pixel at each rank: no repeated index
            out[p] += trans[p, None] * rgba[at]
            trans[p] *= 1.0 - rgba[at, 3]
        return out.reshape(self.height, self.width, 4)


def deep_layers(layers: list, width: int, height: int) -> DeepLayers:
    """Each layer's sample in every pixel it adds anything to (alpha > 0 or any colour), front to back.

    ``layers``: per layer, front to back, ``(rgba (4, H, W), depth (H, W) mm)`` tensors
    (:attr:`cinelens.focus.processor.FocusResult.layers`). Within a pixel the samples are sorted by depth
    (the layers are disjoint depth ranges, so this is their order; ties keep it).
    """
    if not layers:
        e = np.zeros(0, np.int64)
        return DeepLayers(width, height, e, np.zeros((0, 4), np.float32), np.zeros(0, np.float32), e)
    rgba = torch.stack([r.detach().float() for r, _ in layers]).cpu().numpy()  # (L, 4, H, W)
    depth = torch.stack([z.detach().float() for _, z in layers]).cpu().numpy()  # (L, H, W)
    if rgba.shape[-2:] != (height, width):
        raise ValueError(f"layers are {tuple(rgba.shape[-2:])}, the frame is {(height, width)}")
    keep = (rgba[:, 3] > 0) | (rgba[:, 0:3] != 0).any(axis=1)  # (L, H, W)
    k, i, j = np.nonzero(keep)
    pix = i * width + j
    z = depth[k, i, j]
    order = np.lexsort((k, z, pix))  # by pixel, then depth, ties in layer order
    k, i, j = k[order], i[order], j[order]
    return DeepLayers(
        width,
        height,
        pix[order].astype(np.int64),
        np.ascontiguousarray(rgba[k, :, i, j], dtype=np.float32),
        np.ascontiguousarray(z[order], dtype=np.float32),
        k.astype(np.int64),
    )
