"""The terrain an engine shares with its worker processes, written once.

An in-memory :class:`~adp_ti.Terrain` is written uncompressed as ``.npy`` layers and a
``meta.json`` that every worker memory-maps read-only (the page cache holds one copy, and
nothing of the terrain is pickled per task); a
:class:`~adp_ti.model.tiled.TiledTerrain` as its pickle (its source's path and options),
so that every worker opens the same source and reads its own tiles.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

#: The layers of an in-memory terrain that travel as ``.npy`` files (those not None).
LAYERS = ("elevation", "obstacles", "uncertainty", "valid", "variance", "count")

__all__ = ["LAYERS", "TILED_FILE", "is_tiled", "share_terrain", "load_shared_terrain"]

#: The file a tiled terrain travels in (its pickle).
TILED_FILE = "tiled.pkl"


def is_tiled(terrain) -> bool:
    """Whether ``terrain`` is a :class:`~adp_ti.model.tiled.TiledTerrain`."""
    from ..model.tiled import TiledTerrain

    return isinstance(terrain, TiledTerrain)


def share_terrain(terrain, folder) -> Path:
    """Write ``terrain`` in ``folder`` for the workers: an in-memory
    :class:`~adp_ti.Terrain` as memory-mappable ``.npy`` layers + ``meta.json``; a
    :class:`~adp_ti.model.tiled.TiledTerrain` as its pickle (``tiled.pkl``: the source's
    path and options, no cells, no cache), so that every worker opens the same DEM, VRT,
    tile store or COPC itself and reads only the tiles its queries reach.  A tiled
    terrain over an in-memory map (:class:`~adp_ti.model.tiles.ArraySource`) shares
    that map's layers as ``.npy`` files and pickles the rest."""
    import pickle

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if is_tiled(terrain):
        from ..model.tiles import ArraySource

        shell = terrain.__getstate__()
        if isinstance(terrain.source, ArraySource):
            share_terrain(terrain.source.terrain, folder)
            shell["source"] = None  # rebuilt around the memory-mapped layers
        (folder / TILED_FILE).write_bytes(pickle.dumps(shell))
        return folder
    for name in LAYERS:
        arr = getattr(terrain, name)
        if arr is not None:
            np.save(folder / f"{name}.npy", np.ascontiguousarray(arr), allow_pickle=False)
    meta = {
        "resolution_m": terrain.resolution_m,
        "origin_m": list(terrain.origin_m),
        "hazards": terrain.hazard_array().tolist(),
        "name": terrain.name,
        "metadata": terrain.metadata,
        "crs_wkt": getattr(terrain, "crs_wkt", None),
        "unit_m": float(getattr(terrain, "unit_m", 1.0)),
    }
    (folder / "meta.json").write_text(json.dumps(meta, default=str))
    return folder


def load_shared_terrain(folder):
    """The terrain written by :func:`share_terrain`: its layers memory-mapped read-only,
    or the tiled terrain unpickled (its source reopened by path, an empty cache)."""
    from ..model.terrain import Hazard, Terrain

    folder = Path(folder)
    if (folder / TILED_FILE).exists():
        import pickle

        from ..model.tiled import TiledTerrain
        from ..model.tiles import ArraySource

        shell = pickle.loads((folder / TILED_FILE).read_bytes())
        if shell.get("source") is None:
            shell["source"] = ArraySource(_load_arrays(folder, Hazard, Terrain))
        tiled = TiledTerrain.__new__(TiledTerrain)
        tiled.__setstate__(shell)
        return tiled
    return _load_arrays(folder, Hazard, Terrain)


def _load_arrays(folder, Hazard, Terrain):
    meta = json.loads((folder / "meta.json").read_text())
    layers = {name: np.load(folder / f"{name}.npy", mmap_mode="r", allow_pickle=False)
              for name in LAYERS if (folder / f"{name}.npy").exists()}
    hz = np.asarray(meta["hazards"], dtype=float).reshape(-1, 6)
    extra = {k: meta[k] for k in ("crs_wkt", "unit_m") if meta.get(k) is not None}
    return Terrain(resolution_m=meta["resolution_m"], origin_m=tuple(meta["origin_m"]),
                   hazards=tuple(Hazard(*row) for row in hz), name=meta["name"],
                   metadata=meta["metadata"], **layers, **extra)
