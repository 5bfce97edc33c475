"""Sequence previews: a labelled contact sheet and an animated GIF from a shot's PNG frames.

Pillow (a matplotlib dependency that ships its GIF encoder in its wheel) does the encoding.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

from cinelens.errors import ImageIOError
from cinelens.image.atomic import atomic_path


def _open_all(paths: Sequence[str | os.PathLike]):
    images = []
    for p in paths:
        try:
            with Image.open(p) as im:
                images.append(im.convert("RGB"))
        except OSError as e:
            raise ImageIOError(f"{p}: cannot read preview frame: {e}") from None
    if not images:
        raise ImageIOError("no frames to lay out")
    return images


def contact_sheet(
    paths: Sequence[str | os.PathLike],
    labels: Sequence[str],
    out: str | os.PathLike,
    *,
    columns: int | None = None,
    thumb_width: int = 256,
    title: str = "",
) -> Path:
    """Lay PNG frames out on a grid with a label under each; write ``out`` atomically.

    Parameters
    ----------
    paths : sequence of path-like
        The frames, in order.
    labels : sequence of str
        One caption per frame (e.g. ``"1012  f/5.6  focus 640 mm"``).
    columns : int, optional
        Grid width; default about the square root of the count (at most 8).
    thumb_width : int
        Width of each thumbnail, px.
    title : str
        A line of text above the grid.
    """
    images = _open_all(paths)
    n = len(images)
    cols = columns or min(8, max(1, math.ceil(math.sqrt(n))))
    rows = math.ceil(n / cols)
    w0, h0 = images[0].size
    tw = min(thumb_width, w0)
    th = max(1, round(h0 * tw / w0))
    font = ImageFont.load_default()
    label_h, pad, title_h = 16, 6, (20 if title else 0)
    sheet = Image.new(
        "RGB", (cols * (tw + pad) + pad, title_h + rows * (th + label_h + pad) + pad), (24, 24, 24)
    )
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text((pad, 4), title, fill=(230, 230, 230), font=font)
    for i, (im, label) in enumerate(zip(images, labels, strict=False)):
        r, c = divmod(i, cols)
        x = pad + c * (tw + pad)
        y = title_h + pad + r * (th + label_h + pad)
        sheet.paste(im.resize((tw, th), Image.LANCZOS), (x, y))
        draw.text((x + 2, y + th + 2), str(label), fill=(220, 220, 220), font=font)
    out = Path(out)
    with atomic_path(out) as tmp:
        sheet.save(tmp, format="PNG")
    return out


#: The shortest GIF frame delay that players honour, 1/100 s: browsers play 0 and 1 as 10.
MIN_GIF_DELAY_CS = 2


def gif_delays(n: int, fps: float) -> list[int]:
    """Frame delays in 1/100 s (GIF89a's unit) that play ``n`` frames at ``fps`` on average.

    Frame k is shown at ``floor(100 k / fps + 1/2)`` centiseconds, the nearest whole
    centisecond to its true time, so each delay is the difference of two such times: 24 fps
    gives 4, 4, 5, 4, 4, 4 (repeating: 100 cs per 24 frames, exact once a second and never more
    than 0.5 cs off; no single delay can be exact, 100 / 24 = 4.17), 25 fps 4 throughout and
    30 fps 3, 4, 3. A single delay of ``round(100 / fps)`` would play 24 fps at 25. Delays
    never drop below :data:`MIN_GIF_DELAY_CS` (so above 50 fps the preview plays slower than
    the shot).
    """
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be > 0, got {fps}")
    times = [math.floor(100.0 * k / fps + 0.5) for k in range(n + 1)]
    return [max(MIN_GIF_DELAY_CS, b - a) for a, b in zip(times, times[1:], strict=False)]


def animated_preview(
    paths: Sequence[str | os.PathLike], out: str | os.PathLike, *, fps: float = 24.0, max_width: int = 512
) -> Path:
    """Write the frames as a looping animated GIF at ``fps`` (atomically); delays: :func:`gif_delays`."""
    images = _open_all(paths)
    w0, h0 = images[0].size
    if w0 > max_width:
        size = (max_width, max(1, round(h0 * max_width / w0)))
        images = [im.resize(size, Image.LANCZOS) for im in images]
    frames = [
        im.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE) for im in images
    ]
    out = Path(out)
    with atomic_path(out) as tmp:
        frames[0].save(
            tmp,
            format="GIF",
            save_all=True,
            append_images=frames[1:],
            loop=0,
            # Pillow takes ms and stores int(ms / 10) cs: whole centiseconds pass through exactly.
            duration=[10 * d for d in gif_delays(len(frames), fps)],
            disposal=1,
        )
    return out
