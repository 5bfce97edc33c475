"""PSF banks kept in process across ``cinelens focus``'s frames (:func:`cached_bank_builder`).

Frames whose lens, raster and depth range are the same build their tables once; a frame whose lens
differs reads the kept banks' tables at its own depths. The disk cache (:mod:`cinelens.focus.psf_bank`)
serves the next process.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from typing import Any

from cinelens.focus.processor import build_bank

#: PSF banks kept in one process.
BANK_CACHE_SIZE = 4

_BANKS: OrderedDict[str, Any] = OrderedDict()
#: Banks built and reused in this process, and tables a built bank took from kept ones.
BANK_STATS = {"built": 0, "reused": 0, "tables_reused": 0}


def cached_bank_builder(lens, filmback, dmin, dmax, opts, device):
    """:class:`FocusProcessor`'s bank builder, with the last :data:`BANK_CACHE_SIZE` banks kept in process.

    Keyed by every parameter the bank is built from (the lens, the sub-pixel filmback, the depth
    range in mm, the PSF model, film, offsets, PSF floor, model options, device): a frame with the same
    key gets the very tables the first one built, so its pixels are the same as if it were rendered alone. A
    frame whose lens differs (a focus pull's next frame) reads the kept banks' tables at its own depths
    and builds only the CoC radii they lack (:func:`cinelens.focus.psf_bank.reindexed_bank`): its pixels
    agree with a fresh bank's within the bank's own interpolation error (docs/focus.md, "Bank reuse").
    """
    key = json.dumps(
        [repr(lens), repr(filmback), float(dmin), float(dmax), opts.psf, opts.film, int(opts.offsets)]
        + [float(opts.psf_floor)]
        + [sorted(dict(opts.psf_options).items()), str(device)],
        default=str,
    )
    bank = _BANKS.get(key)
    if bank is not None:
        _BANKS.move_to_end(key)
        BANK_STATS["reused"] += 1
        return bank
    sources = [b for k, b in _BANKS.items() if json.loads(k)[-1] == str(device)]  # same device
    bank = build_bank(lens, filmback, dmin, dmax, opts, device, sources=sources)
    BANK_STATS["built"] += 1
    BANK_STATS["tables_reused"] += int(bank.params.get("reused_tables", 0))
    _BANKS[key] = bank
    while len(_BANKS) > BANK_CACHE_SIZE:
        _BANKS.popitem(last=False)
    return bank


def kept_banks() -> list:
    """The banks kept in this process, oldest first."""
    return list(_BANKS.values())


def clear_banks() -> None:
    """Forget the kept banks (a benchmark's cold start); :data:`BANK_STATS` stays."""
    _BANKS.clear()
