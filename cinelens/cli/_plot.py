"""Drawing for ``--plot``: the focus chart of ``cinelens shot info`` (matplotlib's Agg backend).

The data comes from :func:`cinelens.shot.focus_chart.focus_chart` as its plain JSON
(:meth:`FocusChart.as_json`), so this module needs neither ``pxr`` nor the shot.
"""

from __future__ import annotations

import math
from pathlib import Path


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` atomically, in the format its suffix names (PLOT_FORMATS)."""
    import matplotlib.pyplot as plt

    from cinelens.image import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lower().lstrip(".") or "png")
    plt.close(fig)
    return path


def plot_focus_chart(chart: dict, path: Path, *, title: str) -> Path:
    """Draw a focus puller's chart over the frames and write it to ``path``.

    Top: the focus distance, the depth of field between its near and far limits (shaded; a far
    limit at infinity runs off the top), and the depth of each subject, in metres. Bottom: the
    f-stop (and the focal length where it changes). ``chart`` is ``FocusChart.as_json()``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = chart["frames"]
    t = np.array([r["frame"] for r in rows], dtype=float)

    def metres(values) -> np.ndarray:  # mm (None: infinite or unknown) -> m (nan)
        return np.array([math.nan if v is None else v / 1000.0 for v in values], dtype=float)

    focus = metres(r["focus_mm"] for r in rows)
    near = metres(r["near_mm"] for r in rows)
    far_finite = metres(r["far_mm"] for r in rows)  # nan: at infinity
    subjects = {p: metres(r["subjects_mm"].get(p) for r in rows) for p in chart["subjects"]}
    finite = [focus, near, *subjects.values()]
    peak = max([np.nanmax(a) for a in finite if np.isfinite(a).any()] + [1e-3])
    far_peak = np.nanmax(far_finite) if np.isfinite(far_finite).any() else 0.0
    top = 1.12 * max(peak, min(far_peak, 3.0 * peak))
    far = np.where(np.isfinite(far_finite), far_finite, 10.0 * top)

    fig, (ax, bx) = plt.subplots(
        2, 1, figsize=(9, 6), dpi=110, sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.fill_between(t, near, far, step=None, color="tab:blue", alpha=0.18, lw=0, label="depth of field")
    ax.plot(t, near, color="tab:blue", lw=0.9, ls="--", label="near limit")
    at_infinity = not np.isfinite(far_finite).all()
    far_label = "far limit (∞: off the top)" if at_infinity else "far limit"
    ax.plot(t, far, color="tab:blue", lw=0.9, ls=":", label=far_label)
    ax.plot(t, focus, color="k", lw=1.8, label="focus distance")
    for k, (p, depth) in enumerate(subjects.items()):
        label = p if np.isfinite(depth).any() else f"{p} (no one depth: around the camera or hidden)"
        ax.plot(t, depth, lw=1.2, marker="." if len(t) <= 60 else None, color=f"C{(k + 1) % 10}", label=label)
    ax.set_ylim(0, top)
    ax.set_ylabel("distance from the camera [m]")
    crit = chart["criterion"]
    crit_text = "the eye resolves U/1000" if crit == "paper" else f"CoC {chart['coc_mm']:g} mm on the film"
    ax.set_title(f"{title}: focus and depth of field ({crit_text})", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    n = np.array([r["f_stop"] or 0.0 for r in rows], dtype=float)
    bx.step(t, n, where="mid", color="tab:red", lw=1.2, label="f-stop (0: pinhole)")
    bx.set_ylabel("f-stop")
    bx.set_ylim(0, max(1.0, float(np.nanmax(n)) * 1.2) if len(n) else 1.0)
    focal = np.array([r["focal_length_mm"] for r in rows], dtype=float)
    if len(focal) and np.nanmax(focal) != np.nanmin(focal):
        cx = bx.twinx()
        cx.plot(t, focal, color="tab:green", lw=1.0, label="focal length")
        cx.set_ylabel("focal length [mm]")
    bx.set_xlabel("frame")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)
