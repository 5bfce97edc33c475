"""Tiny array-namespace helpers so the optics work on floats, numpy arrays and torch tensors alike.

torch is imported inside the helpers, and only once a tensor has been passed in (so it is already
loaded); numpy likewise, only for arrays: the thin-lens maths on floats and ``cinelens dof`` stay
free of torch's and numpy's start-up time.
"""

from __future__ import annotations

import math
import sys


def _is_plain(*xs) -> bool:
    """Every input exactly a Python bool, int or float (a numpy scalar goes the numpy way, as before)."""
    return all(type(x) in (bool, int, float) for x in xs)


def _is_ndarray(*xs) -> bool:
    """Any input a numpy array (numpy cannot have made one unless it is imported)."""
    np = sys.modules.get("numpy")
    return np is not None and any(isinstance(x, np.ndarray) for x in xs)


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
    if _is_plain(cond, a, b):
        return float(a if cond else b)
    import numpy as np

    out = np.where(cond, a, b)
    return float(out) if out.ndim == 0 and not any(isinstance(x, np.ndarray) for x in (cond, a, b)) else out


def safe_divide(num, den):
    """``num / den`` with inf (of the numerator's sign) where ``den == 0`` and no warnings."""
    if _is_torch(num, den):
        return num / den
    if _is_ndarray(num, den):
        import numpy as np

        with np.errstate(divide="ignore", invalid="ignore"):
            return np.true_divide(num, den)
    if den == 0:
        return math.copysign(math.inf, num) if num != 0 else math.nan
    return num / den


def any_true(x) -> bool:
    """``bool(any(x))`` for a bool, numpy array or torch tensor."""
    if _is_torch(x):
        return bool(x.any())
    if _is_plain(x):
        return bool(x)
    import numpy as np

    return bool(np.any(x))


def to_numpy(*xs):
    """``(torch_ref, arrays)``: each input as a float64 numpy array; ``torch_ref`` the last tensor among
    them (None without one), whose device and dtype :func:`from_numpy` gives the result back."""
    import numpy as np

    torch_ref = None
    out = []
    for x in xs:
        if _is_torch(x):
            torch_ref = x
            out.append(x.detach().to("cpu").double().numpy())
        else:
            out.append(np.asarray(x, dtype=np.float64))
    return torch_ref, out


def from_numpy(result, torch_ref, scalar: bool):
    """``result`` as a tensor like ``torch_ref`` (its device; its dtype if floating, else float64), else as
    a float when ``scalar``, else as it is."""
    if torch_ref is not None:
        import torch

        dtype = torch_ref.dtype if torch_ref.is_floating_point() else torch.float64
        return torch.as_tensor(result, device=torch_ref.device).to(dtype)
    if scalar:
        return float(result)
    return result
