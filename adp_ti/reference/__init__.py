"""Slow NumPy float64 oracles, one per kernel stage."""
