"""The hidden-surface processor (P&C 1981, §3.1): a Whitted ray tracer that emits point samples.

``Tracer(frame).trace()`` returns a :class:`~cinelens.samples.SampleBuffer`; ``Tracer.run()``
returns the samples together with the pin-hole image and its AOVs.

Modules, in the order a ray meets them: ``settings`` (:class:`TraceSettings`), ``compile`` (a
frame's scene as device tables), ``sampler`` (adaptive 2x2 refinement of the pixel lattice),
``intersect`` (nearest hits, shadow transmittance; ``shapes`` and ``meshes`` beneath it),
``shade`` (Whitted shading; ``texture`` beneath it), ``motion`` (motion over the shutter),
``tracer`` (:class:`Tracer`: points to samples), ``raster`` (a frame at another resolution),
``output`` (the files ``cinelens trace`` writes) and ``paper`` (the paper's scene).
"""

from cinelens.trace.intersect import Hits
from cinelens.trace.paper import paper_frame
from cinelens.trace.raster import resize_frame, scale_frame
from cinelens.trace.settings import TraceSettings
from cinelens.trace.tracer import Tracer, TraceResult

__all__ = ["Hits", "TraceResult", "TraceSettings", "Tracer", "paper_frame", "resize_frame", "scale_frame"]
