"""DEM rasters (GeoTIFF, COG, VRT mosaics) read by window: :class:`DemSource`.

A :class:`DemSource` opens the raster with rasterio and reads no pixels until a window is
asked for.  Its cells are those of :func:`adp_ti.io.dem.terrain_from_dem` on the same
file -- the same north-up flip, mirrored axes for negative pixel sizes, transposed
transforms, unit factor and nodata -> UNKNOWN -- and its layers are those of
:func:`adp_ti.io.layers.build_layers`, computed per *compute block* (a fixed grid of
``compute_block`` x ``compute_block`` cells) on the block plus the halo the filters reach
(:func:`adp_ti.io.layers.layers_halo`), then cropped.  Every cell is therefore computed in
one way whatever window is read (the TileSource contract, bit for bit), and, because the
filters are local within that halo, equals the whole-map result; the one difference is
named in docs/ingestion.md: hole-filled heights within one float32 step (the whole-map
fill sums in another order).

:func:`open_source` opens any source from a path or a spec string: a DEM / VRT / COG, a
tile-store directory (:mod:`adp_ti.io.tilestore`), a COPC file (:mod:`adp_ti.io.copc`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DegenerateInput, DependencyError, PointCloudReadError
from ..model.terrain import UNKNOWN
from ..model.tiles import RasterInfo, Window
from .common import DEM_EXTS, SOURCE_KINDS, check_source
from .layers import build_layers, far_holes_near, halo_parts, pmf_windows
from .options import IngestOptions

#: Spec strings of sources that are not a bare path start with this.
SPEC_PREFIX = "adp-ti-source:"
#: Default compute block (cells): the layers are made for blocks of this size plus halo.
COMPUTE_BLOCK = 1024
#: Compute blocks a DemSource keeps (most recently used first).
CACHE_BLOCKS = 8

#: The IngestOptions fields a DEM's layers depend on (the others are refused or unused).
LAYER_FIELDS = ("fill_holes", "max_fill_m", "obstacle_m", "ground_slope", "dh_max_m",
                "max_object_m")


#: GDAL's block cache (MiB) when the user has not set ``GDAL_CACHEMAX``: windowed reads
#: of a big raster decode each block about once, and GDAL's default (a share of the
#: machine's memory) keeps most of a long query's far-field read resident.
GDAL_CACHE_MB = 64


def _rasterio():
    import os

    # before GDAL sizes its block cache (it reads the option once, on first use)
    os.environ.setdefault("GDAL_CACHEMAX", str(GDAL_CACHE_MB))
    try:
        import rasterio
    except ImportError as exc:
        raise DependencyError(f"rasterio is needed to read DEMs ({exc}); `pip install rasterio`") from None
    return rasterio


def unknown_window(h: int, w: int) -> Window:
    """A window that knows nothing: NaN heights, UNKNOWN, no obstacles, uncertainty 1."""
    return Window(elevation=np.full((h, w), np.nan, dtype=np.float32),
                  valid=np.full((h, w), UNKNOWN, dtype=np.uint8),
                  obstacles=np.zeros((h, w), dtype=bool),
                  uncertainty=np.ones((h, w), dtype=np.float32))


def check_window(info: RasterInfo, i0, i1, j0, j1) -> tuple[int, int, int, int]:
    """The window as ints, or :class:`~adp_ti.errors.ConfigError` when it is empty or not
    inside the map."""
    H, W = info.shape
    try:
        i0, i1, j0, j1 = (int(v) for v in (i0, i1, j0, j1))
    except (TypeError, ValueError):
        raise ConfigError(f"a window is four integers i0, i1, j0, j1, got {(i0, i1, j0, j1)!r}") from None
    if not (0 <= i0 < i1 <= H and 0 <= j0 < j1 <= W):
        raise ConfigError(f"window rows [{i0}, {i1}) x columns [{j0}, {j1}) is not inside the map "
                          f"{info.name or ''} of {H} x {W} cells; ask for a non-empty window within "
                          f"rows [0, {H}) and columns [0, {W})")
    return i0, i1, j0, j1


def layer_options(opts: IngestOptions) -> dict:
    """The build_layers keywords of ``opts`` (DEM: no counts, no within-cell test)."""
    return dict(fill_holes=opts.fill_holes, max_fill_m=opts.max_fill_m, vehicle=opts.vehicle,
                obstacle_m=opts.obstacle_m, ground_slope=opts.ground_slope,
                dh_max_m=opts.dh_max_m, max_object_m=opts.max_object_m, sigma_ref_m=1.0,
                density_ref=0.0)


def _check_vrt_tiles(ds, p: Path) -> None:
    """A VRT's tiles must exist and share the mosaic's CRS and pixel size: a one-line
    :class:`~adp_ti.errors.PointCloudReadError` naming the first that does not."""
    rasterio = _rasterio()
    files = [f for f in ds.files if Path(f).resolve() != p.resolve()]
    a, e = abs(ds.transform.a) or abs(ds.transform.b), abs(ds.transform.e) or abs(ds.transform.d)
    for f in files:
        if not Path(f).exists():
            raise PointCloudReadError(f"{p.name}: its tile {Path(f).name} is missing ({f}); restore "
                                      "the file or rebuild the VRT without it (`gdalbuildvrt`)")
        try:
            with rasterio.open(f) as t:
                if (t.crs is None) != (ds.crs is None) or (t.crs is not None and t.crs != ds.crs):
                    raise PointCloudReadError(
                        f"{p.name}: tile {Path(f).name} is in {t.crs} but the mosaic in {ds.crs}; "
                        "reproject the tiles to one CRS (`gdalwarp -t_srs`) and rebuild the VRT")
                ta = abs(t.transform.a) or abs(t.transform.b)
                te = abs(t.transform.e) or abs(t.transform.d)
                if abs(ta - a) > 1e-9 * a or abs(te - e) > 1e-9 * e:
                    raise PointCloudReadError(
                        f"{p.name}: tile {Path(f).name} has {ta:g} x {te:g} pixels but the mosaic "
                        f"{a:g} x {e:g}; resample the tiles to one resolution (`gdalwarp -tr`) "
                        "and rebuild the VRT")
        except PointCloudReadError:
            raise
        except Exception as exc:
            raise PointCloudReadError(f"{p.name}: cannot open its tile {Path(f).name} "
                                      f"({type(exc).__name__}: {exc}); fix or replace the tile") from None


def _compact_window(win: Window) -> Window:
    """The same window with each layer whose cells are all alike held as one value
    broadcast to its shape (read-only; reads copy out of it): a cached compute block of
    a DEM without holes keeps its heights and obstacle mask only."""
    def one(a):
        a = np.asarray(a)
        if a.size and a.ndim == 2:
            flat = a.reshape(-1)
            v = flat[0]
            if (np.array_equal(flat, np.full_like(flat, v), equal_nan=True)
                    if a.dtype.kind == "f" else not np.any(flat != v)):
                return np.broadcast_to(a[:1, :1].copy(), a.shape)
        return a
    return Window(elevation=one(win.elevation), valid=one(win.valid), obstacles=one(win.obstacles),
                  uncertainty=one(win.uncertainty))


class BlockedSource:
    """Shared reading machinery: a subclass sets ``info``, ``compute_block`` and
    ``_cache_n`` and implements :meth:`compute` (the layers of a compute block plus halo,
    cropped); :meth:`read` assembles windows from cached compute blocks, so a cell is
    always computed the same way whatever window asks for it."""

    def _init_cache(self, cache_blocks: int) -> None:
        if not (isinstance(cache_blocks, (int, np.integer)) and cache_blocks >= 1):
            raise ConfigError(f"cache_blocks must be an integer >= 1, got {cache_blocks!r}")
        self._lock = threading.Lock()
        self._io_lock = threading.Lock()  # a file handle serves one read at a time
        self._cache: OrderedDict = OrderedDict()
        self._cache_n = int(cache_blocks)

    def compute(self, i0: int, i1: int, j0: int, j1: int) -> Window:  # pragma: no cover
        raise NotImplementedError

    def _set_halos(self, res: float, opts: IngestOptions, f: int, points: bool) -> None:
        """``halo`` (always enough), ``halo_small`` (enough when no far hole is near the
        block, :func:`~adp_ti.io.layers.far_holes_near`), both multiples of the pooling
        factor ``f`` so pooled blocks keep the map's alignment."""
        dep, small, full = halo_parts(res, fill_holes=opts.fill_holes, max_fill_m=opts.max_fill_m,
                                      max_object_m=opts.max_object_m, points=points)
        mf = opts.max_fill_m if opts.max_fill_m is not None else max(2.0, 3.0 * res)
        self.max_half = int(math.floor(mf / res + 1e-9)) if opts.fill_holes else 0
        self.halo = -(-full // f) * f
        self.halo_small = min(self.halo, -(-small // f) * f)
        self.halo_dep = dep
        self.blocks_small = self.blocks_full = 0

    def layer_box(self, measured: np.ndarray, region, block):
        """The part of a region (``region`` = (a0, a1, b0, b1) map cells, the block plus
        :attr:`halo`, clipped; ``measured`` its mask) to build the block's layers on: the
        block plus :attr:`halo_small` when no cell within ``halo_dep`` of the block is a
        far hole (then no nearest-cell value reaches the block, and the smaller region
        gives the same cells), else the whole region.  Region-relative slices."""
        a0, a1, b0, b1 = region
        i0, i1, j0, j1 = block
        if self.halo_small >= self.halo:
            self.blocks_full += 1
            return slice(None), slice(None)
        d = self.halo_dep
        box = (slice(max(a0, i0 - d) - a0, min(a1, i1 + d) - a0),
               slice(max(b0, j0 - d) - b0, min(b1, j1 + d) - b0))
        if far_holes_near(measured, box, self.max_half):
            self.blocks_full += 1
            return slice(None), slice(None)
        self.blocks_small += 1
        h = self.halo_small
        return (slice(max(a0, i0 - h) - a0, min(a1, i1 + h) - a0),
                slice(max(b0, j0 - h) - b0, min(b1, j1 + h) - b0))

    def _block(self, bi: int, bj: int) -> Window:
        key = (bi, bj)
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                return hit
        win = _compact_window(self.compute(bi * self.compute_block, (bi + 1) * self.compute_block,
                                           bj * self.compute_block, (bj + 1) * self.compute_block))
        with self._lock:
            self._cache[key] = win
            while len(self._cache) > self._cache_n:
                self._cache.popitem(last=False)
        return win

    def read(self, i0: int, i1: int, j0: int, j1: int) -> Window:
        """The base layers of rows [i0, i1) x columns [j0, j1) (Terrain frame)."""
        i0, i1, j0, j1 = check_window(self.info, i0, i1, j0, j1)
        B = self.compute_block
        bi0, bi1, bj0, bj1 = i0 // B, (i1 - 1) // B, j0 // B, (j1 - 1) // B
        if bi0 == bi1 and bj0 == bj1:
            blk = self._block(bi0, bj0)
            s = (slice(i0 - bi0 * B, i1 - bi0 * B), slice(j0 - bj0 * B, j1 - bj0 * B))
            return Window(elevation=blk.elevation[s].copy(), valid=blk.valid[s].copy(),
                          obstacles=blk.obstacles[s].copy(), uncertainty=blk.uncertainty[s].copy())
        out = unknown_window(i1 - i0, j1 - j0)
        for bi in range(bi0, bi1 + 1):
            for bj in range(bj0, bj1 + 1):
                blk = self._block(bi, bj)
                r0, r1 = max(i0, bi * B), min(i1, (bi + 1) * B)
                c0, c1 = max(j0, bj * B), min(j1, (bj + 1) * B)
                src = (slice(r0 - bi * B, r1 - bi * B), slice(c0 - bj * B, c1 - bj * B))
                dst = (slice(r0 - i0, r1 - i0), slice(c0 - j0, c1 - j0))
                out.elevation[dst] = blk.elevation[src]
                out.valid[dst] = blk.valid[src]
                out.obstacles[dst] = blk.obstacles[src]
                out.uncertainty[dst] = blk.uncertainty[src]
        return out

    def _close_handle(self) -> None:
        pass

    def close(self) -> None:
        """Close the file handle (a later read opens it again) and drop the cache."""
        with self._lock, self._io_lock:
            self._close_handle()
            self._cache.clear()

    def __getstate__(self):  # picklable: the handle, the lock and the cache stay behind
        d = dict(self.__dict__)
        d["_cache"], d["_lock"], d["_io_lock"] = OrderedDict(), None, None
        for k in list(d):
            if k in ("_ds", "_reader"):
                d[k] = None
        return d

    def __setstate__(self, d):
        self.__dict__.update(d)
        self._lock = threading.Lock()
        self._io_lock = threading.Lock()


class DemSource(BlockedSource):
    """A DEM, COG or VRT mosaic as a :class:`~adp_ti.model.tiles.TileSource`.

    Args:
        path: the raster (``.tif .tiff .vrt .asc .img``).
        options: an :class:`~adp_ti.io.options.IngestOptions` and/or its field names, as
            for :func:`~adp_ti.io.dem.terrain_from_dem` (``band``, ``units``, ``z_units``,
            ``fill_holes``, ``max_fill_m``, ``vehicle``, ``obstacle_m``, ``ground_slope``,
            ``dh_max_m``, ``max_object_m``, ``name``).
        compute_block: the layers are made for blocks of this many cells a side (plus
            :attr:`halo`); a multiple of the ground filter's pooling factor.
        cache_blocks: compute blocks kept (a read inside one block costs nothing more).

    Resampling is not done by window: non-square pixels are refused (resample the file
    first); ``resolution_m``, when given, must equal the pixel size.

    Attributes: ``info`` (:class:`RasterInfo`), ``halo`` (cells), ``path``, ``options``.
    """

    def __init__(self, path, options: IngestOptions | None = None, *, resolution_m: float | None = None,
                 compute_block: int = COMPUTE_BLOCK, cache_blocks: int = CACHE_BLOCKS, **kw):
        opts = IngestOptions.from_kwargs(options, **kw)
        cloud = opts.cloud_only_set()
        if cloud:
            raise ConfigError(f"{', '.join(cloud)} apply to point clouds, not to a DEM")
        p, ext = check_source(path)
        if ext not in DEM_EXTS:
            raise PointCloudReadError(f"{p} is not a DEM raster ({ext}); DEMs are "
                                      f"{', '.join(sorted(DEM_EXTS))}")
        if not (isinstance(compute_block, (int, np.integer)) and compute_block >= 16):
            raise ConfigError(f"compute_block must be an integer >= 16 cells, got {compute_block!r}")
        self.path, self.options = p, opts
        self._init_cache(cache_blocks)
        self._ds = None
        geo = self._open_geometry(p, opts, resolution_m)
        self._geo = geo
        res = geo["res"]
        f, _ = pmf_windows(res, opts.max_object_m or 1.0)
        B = int(compute_block)
        self.compute_block = B - B % f if B % f else B
        self._set_halos(res, opts, f, points=False)
        meta = {"source": "dem", "file": p.name, "band": opts.band, "crs": geo["crs_name"],
                "units_xy": geo["uxy"], "units_z": geo["uz"], "scale_xy_m": geo["fxy"],
                "scale_z_m": geo["fz"], "units_source": geo["src"], "notes": geo["notes"],
                "compute_block": self.compute_block, "halo_cells": self.halo,
                "halo_small_cells": self.halo_small,
                **{k: getattr(opts, k) for k in LAYER_FIELDS}}
        self.info = RasterInfo(shape=(geo["H"], geo["W"]), resolution_m=res,
                               origin_m=(geo["x_left"], geo["y_bottom"]), crs_wkt=geo["crs_wkt"],
                               unit_m=geo["fxy"], block=geo["block"], name=opts.name or p.stem,
                               metadata={"ingest": meta})

    # -- geometry -------------------------------------------------------------------------

    def _open_geometry(self, p: Path, opts: IngestOptions, resolution_m) -> dict:
        rasterio = _rasterio()
        try:
            ds = rasterio.open(str(p))
        except Exception as exc:
            raise PointCloudReadError(f"cannot read {p} as a raster: {exc}") from None
        with ds:
            if p.suffix.lower() == ".vrt":
                _check_vrt_tiles(ds, p)
            from .dem import raster_frame

            band = opts.band
            g = raster_frame(ds, p, band, opts.units, opts.z_units)  # the whole read's frame, shared
            T, swapped, dx, dy, nx, ny = g["T"], g["swapped"], g["dx"], g["dy"], g["nx"], g["ny"]
            crs_name, crs_wkt, notes = g["crs_name"], g["crs_wkt"], g["notes"]
            uxy, fxy, uz, fz, src, px, py = g["uxy"], g["fxy"], g["uz"], g["fz"], g["src"], g["px"], g["py"]
            if abs(px - py) > 1e-9 * max(px, py):
                raise ConfigError(f"{p.name} has non-square pixels ({px:g} x {py:g} m); a windowed "
                                  "source does not resample: resample it first (`gdalwarp -tr`) or "
                                  "load it whole (terrain_from_dem)")
            res = px
            if resolution_m is not None:
                from .gridding import check_resolution

                r = check_resolution(resolution_m)
                if abs(r - res) > 1e-9 * res:
                    raise ConfigError(f"{p.name} has {res:g} m pixels; a windowed source keeps them "
                                      f"(resolution {r:g} m asked): resample the file first "
                                      "(`gdalwarp -tr`) or load it whole (terrain_from_dem)")
            if ny < 2 or nx < 2:
                raise DegenerateInput(f"{p.name} is only {ny} x {nx} cells; a terrain needs 2 x 2")
            bs = ds.block_shapes[band - 1] if ds.block_shapes else (0, 0)
            return dict(swapped=swapped, dx=dx, dy=dy, nx=nx, ny=ny, H=ny, W=nx, res=res,
                        fxy=fxy, fz=fz, uxy=uxy, uz=uz, src=src, crs_name=crs_name,
                        crs_wkt=crs_wkt, notes=notes, block=int(max(bs)) if bs else 0,
                        x_left=min(T.c, T.c + dx * nx) * fxy,
                        y_bottom=min(T.f, T.f + dy * ny) * fxy)

    def _dataset(self):
        if self._ds is None:
            rasterio = _rasterio()
            try:
                self._ds = rasterio.open(str(self.path))
            except Exception as exc:
                raise PointCloudReadError(f"cannot read {self.path} as a raster: {exc}") from None
        return self._ds

    def read_elevation(self, i0: int, i1: int, j0: int, j1: int, dtype=np.float64) -> np.ndarray:
        """Raw heights (metres, NaN where nodata) of rows [i0, i1) x columns [j0, j1) in
        the Terrain frame (no filling, no layers).  ``dtype`` float32 gives the float32
        heights a Terrain of the DEM holds (the float64 values rounded once), without
        the float64 copy when the z factor is 1."""
        from rasterio.windows import Window as RWindow

        g = self._geo
        ny, nx = g["ny"], g["nx"]
        ya, yb = (ny - i1, ny - i0) if g["dy"] < 0 else (i0, i1)
        xa, xb = (nx - j1, nx - j0) if g["dx"] < 0 else (j0, j1)
        if g["swapped"]:
            win = RWindow(ya, xa, yb - ya, xb - xa)  # raster rows run along x
        else:
            win = RWindow(xa, ya, xb - xa, yb - ya)
        try:
            with self._io_lock:  # GDAL datasets are not safe for concurrent reads
                arr = self._dataset().read(self.options.band, window=win, masked=True)
        except Exception as exc:
            raise PointCloudReadError(f"cannot read the pixels of {self.path.name} "
                                      f"({type(exc).__name__}: {exc}): truncated or corrupted, or a "
                                      "tile of the mosaic is missing") from None
        # the values of terrain_from_dem (float64 pixels times the z factor, NaN where
        # masked or not finite), with one float64 copy instead of three
        single = np.dtype(dtype) == np.float32
        E = np.ma.getdata(arr).astype(np.float32 if single and g["fz"] == 1.0 else np.float64)
        mask = np.ma.getmaskarray(arr) | ~np.isfinite(E)
        del arr
        if g["fz"] != 1.0:
            E *= g["fz"]
        E[mask] = np.nan
        del mask
        if g["swapped"]:
            E = E.T
        if g["dy"] < 0:
            E = E[::-1]
        if g["dx"] < 0:
            E = E[:, ::-1]
        return np.ascontiguousarray(E, dtype=np.float32 if single else np.float64)

    def reference_level(self) -> float:
        """A height near the map's median (the kernels' reference level, float32) from
        nine 32 x 32 samples of the raw pixels (no layers are made): any level serves,
        the kernels only store heights relative to it."""
        H, W = self.info.shape
        vals = []
        for fy in (0.5, 0.25, 0.75):
            for fx in (0.5, 0.25, 0.75):
                i, j = int(fy * (H - 1)), int(fx * (W - 1))
                e = self.read_elevation(max(0, i - 16), min(H, i + 16), max(0, j - 16), min(W, j + 16))
                vals.append(e[np.isfinite(e)])
            if sum(v.size for v in vals):
                break
        allv = np.concatenate(vals)
        return float(np.float32(np.median(allv))) if allv.size else 0.0

    # -- layers ---------------------------------------------------------------------------

    def compute(self, i0: int, i1: int, j0: int, j1: int) -> Window:
        """The layers of rows [i0, i1) x columns [j0, j1) (clipped to the map) from the
        pixels plus :attr:`halo`, uncached.  ``i0`` / ``j0`` must be multiples of the
        pooling factor (compute blocks are) for the result to equal the whole map's."""
        H, W = self.info.shape
        i1, j1 = min(i1, H), min(j1, W)
        h = self.halo
        a0, a1, b0, b1 = max(0, i0 - h), min(H, i1 + h), max(0, j0 - h), min(W, j1 + h)
        E = self.read_elevation(a0, a1, b0, b1)
        measured = np.isfinite(E)
        if not measured.any():
            return unknown_window(i1 - i0, j1 - j0)
        rs, cs = self.layer_box(measured, (a0, a1, b0, b1), (i0, i1, j0, j1))
        E = E[rs, cs]
        a0, b0 = a0 + (rs.start or 0), b0 + (cs.start or 0)
        crop = (slice(i0 - a0, i1 - a0), slice(j0 - b0, j1 - b0))
        if not np.isfinite(E).any():
            return unknown_window(i1 - i0, j1 - j0)
        elev, valid, obst, U, _ = build_layers(np.ascontiguousarray(E), None, None,
                                               self.info.resolution_m,
                                               **layer_options(self.options))
        return Window(elevation=np.ascontiguousarray(elev[crop]),
                      valid=np.ascontiguousarray(valid[crop]),
                      obstacles=np.ascontiguousarray(obst[crop]),
                      uncertainty=np.ascontiguousarray(U[crop]))

    def spec(self) -> str:
        """A string :func:`open_source` opens this source again from (in any process)."""
        return make_spec("dem", self.path, self.options,
                         compute_block=self.compute_block, cache_blocks=self._cache_n)

    def _close_handle(self) -> None:
        if self._ds is not None:
            self._ds.close()
            self._ds = None

    def __repr__(self) -> str:
        H, W = self.info.shape
        return f"DemSource({self.path.name!r}, {H} x {W} cells at {self.info.resolution_m:g} m)"


# -- specs and opening ------------------------------------------------------------------


def _options_dict(opts: IngestOptions) -> dict:
    d = IngestOptions()
    out = {}
    for k in IngestOptions.field_names():
        v = getattr(opts, k)
        if k == "vehicle":
            if v is not None:
                out[k] = dataclasses.asdict(v)
            continue
        if v != getattr(d, k):
            out[k] = list(v) if isinstance(v, tuple) else v
    return out


def _options_from_dict(d: dict) -> IngestOptions:
    d = dict(d)
    if d.get("vehicle") is not None:
        from ..model.vehicle import Vehicle

        d["vehicle"] = Vehicle(**d["vehicle"])
    return IngestOptions.from_kwargs(None, **d)


def make_spec(kind: str, path, options: IngestOptions | None = None, **extra) -> str:
    """``adp-ti-source:{json}``: the kind, the absolute path, the non-default options."""
    body = {"kind": kind, "path": str(Path(path).resolve())}
    if options is not None:
        o = _options_dict(options)
        if o:
            body["options"] = o
    body.update({k: v for k, v in extra.items() if v is not None})
    return SPEC_PREFIX + json.dumps(body, sort_keys=True)


def open_source(path_or_spec, options: IngestOptions | None = None, **kw):
    """A :class:`~adp_ti.model.tiles.TileSource` for a path or a spec string.

    * a ``.tif`` / ``.tiff`` / ``.vrt`` / ``.asc`` / ``.img`` raster (DEM, COG, mosaic):
      :class:`DemSource` (``options`` / ``kw`` as for it);
    * a tile-store directory (``manifest.json`` inside, written by ``adp-ti ingest --out
      DIR/``): :class:`~adp_ti.io.tilestore.TileStoreSource`;
    * a ``.copc.laz`` file: :class:`~adp_ti.io.copc.CopcSource` (``resolution_m`` in
      ``kw``, default 0.5);
    * a spec (``adp-ti-source:{...}``, what :meth:`spec` returns): that source again.

    Anything else is a :class:`~adp_ti.errors.ConfigError` naming what is accepted."""
    if isinstance(path_or_spec, str) and path_or_spec.startswith(SPEC_PREFIX):
        try:
            body = json.loads(path_or_spec[len(SPEC_PREFIX):])
            kind, p = body["kind"], body["path"]
        except (ValueError, KeyError, TypeError):
            raise ConfigError(f"{path_or_spec[:80]!r} is not a source spec (adp-ti-source:{{json}} "
                              "with kind and path); pass the spec a source's spec() returned") from None
        o = _options_from_dict(body.get("options", {}))
        if kw:
            o = IngestOptions.from_kwargs(o, **kw)
        extra = {k: v for k, v in body.items() if k not in ("kind", "path", "options")}
        if kind == "dem":
            return DemSource(p, o, **extra)
        if kind == "store":
            return SOURCE_KINDS.get("store")(p, **extra)
        if kind == "copc":
            return SOURCE_KINDS.get("copc")(p, o, **extra)
        raise ConfigError(f"unknown source kind {kind!r} in the spec; kinds are dem, store, copc")
    p = Path(path_or_spec)
    if p.is_dir():
        return SOURCE_KINDS.get("store")(p)
    name = p.name.lower()
    if name.endswith(".copc.laz"):
        return SOURCE_KINDS.get("copc")(p, options, **kw)
    if p.suffix.lower() in DEM_EXTS:
        return DemSource(p, options, **kw)
    if not p.exists():
        raise PointCloudReadError(f"{p} does not exist; pass a DEM (.tif .vrt ...), a tile store "
                                  "directory or a .copc.laz file")
    raise ConfigError(f"{p.name} cannot be opened by window; windowed sources are DEM rasters "
                      f"({', '.join(sorted(DEM_EXTS))}), tile-store directories (`adp-ti ingest "
                      "--out DIR/`) and .copc.laz files: ingest other files into a store first")


# -- writing rasters (the synthetic benchmark data) ---------------------------------------


def write_geotiff_blocks(path, shape, res: float, top_left, block_fn, *, block: int = 512,
                         epsg: int | None = None, nodata: float | None = -9999.0,
                         compress: str = "deflate", progress: bool | None = None) -> Path:
    """A tiled float32 north-up GeoTIFF written block by block: ``block_fn(r0, c0, h, w)``
    returns the (h, w) pixels at raster row r0 (from the north), column c0.  Atomic (a
    ``.part`` file renamed at the end)."""
    rasterio = _rasterio()
    from rasterio.transform import from_origin
    from rasterio.windows import Window as RWindow
    from tqdm.auto import tqdm

    H, W = int(shape[0]), int(shape[1])
    p = Path(path)
    prof = dict(driver="GTiff", height=H, width=W, count=1, dtype="float32",
                transform=from_origin(float(top_left[0]), float(top_left[1]), res, res),
                tiled=True, blockxsize=block, blockysize=block, compress=compress,
                BIGTIFF="IF_SAFER")
    if compress == "deflate":
        prof["predictor"] = 3
    if epsg is not None:
        prof["crs"] = f"EPSG:{epsg}"
    if nodata is not None:
        prof["nodata"] = nodata
    tmp = p.with_name(p.name + ".part")
    with rasterio.open(tmp, "w", **prof) as ds:
        nb = -(-H // block) * -(-W // block)
        with tqdm(total=nb, unit="block", desc=f"writing {p.name}", leave=False,
                  disable=(None if progress is None else not progress)) as bar:
            for r in range(0, H, block):
                h = min(block, H - r)
                for c in range(0, W, block):
                    w = min(block, W - c)
                    ds.write(np.asarray(block_fn(r, c, h, w), dtype=np.float32), 1,
                             window=RWindow(c, r, w, h))
                    bar.update(1)
    tmp.replace(p)
    return p


def crs_wkt(epsg: int) -> str:
    """The WKT of an EPSG code (through rasterio)."""
    return _rasterio().crs.CRS.from_epsg(int(epsg)).to_wkt()
