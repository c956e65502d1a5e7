"""Compatibility module: ingestion now lives in the :mod:`adp_ti.io` package (one module
per job).  Everything public is re-exported here, so ``from adp_ti import terrain_io``
and ``from adp_ti.terrain_io import load_terrain_any`` keep working."""

from .io import *  # noqa: F401,F403
from .io import __all__  # noqa: F401
