"""Evaluating primitives on the terrain: the evaluator interface and result types
(:mod:`.base`, no Taichi), the Taichi evaluator (:mod:`.taichi_evaluator`), its runtime
(:mod:`.runtime`: Taichi initialised once, lazily) and the soft walls' NumPy side
(:mod:`.softwalls`).  The slow float64 twin is :mod:`adp_ti.reference`."""
