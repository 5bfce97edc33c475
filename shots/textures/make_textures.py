"""Regenerate the textures of the bundled shots (run: ``python shots/textures/make_textures.py``).

* ``grace_hopper.jpg`` — the cube's picture (the paper mapped a mandrill onto its cube; that
  USC-SIPI image has no clear licence, so cinelens uses a public-domain portrait instead).
  It is cropped to 512 x 512 from matplotlib's bundled sample image
  ``mpl-data/sample_data/grace_hopper.jpg``. See ``README.md`` beside this script.
* ``wrinkle.png`` — the brown sphere's bump (height) map for Blinn's wrinkled surfaces, made here
  procedurally from a fixed seed: a tileable sum of random low-frequency waves whose absolute
  value gives creases. Ours, licensed with cinelens (Apache-2.0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio

HERE = Path(__file__).resolve().parent


def _write(path: Path, pixels: np.ndarray, fmt, **attrs) -> None:
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    for k, v in attrs.items():
        spec.attribute(k, v)
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec):
        raise OSError(oiio.geterror())
    out.write_image(pixels)
    out.close()


def hopper() -> None:
    import matplotlib.cbook as cbook

    src = cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)
    inp = oiio.ImageInput.open(str(src))
    if inp is None:
        raise OSError(oiio.geterror())
    img = inp.read_image(oiio.UINT8)
    inp.close()
    top = 24  # keep the face and cap in the square crop
    _write(
        HERE / "grace_hopper.jpg",
        np.ascontiguousarray(img[top : top + 512, :512]),
        oiio.UINT8,
        Compression="jpeg:92",
    )


def wrinkle(size: int = 256, waves: int = 48, seed: int = 1981) -> None:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size] / size
    h = np.zeros((size, size))
    for _ in range(waves):
        kx, ky = rng.integers(-9, 10, size=2)  # integer frequencies: the map tiles
        phase = rng.uniform(0, 2 * np.pi)
        h += np.sin(2 * np.pi * (kx * x + ky * y) + phase) / (1 + np.hypot(kx, ky))
    h = 1.0 - np.abs(h) / np.abs(h).max()  # creases where the sum crosses zero
    h = (h - h.min()) / (h.max() - h.min())
    _write(HERE / "wrinkle.png", (h[..., None] * 65535 + 0.5).astype(np.uint16), oiio.UINT16)


if __name__ == "__main__":
    hopper()
    wrinkle()
