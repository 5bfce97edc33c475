"""Point samples: :class:`SampleBuffer` and its channel table."""

from cinelens.samples.buffer import CHANNELS, SampleBuffer

__all__ = ["CHANNELS", "SampleBuffer"]
