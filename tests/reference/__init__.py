"""Slow, plainly correct twins of the fast paths, used only by tests and benchmarks."""
