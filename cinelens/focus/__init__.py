"""The focus processor (P&C 1981, §3.2): PSF tables (:mod:`cinelens.focus.psf`), accumulation
(:mod:`cinelens.focus.splat`), motion stretch and the processor that composes them.

Import the submodules directly; this package imports nothing heavy on its own.
"""
