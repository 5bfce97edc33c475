"""The focus processor (P&C 1981, §3.2): point samples + a camera -> an image with depth of field.

One module per job, bottom up:

* :mod:`.options` — :class:`FocusOptions`, the compositing modes;
* :mod:`.execution` — how the stage runs on a device: cost model, chunk sizes, layouts, precision;
* :mod:`.pixel_area` — the geometry of eq. (21): disk and annulus areas inside pixel squares;
* :mod:`.psf_models` — the PSF models and their registry (Lommel, disk, Gaussian, n-blade polygon);
* :mod:`.psf_tables`, :mod:`.psf_bank`, :mod:`.psf_reuse`, :mod:`.psf_budget`, :mod:`.depth_spacing` —
  tables at the depths of a frame (:class:`PsfBank`), their spacing, reuse across nearby lenses and cost
  (their disk cache is :mod:`cinelens.cache`'s);
* :mod:`.raster` — samples onto the output raster (resolution, sub-pixel evaluation, film breathing);
* :mod:`.breathing` — the paper film's breathing as a frame on larger pixels, magnified;
* :mod:`.motion` — the motion stretch: a moving sample becomes points along its path;
* :mod:`.points` — the points the stage splats (a table, or a view of rows of one);
* :mod:`.footprints`, :mod:`.tables`, :mod:`.impulses`, :mod:`.convolution`, :mod:`.splat` — the
  accumulation of eq. (20): footprints as table impulses, the tables prepared and phased, a table's
  impulse image, one convolution per table;
* :mod:`.window`, :mod:`.pinhole`, :mod:`.fill`, :mod:`.layers`, :mod:`.layer_film`,
  :mod:`.aperture_sectors`, :mod:`.composite` — resolving it: eq. (20)'s ratio, or depth layers
  composited front to back on their windows, continued and complemented, per lens sector if asked;
* :mod:`.deep_layers` — the layered composite's layers as deep samples;
* :mod:`.image_input`, :mod:`.edge_pixels` — any renderer's flat image (beauty + depth) as samples;
* :mod:`.processor` — :class:`FocusProcessor`, which composes them.

No module here reads or writes a file: the files around the stage are :mod:`cinelens.render`'s.
"""

from typing import TYPE_CHECKING

from cinelens._lazy import lazy_exports

#: Where each public name lives. They are imported on first use (PEP 562): ``import cinelens.focus`` or
#: one light submodule (``options``) does not pay for torch, scipy and the PSF models.
_NAMES = {
    "depth_nodes": "depth_spacing",
    "samples_from_image": "image_input",
    "DEFAULT_MODE": "options",
    "MODES": "options",
    "FocusOptions": "options",
    "FocusProcessor": "processor",
    "FocusResult": "processor",
    "PsfBank": "psf_bank",
    "build_psf_bank": "psf_bank",
    "default_cache_dir": "psf_bank",
    "psf_table": "psf_bank",
    "PSF_MODELS": "psf_models",
    "PsfModel": "psf_models",
    "PsfSpec": "psf_models",
    "register_psf_model": "psf_models",
}

if TYPE_CHECKING:
    from cinelens.focus.depth_spacing import depth_nodes
    from cinelens.focus.image_input import samples_from_image
    from cinelens.focus.options import DEFAULT_MODE, MODES, FocusOptions
    from cinelens.focus.processor import FocusProcessor, FocusResult
    from cinelens.focus.psf_bank import PsfBank, build_psf_bank, default_cache_dir, psf_table
    from cinelens.focus.psf_models import PSF_MODELS, PsfModel, PsfSpec, register_psf_model


__getattr__, __dir__ = lazy_exports(__name__, _NAMES)


__all__ = [
    "DEFAULT_MODE",
    "MODES",
    "PSF_MODELS",
    "FocusOptions",
    "FocusProcessor",
    "FocusResult",
    "PsfBank",
    "PsfModel",
    "PsfSpec",
    "build_psf_bank",
    "default_cache_dir",
    "depth_nodes",
    "psf_table",
    "register_psf_model",
    "samples_from_image",
]
