"""The focus processor (P&C 1981, §3.2): PSF tables (:mod:`cinelens.focus.psf_models`,
:mod:`cinelens.focus.psf_bank`), accumulation (:mod:`cinelens.focus.splat`), motion stretch and the
processor that composes them.
"""

from cinelens.focus.psf_bank import PsfBank, build_psf_bank, default_cache_dir, depth_nodes, psf_table
from cinelens.focus.psf_models import PSF_MODELS, PsfModel, PsfSpec, register_psf_model

__all__ = [
    "PSF_MODELS",
    "PsfBank",
    "PsfModel",
    "PsfSpec",
    "build_psf_bank",
    "default_cache_dir",
    "depth_nodes",
    "psf_table",
    "register_psf_model",
]
