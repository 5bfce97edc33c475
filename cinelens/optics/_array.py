"""Tiny array-namespace helpers so the optics work on floats, numpy arrays and torch tensors alike."""

from __future__ import annotations

import math

import numpy as np


def _is_torch(*xs) -> bool:
    return any(type(x).__module__.startswith("torch") for x in xs)


def where(cond, a, b):
    """``a`` where ``cond`` else ``b``, in the namespace of the inputs (float in, float out)."""
    if _is_torch(cond, a, b):
        import torch

        ref = next(x for x in (cond, a, b) if isinstance(x, torch.Tensor))
        dtype = ref.dtype if ref.is_floating_point() else torch.get_default_dtype()
        a = torch.as_tensor(a, dtype=dtype, device=ref.device)
        b = torch.as_tensor(b, dtype=dtype, device=ref.device)
        return torch.where(torch.as_tensor(cond, device=ref.device), a, b)
    out = np.where(cond, a, b)
    return float(out) if out.ndim == 0 and not any(isinstance(x, np.ndarray) for x in (cond, a, b)) else out


def safe_divide(num, den):
    """``num / den`` with inf (of the numerator's sign) where ``den == 0`` and no warnings."""
    if _is_torch(num, den):
        return num / den
    if isinstance(num, np.ndarray) or isinstance(den, np.ndarray):
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.true_divide(num, den)
    if den == 0:
        return math.copysign(math.inf, num) if num != 0 else math.nan
    return num / den


def any_true(x) -> bool:
    """``bool(any(x))`` for a bool, numpy array or torch tensor."""
    if _is_torch(x):
        return bool(x.any())
    return bool(np.any(x))
