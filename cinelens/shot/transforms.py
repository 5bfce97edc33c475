"""USD transforms as column-vector matrices in world millimetres (the stage's units folded in).

``world_from_object`` is USD's row-vector ``Gf.Matrix4d`` transposed, with ``metersPerUnit``
folded in, so it maps authored object units to world millimetres.
"""

from __future__ import annotations

import numpy as np

from cinelens.shot._usd import usd_error_text


def mm_matrix(gf_matrix, mm_per_unit: float) -> np.ndarray:
    """USD row-vector local-to-world matrix -> column-vector, world millimetres, (4, 4) float64."""
    m = np.array(gf_matrix, dtype=np.float64).T
    k = np.diag([mm_per_unit, mm_per_unit, mm_per_unit, 1.0])
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite results: world_mm rejects them
        return k @ m


def world_mm(cache, prim, mm_per_unit: float) -> np.ndarray:
    """``mm_matrix`` of a prim's local-to-world transform from an ``XformCache``.

    Raises ValueError (with USD's message) for transforms USD cannot evaluate, e.g. an xformOp
    whose value type does not fit its op, and for NaN / infinite results.
    """
    try:
        m = mm_matrix(cache.GetLocalToWorldTransform(prim), mm_per_unit)
    except RuntimeError as e:  # Tf.ErrorException
        raise ValueError(f"invalid transform: {usd_error_text(e)[0]}") from None
    if not np.all(np.isfinite(m)):
        raise ValueError("transform holds NaN or infinite values")
    return m


def rigid(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a column-vector transform into a rigid one (nearest rotation, same origin) and its scales.

    Returns
    -------
    rigid : numpy.ndarray, (4, 4)
    scales : numpy.ndarray, (3,)
        Lengths of the three axis images (the scale along each local axis).
    """
    a = np.asarray(m[:3, :3], dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError("transform holds NaN or infinite values")
    try:
        u, _, vt = np.linalg.svd(a)
    except np.linalg.LinAlgError:
        raise ValueError("transform cannot be decomposed (degenerate)") from None
    r = u @ vt
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = m[:3, 3]
    return out, np.linalg.norm(a, axis=0)
