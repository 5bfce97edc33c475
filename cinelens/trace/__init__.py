"""The hidden-surface processor (P&C 1981, §3.1): a Whitted ray tracer that emits point samples.

``Tracer(frame).trace()`` returns a :class:`~cinelens.samples.SampleBuffer`; ``Tracer.run()``
returns the samples together with the pin-hole image and its AOVs.
"""

from cinelens.trace.paper import paper_frame
from cinelens.trace.tracer import Hits, Tracer, TraceResult, TraceSettings, scale_frame

__all__ = ["Hits", "TraceResult", "TraceSettings", "Tracer", "paper_frame", "scale_frame"]
