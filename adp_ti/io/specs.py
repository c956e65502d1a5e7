"""Terrain specs: the strings the command line and :func:`adp_ti.batch.plan_many` accept
for a terrain (``--terrain scene:paper-high``, ``--terrain map.npz``, a point cloud or a
DEM), turned into a :class:`~adp_ti.model.terrain.Terrain`."""

from __future__ import annotations

from pathlib import Path as FsPath

from ..errors import ConfigError


def load_terrain_spec(spec: str, resolution_m: float = 0.5):
    """The terrain a spec names: ``scene:paper-low`` | ``scene:paper-high`` (optionally
    with a seed: ``scene:paper-high-3``) | a ``.npz`` written by
    :meth:`~adp_ti.model.terrain.Terrain.save` | a point cloud or DEM (gridded at
    ``resolution_m``); a :class:`~adp_ti.errors.ConfigError` naming the choices for an
    unknown scene."""
    from .. import scenes
    from .gridding import check_resolution

    check_resolution(resolution_m)  # whatever the terrain: --resolution nan is no resolution

    if spec.startswith("scene:"):
        name = spec[6:]
        table = {"paper-low": ("low", 0), "paper-high": ("high", 0)}
        if name.startswith("paper-") and name.count("-") == 2:  # scene:paper-high-3 (seed)
            d, seed = name[6:].rsplit("-", 1)
            if d in ("low", "high") and seed.isdigit():
                return scenes.paper_scene(d, int(seed))
        if name not in table:
            raise ConfigError(f"unknown scene {spec!r}; choose scene:paper-low or scene:paper-high "
                              "(optionally with a seed: scene:paper-high-3)")
        return scenes.paper_scene(*table[name])
    path = FsPath(spec)
    if path.suffix.lower() == ".npz":
        from ..model.terrain import Terrain

        return Terrain.load(path)
    from .pipeline import load_terrain_any

    return load_terrain_any(path, resolution_m=resolution_m)
