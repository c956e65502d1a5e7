"""Terrain specs: the strings the command line and :func:`adp_ti.batch.plan_many` accept
for a terrain (``--terrain scene:paper-high``, ``--terrain map.npz``, a point cloud, a
DEM, a VRT mosaic, a tile store or a COPC file), turned into a
:class:`~adp_ti.model.terrain.Terrain` or, for what is read by window, a
:class:`~adp_ti.model.tiled.TiledTerrain`."""

from __future__ import annotations

from pathlib import Path as FsPath

from ..errors import ConfigError

#: DEM rasters of more cells than this are read by window (a TiledTerrain); smaller ones
#: are read whole (the two plan alike: tests/test_tiled.py, tests/test_tiles_sources.py).
TILED_ABOVE_CELLS = 16_000_000


def is_windowed(spec) -> bool:
    """True when ``spec`` names something only ever read by window: a tile-store
    directory or a ``.copc.laz`` file."""
    p = FsPath(str(spec))
    return p.name.lower().endswith(".copc.laz") or (p.is_dir() and (p / "manifest.json").is_file())


def open_tiled(spec, resolution_m: float | None = None, **kw):
    """A :class:`~adp_ti.model.tiled.TiledTerrain` over the source ``spec`` names (a DEM,
    VRT or COG, a tile store, a ``.copc.laz``; :func:`adp_ti.io.dem_source.open_source`);
    ``kw``: TiledTerrain's options (``cache_mb``, ``tile_cells``)."""
    from ..model.tiled import TiledTerrain
    from .dem_source import open_source

    extra = {"resolution_m": resolution_m} if FsPath(str(spec)).name.lower().endswith(".copc.laz") else {}
    return TiledTerrain(open_source(spec, **extra), **kw)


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
    if is_windowed(path):
        return open_tiled(path, resolution_m)
    from .common import DEM_EXTS

    if path.suffix.lower() in DEM_EXTS and path.is_file():
        from .dem_source import DemSource

        try:
            src = DemSource(path)
        except ConfigError:  # not windowable (non-square pixels): read whole, resampled
            src = None
        if src is not None and src.info.shape[0] * src.info.shape[1] > TILED_ABOVE_CELLS:
            from ..model.tiled import TiledTerrain

            return TiledTerrain(src)
    if path.suffix.lower() == ".npz":
        from ..model.terrain import Terrain

        return Terrain.load(path)
    from .pipeline import load_terrain_any

    return load_terrain_any(path, resolution_m=resolution_m)
