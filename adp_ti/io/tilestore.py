"""A tiled on-disk terrain store: a directory of ``.npy`` tiles and a JSON manifest.

Layout (format ``adp-ti-tilestore``, version 1)::

    store/
      manifest.json          # format, version, RasterInfo fields, tile size, layer dtypes
      tiles/r<ti>_c<tj>.npy  # one structured array per tile (tile x tile cells, edge
                             # tiles cropped): fields elevation f4, valid u1,
                             # obstacles b1, uncertainty f4 (10 B per cell)

Why one ``.npy`` per tile (docs/ingestion.md has the measurements): no dependency (NumPy
writes and memory-maps it), a tile is one file, so one ``os.replace`` makes its four
layers appear together (a reader never sees half a tile), a window reads only the files
it overlaps, and uncompressed tiles read at disk / page-cache speed -- the store is read
far more often than written, and terrain layers compress poorly once heights are noisy.

Crash safety: :class:`TileStoreWriter` writes ``manifest.json`` with ``"complete":
false`` when it opens, every tile to a temporary name then ``os.replace`` (atomic on
POSIX and Windows), and the manifest again with ``"complete": true`` (atomically too) on
:meth:`~TileStoreWriter.close`.  A store whose writer died reads as incomplete
(:class:`TileStoreSource` refuses it unless ``allow_incomplete=True``); tiles never
written read as UNKNOWN.
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import numpy as np

from ..errors import ConfigError, PointCloudReadError
from ..model.terrain import UNKNOWN
from ..model.tiles import RasterInfo, Window
from .common import SOURCE_KINDS

FORMAT = "adp-ti-tilestore"
VERSION = 1
MANIFEST = "manifest.json"
#: Default tile size (cells a side).
TILE = 512
#: The layers and their on-disk dtypes.
LAYERS = {"elevation": "<f4", "valid": "|u1", "obstacles": "|b1", "uncertainty": "<f4"}
TILE_DTYPE = np.dtype([(k, v) for k, v in LAYERS.items()])


def _tile_name(ti: int, tj: int) -> str:
    return f"r{ti}_c{tj}.npy"


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _info_dict(info: RasterInfo) -> dict:
    return {"shape": [int(info.shape[0]), int(info.shape[1])],
            "resolution_m": float(info.resolution_m),
            "origin_m": [float(info.origin_m[0]), float(info.origin_m[1])],
            "crs_wkt": info.crs_wkt, "unit_m": float(info.unit_m), "block": int(info.block),
            "name": info.name, "metadata": info.metadata}


def read_manifest(path) -> dict:
    """The manifest of the store at ``path``; a one-line typed error if it is not one."""
    d = Path(path)
    m = d / MANIFEST
    if not d.is_dir():
        raise PointCloudReadError(f"{d} is not a tile store directory (it does not exist or is a "
                                  "file); make one with `adp-ti ingest SOURCE --out DIR/`")
    if not m.exists():
        raise PointCloudReadError(f"{d} has no {MANIFEST}: not a tile store, or its ingest never "
                                  "started; make one with `adp-ti ingest SOURCE --out DIR/`")
    try:
        man = json.loads(m.read_text())
    except (OSError, ValueError) as exc:
        raise PointCloudReadError(f"{m} cannot be read as JSON ({exc}); re-run the ingest") from None
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        raise PointCloudReadError(f"{m} is not an {FORMAT} manifest; point at a directory that "
                                  "`adp-ti ingest --out` wrote")
    if man.get("version") != VERSION:
        raise PointCloudReadError(f"{d} is tile-store version {man.get('version')!r}; this adp_ti "
                                  f"reads version {VERSION}: re-run the ingest with this version")
    return man


class TileStoreWriter:
    """Writes a tile store; windows may come in any order and overlap tiles partly.

    Args:
        path: the store directory (created; an existing store is refused unless
            ``overwrite``, which removes its tiles and manifest first).
        info: what the map is (:class:`~adp_ti.model.tiles.RasterInfo`).
        tile: cells a tile side.

    A window that covers a tile only partly is merged into the tile on disk (read,
    overlay, atomic replace); whole tiles are written directly.  One writer per store at a
    time, though several processes may write disjoint tiles of a store opened with
    :meth:`attach` (the ingest's workers do).  Use as a context manager, or call
    :meth:`close` to mark the store complete."""

    def __init__(self, path, info: RasterInfo, *, tile: int = TILE, overwrite: bool = False,
                 _attach: bool = False):
        if not (isinstance(tile, (int, np.integer)) and 16 <= tile <= 1 << 15):
            raise ConfigError(f"tile must be an integer of 16..32768 cells, got {tile!r}")
        self.path = Path(path)
        self.info, self.tile = info, int(tile)
        H, W = info.shape
        self.nt = (-(-H // self.tile), -(-W // self.tile))
        self._lock = threading.Lock()
        self.tiles_written = 0
        if _attach:
            return
        if self.path.exists() and not self.path.is_dir():
            raise ConfigError(f"{self.path} is a file; a tile store is a directory: pick another --out")
        if (self.path / MANIFEST).exists() or (self.path / "tiles").exists():
            if not overwrite:
                raise ConfigError(f"{self.path} already holds a tile store; pass overwrite=True "
                                  "(--overwrite) or pick another directory")
            for f in (self.path / "tiles").glob("*.npy"):
                f.unlink()
            (self.path / MANIFEST).unlink(missing_ok=True)
        elif self.path.exists() and any(self.path.iterdir()):
            raise ConfigError(f"{self.path} is a directory that is not empty and not a tile store; "
                              "pick an empty or new directory")
        (self.path / "tiles").mkdir(parents=True, exist_ok=True)
        self._write_manifest(complete=False)

    @classmethod
    def attach(cls, path) -> "TileStoreWriter":
        """A writer for tiles of an existing (incomplete) store, e.g. in a worker process;
        it does not write the manifest."""
        man = read_manifest(path)
        return cls(path, _info_from_manifest(man), tile=man["tile"], _attach=True)

    def _write_manifest(self, complete: bool) -> None:
        man = {"format": FORMAT, "version": VERSION, **_info_dict(self.info), "tile": self.tile,
               "tiles": list(self.nt), "layers": dict(LAYERS), "complete": bool(complete)}
        _atomic_write_bytes(self.path / MANIFEST, json.dumps(man, indent=1, default=str).encode())

    def tile_bounds(self, ti: int, tj: int) -> tuple[int, int, int, int]:
        H, W = self.info.shape
        T = self.tile
        return ti * T, min(H, (ti + 1) * T), tj * T, min(W, (tj + 1) * T)

    def _tile_path(self, ti: int, tj: int) -> Path:
        return self.path / "tiles" / _tile_name(ti, tj)

    def write(self, i0: int, j0: int, window: Window) -> None:
        """Store ``window`` with its first cell at row ``i0``, column ``j0`` (Terrain frame)."""
        H, W = self.info.shape
        h, w = window.elevation.shape
        for a in (window.obstacles, window.uncertainty) + (() if window.valid is None else (window.valid,)):
            if a.shape != (h, w):
                raise ConfigError(f"the window's layers differ in shape ({a.shape} vs {(h, w)})")
        i0, j0 = int(i0), int(j0)
        if not (0 <= i0 and 0 <= j0 and i0 + h <= H and j0 + w <= W and h > 0 and w > 0):
            raise ConfigError(f"a {h} x {w} window at row {i0}, column {j0} is not inside the "
                              f"store's {H} x {W} cells")
        valid = window.valid
        if valid is None:
            from ..model.terrain import MEASURED

            valid = np.full((h, w), MEASURED, dtype=np.uint8)
        T = self.tile
        for ti in range(i0 // T, (i0 + h - 1) // T + 1):
            for tj in range(j0 // T, (j0 + w - 1) // T + 1):
                r0, r1, c0, c1 = self.tile_bounds(ti, tj)
                a0, a1, b0, b1 = max(r0, i0), min(r1, i0 + h), max(c0, j0), min(c1, j0 + w)
                whole = (a0, a1, b0, b1) == (r0, r1, c0, c1)
                p = self._tile_path(ti, tj)
                if whole:
                    rec = np.empty((r1 - r0, c1 - c0), dtype=TILE_DTYPE)
                elif p.exists():
                    rec = np.load(p)
                else:
                    rec = _unknown_record(r1 - r0, c1 - c0)
                src = (slice(a0 - i0, a1 - i0), slice(b0 - j0, b1 - j0))
                dst = (slice(a0 - r0, a1 - r0), slice(b0 - c0, b1 - c0))
                rec["elevation"][dst] = window.elevation[src]
                rec["valid"][dst] = valid[src]
                rec["obstacles"][dst] = window.obstacles[src]
                rec["uncertainty"][dst] = window.uncertainty[src]
                self._save(p, rec)

    def _save(self, p: Path, rec: np.ndarray) -> None:
        tmp = p.with_name(f".{p.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        try:
            with open(tmp, "wb") as fh:
                np.save(fh, rec, allow_pickle=False)
            os.replace(tmp, p)  # atomic: readers see the old tile or the new one
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        with self._lock:
            self.tiles_written += 1

    def close(self, metadata: dict | None = None) -> None:
        """Mark the store complete (``metadata`` merged into the manifest's)."""
        if metadata:
            self.info = RasterInfo(**{**self.info.__dict__,
                                      "metadata": {**self.info.metadata, **metadata}})
        self._write_manifest(complete=True)

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        if et is None:
            self.close()
        return False


def _unknown_record(h: int, w: int) -> np.ndarray:
    rec = np.empty((h, w), dtype=TILE_DTYPE)
    rec["elevation"] = np.nan
    rec["valid"] = UNKNOWN
    rec["obstacles"] = False
    rec["uncertainty"] = 1.0
    return rec


def _info_from_manifest(man: dict) -> RasterInfo:
    try:
        return RasterInfo(shape=(int(man["shape"][0]), int(man["shape"][1])),
                          resolution_m=float(man["resolution_m"]),
                          origin_m=(float(man["origin_m"][0]), float(man["origin_m"][1])),
                          crs_wkt=man.get("crs_wkt"), unit_m=float(man.get("unit_m", 1.0)),
                          block=int(man.get("tile", 0)), name=str(man.get("name", "")),
                          metadata=dict(man.get("metadata") or {}))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise PointCloudReadError(f"the tile-store manifest lacks or garbles {exc}; re-run the "
                                  "ingest") from None


@SOURCE_KINDS.register("store")
class TileStoreSource:
    """A tile store as a :class:`~adp_ti.model.tiles.TileSource`: a read loads (memory-maps)
    only the tiles the window overlaps; tiles never written read as UNKNOWN.

    ``allow_incomplete``: open a store whose writer did not finish (its missing tiles are
    UNKNOWN); by default that is a :class:`~adp_ti.errors.PointCloudReadError`."""

    def __init__(self, path, *, allow_incomplete: bool = False):
        self.path = Path(path).resolve()
        man = read_manifest(self.path)
        if not man.get("complete", False) and not allow_incomplete:
            raise PointCloudReadError(f"the tile store {self.path.name} is incomplete (its ingest "
                                      "stopped before the end); re-run the ingest, or open it with "
                                      "allow_incomplete=True (missing tiles read as UNKNOWN)")
        layers = man.get("layers", {})
        if {k: np.dtype(v) for k, v in layers.items()} != {k: np.dtype(v) for k, v in LAYERS.items()}:
            raise PointCloudReadError(f"the tile store {self.path.name} has layers {layers}; this "
                                      f"adp_ti reads {LAYERS}: re-run the ingest")
        self.manifest = man
        self.tile = int(man["tile"])
        if self.tile < 1:
            raise PointCloudReadError(f"the tile store {self.path.name} has tile size {self.tile}")
        self.allow_incomplete = bool(allow_incomplete)
        self.info = _info_from_manifest(man)
        self.complete = bool(man.get("complete", False))

    def _tile(self, ti: int, tj: int):
        p = self.path / "tiles" / _tile_name(ti, tj)
        try:
            rec = np.load(p, mmap_mode="r", allow_pickle=False)
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            raise PointCloudReadError(f"tile {p.name} of the store {self.path.name} cannot be read "
                                      f"({exc}); re-run the ingest") from None
        if rec.dtype != TILE_DTYPE:
            raise PointCloudReadError(f"tile {p.name} of the store {self.path.name} has dtype "
                                      f"{rec.dtype}; re-run the ingest")
        return rec

    def read(self, i0: int, i1: int, j0: int, j1: int) -> Window:
        from .dem_source import check_window, unknown_window

        i0, i1, j0, j1 = check_window(self.info, i0, i1, j0, j1)
        H, W = self.info.shape
        T = self.tile
        out = unknown_window(i1 - i0, j1 - j0)
        for ti in range(i0 // T, (i1 - 1) // T + 1):
            for tj in range(j0 // T, (j1 - 1) // T + 1):
                rec = self._tile(ti, tj)
                if rec is None:
                    continue
                r0, c0 = ti * T, tj * T
                eh, ew = min(H, r0 + T) - r0, min(W, c0 + T) - c0
                if rec.shape != (eh, ew):
                    raise PointCloudReadError(f"tile r{ti}_c{tj} of the store {self.path.name} is "
                                              f"{rec.shape}, not {(eh, ew)}; re-run the ingest")
                a0, a1, b0, b1 = max(r0, i0), min(r0 + T, i1), max(c0, j0), min(c0 + T, j1)
                part = np.asarray(rec[a0 - r0:a1 - r0, b0 - c0:b1 - c0])
                dst = (slice(a0 - i0, a1 - i0), slice(b0 - j0, b1 - j0))
                out.elevation[dst] = part["elevation"]
                out.valid[dst] = part["valid"]
                out.obstacles[dst] = part["obstacles"]
                out.uncertainty[dst] = part["uncertainty"]
        return out

    def tiles_present(self) -> int:
        """How many tile files the store holds."""
        return sum(1 for _ in (self.path / "tiles").glob("r*_c*.npy"))

    def spec(self) -> str:
        from .dem_source import make_spec

        return make_spec("store", self.path, None,
                         allow_incomplete=True if self.allow_incomplete else None)

    def __repr__(self) -> str:
        H, W = self.info.shape
        return (f"TileStoreSource({self.path.name!r}, {H} x {W} cells at "
                f"{self.info.resolution_m:g} m, {self.tile}-cell tiles)")


def store_from_source(source, path, *, tile: int = TILE, overwrite: bool = False,
                      band_rows: int | None = None, workers: int = 1, progress: bool | None = None,
                      metadata: dict | None = None) -> "TileStoreSource":
    """Copy any :class:`~adp_ti.model.tiles.TileSource` into a tile store, a band of whole
    tile rows at a time (``band_rows`` cells, default the source's compute block or 4
    tiles; memory: one band of the source's windows).  ``workers > 1`` reads bands in
    that many processes (the source must have a :meth:`spec`).  Returns the store."""
    from tqdm.auto import tqdm

    info = source.info
    H, W = info.shape
    if band_rows is None:
        band_rows = max(tile, getattr(source, "compute_block", 4 * tile))
    band_rows = max(tile, (int(band_rows) // tile) * tile)
    wr = TileStoreWriter(path, info, tile=tile, overwrite=overwrite)
    col_block = max(tile, (int(getattr(source, "compute_block", band_rows)) // tile) * tile)
    jobs = [(r, min(H, r + band_rows), c, min(W, c + col_block))
            for r in range(0, H, band_rows) for c in range(0, W, col_block)]
    bar = tqdm(total=H * W, unit="cell", unit_scale=True, desc=f"store {Path(path).name}",
               leave=False, disable=(None if progress is None else not progress))
    try:
        if workers > 1 and len(jobs) > 1:
            import concurrent.futures as cf
            import multiprocessing as mp

            spec = source.spec()
            ctx = mp.get_context("spawn")
            with cf.ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx) as ex:
                futs = [ex.submit(_store_job, spec, str(wr.path), job) for job in jobs]
                for f in cf.as_completed(futs):
                    bar.update(f.result())
        else:
            for (a, b, c, d) in jobs:
                wr.write(a, c, source.read(a, b, c, d))
                bar.update((b - a) * (d - c))
    finally:
        bar.close()
    wr.close(metadata)
    return TileStoreSource(path)


def _store_job(spec: str, store: str, job) -> int:
    """A worker's share of :func:`store_from_source`: read one window, write its tiles."""
    from .dem_source import open_source

    a, b, c, d = job
    src = open_source(spec)
    TileStoreWriter.attach(store).write(a, c, src.read(a, b, c, d))
    return (b - a) * (d - c)
