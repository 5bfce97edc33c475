"""Fuzzing as part of the project: hostile shots, EXRs and option values, each run bounded.

``generators.py`` holds the Hypothesis strategies (each draws a :class:`~tests.fuzz._runner.Case`:
the files to write and the ``cinelens`` command line); ``_runner.py`` runs a case in a child
process with a memory and a time limit and judges what it did. The ``test_*.py`` modules run a
few examples of each generator in ``make test``; ``python -m tests.fuzz`` (``make fuzz``) runs
the same generators for minutes and writes docs/fuzz.md.
"""
