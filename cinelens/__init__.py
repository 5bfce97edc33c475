"""cinelens: a lens-and-aperture camera model for synthetic images.

After M. Potmesil and I. Chakravarty, "A Lens and Aperture Camera Model for Synthetic
Image Generation", Computer Graphics 15(3) (SIGGRAPH 1981), 297-305.
"""

__version__ = "0.1.0"
