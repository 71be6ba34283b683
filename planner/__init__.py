"""Harmonic-function path planning with learned user preferences (pure numpy/scipy)."""
