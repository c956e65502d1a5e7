"""COPC point clouds read by spatial query: :class:`CopcSource`, and :func:`write_copc`.

A :class:`CopcSource` grids a COPC (Cloud Optimized Point Cloud, a LAZ 1.4 file whose
points are stored in an octree) window by window: each compute block asks laspy's
``CopcReader.query`` for the points of the block plus the layers' halo only, turns them
into the sort keys of the whole map's frame (:class:`~adp_ti.io.gridding.KeyMaker`),
keeps the keys of the block's cells and builds the layers as the whole-map path does
(:func:`~adp_ti.io.points.point_layers`).  A window's layers therefore equal those
of the LAS path on the same points (:func:`~adp_ti.io.stream.terrain_from_las_streamed`),
provided the header's bounds are the points' bounds -- the grid frame and the z
quantisation come from the header here (reading every point for them would defeat the
query), from the kept points there; COPC writers write exact bounds.

A window that holds no point reads as UNKNOWN cells (or FILLED ones near data) by
default, like a DEM's nodata; ``on_empty="error"`` makes it a
:class:`~adp_ti.errors.DegenerateInput` naming the window instead.

:func:`write_copc` writes a small COPC with ``copclib`` (tests, benchmarks): three octree
levels, every 16th point at the root, every 4th of the others at level 1, the rest at
level 2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError, DegenerateInput, DependencyError, PointCloudReadError
from ..model.terrain import MEASURED
from ..model.tiles import RasterInfo, Window
from .common import GROUND_CLASS, NOISE_CLASSES, SOURCE_KINDS, check_source, import_laspy
from .dem_source import COMPUTE_BLOCK, CACHE_BLOCKS, BlockedSource, make_spec, unknown_window
from .gridding import Binned, CellGrids, KeyMaker, check_resolution, frame_from_extent, parse_statistic
from .layers import pmf_windows
from .options import IngestOptions
from .readers import LoadReport
from .units import las_units, parse_units

ON_EMPTY = ("unknown", "error")


@SOURCE_KINDS.register("copc")
class CopcSource(BlockedSource):
    """A ``.copc.laz`` as a :class:`~adp_ti.model.tiles.TileSource` (see the module docstring).

    Args:
        path: the COPC file.
        options: :class:`~adp_ti.io.options.IngestOptions` and/or field names, as for
            point clouds (``statistic``, ``ground_only``, ``classes``, ``drop_noise``,
            ``units``, ``z_units``, ``bounds``, the layer options); the open3d filters
            need every point and are refused.
        resolution_m: cell size (default 0.5 m).
        compute_block, cache_blocks: as for :class:`~adp_ti.io.dem_source.DemSource`.
        on_empty: ``"unknown"`` (default) or ``"error"`` for a window without points.
    """

    def __init__(self, path, options: IngestOptions | None = None, *, resolution_m: float = 0.5,
                 compute_block: int = COMPUTE_BLOCK, cache_blocks: int = CACHE_BLOCKS,
                 on_empty: str = "unknown", **kw):
        opts = IngestOptions.from_kwargs(options, **kw)
        if opts.remove_outliers or opts.voxel_m is not None:
            raise ConfigError("remove_outliers and voxel_m need all points in memory; a COPC is "
                              "read by window: drop the filters")
        if on_empty not in ON_EMPTY:
            raise ConfigError(f"on_empty must be one of {', '.join(ON_EMPTY)}, got {on_empty!r}")
        if not (isinstance(compute_block, (int, np.integer)) and compute_block >= 16):
            raise ConfigError(f"compute_block must be an integer >= 16 cells, got {compute_block!r}")
        p, _ = check_source(path)
        if not p.name.lower().endswith(".copc.laz"):
            raise PointCloudReadError(f"{p.name} is not a COPC file (.copc.laz); read other LAS/LAZ "
                                      "files whole or ingest them into a store")
        self.path, self.options, self.on_empty = p, opts, on_empty
        self.res = check_resolution(resolution_m)
        self.kind, self.pct = parse_statistic(opts.statistic)
        self._init_cache(cache_blocks)
        self._reader = None
        laspy = import_laspy()
        try:
            reader = laspy.CopcReader.open(str(p))
        except Exception as exc:
            raise PointCloudReadError(f"cannot read {p.name} as COPC ({type(exc).__name__}: {exc}); "
                                      "is it a COPC file (a LAZ 1.4 with a copc info VLR)?") from None
        reader.__exit__(None, None, None)
        try:  # laspy.open reads the EVLRs too, where COPC writers put the WKT
            full = laspy.open(str(p))
        except Exception as exc:
            raise PointCloudReadError(f"cannot read {p.name}'s header ({exc})") from None
        with full:
            h = full.header
            report = LoadReport(path=p.name, format="copc")
            report.points_in_file = int(h.point_count)
            if opts.units is not None:
                _, f_xy = parse_units(opts.units)
                f_z = parse_units(opts.z_units)[1] if opts.z_units is not None else f_xy
            else:
                f_xy, f_z = las_units(h, report)
                if opts.z_units is not None:
                    f_z = parse_units(opts.z_units)[1]
            self.scales = tuple(float(v) for v in h.scales)
            self.offsets = tuple(float(v) for v in h.offsets)
            mins, maxs = np.asarray(h.mins, dtype=np.float64), np.asarray(h.maxs, dtype=np.float64)
        if report.points_in_file <= 0:
            raise DegenerateInput(f"{p.name} declares no points")
        self.f_xy, self.f_z = float(f_xy), float(f_z)
        f = np.array([f_xy, f_xy, f_z])
        lo, hi = mins * f, maxs * f
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
            raise PointCloudReadError(f"{p.name}: the header's bounds {mins} .. {maxs} are not a box; "
                                      "rewrite the file (`pdal translate`)")
        ox, oy, H, W = frame_from_extent(lo, hi, 0, self.res, opts.bounds, 1 << 62)
        self.km_args = (ox, oy, self.res, H, W, float(lo[2]), float(hi[2]))
        classes = opts.classes
        if opts.ground_only:
            classes = (GROUND_CLASS,) if classes is None else tuple(set(classes) & {GROUND_CLASS})
        self.keep_set = None if classes is None else np.unique(np.asarray(list(classes), dtype=np.int64))
        fpool, _ = pmf_windows(self.res, opts.max_object_m or 1.0)
        B = int(compute_block)
        self.compute_block = B - B % fpool if B % fpool else B
        self._set_halos(self.res, opts, fpool, points=True)
        self.report = report
        meta = {"source": "points", "format": "copc", "file": p.name, "crs": report.crs,
                "points_in_file": report.points_in_file, "statistic": self.kind,
                "compute_block": self.compute_block, "halo_cells": self.halo,
                "halo_small_cells": self.halo_small, "frame_from": "header bounds"}
        self.info = RasterInfo(shape=(H, W), resolution_m=self.res, origin_m=(ox, oy),
                               crs_wkt=report.crs_wkt, unit_m=self.f_xy, block=self.compute_block,
                               name=opts.name or p.name[:-len(".copc.laz")], metadata={"ingest": meta})

    def _open(self):
        if self._reader is None:
            laspy = import_laspy()
            try:
                self._reader = laspy.CopcReader.open(str(self.path))
            except Exception as exc:
                raise PointCloudReadError(f"cannot read {self.path.name} as COPC: {exc}") from None
        return self._reader

    def _close_handle(self) -> None:
        if self._reader is not None:
            self._reader.__exit__(None, None, None)
            self._reader = None

    def points(self, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
        """The kept points (metres, (n, 3)) the octree query returns for x in [x0, x1],
        y in [y0, y1] (metres; a slightly larger box is asked for, the gridding keeps
        the cells it wants)."""
        import laspy

        sx, sy, sz = self.scales
        qx0, qx1 = x0 / self.f_xy - 2 * sx, x1 / self.f_xy + 2 * sx
        qy0, qy1 = y0 / self.f_xy - 2 * sy, y1 / self.f_xy + 2 * sy
        try:
            with self._io_lock:  # one query at a time on the shared file handle
                rec = self._open().query(bounds=laspy.copc.Bounds(np.array([qx0, qy0]),
                                                                  np.array([qx1, qy1])))
        except Exception as exc:
            raise PointCloudReadError(f"cannot read the points of {self.path.name} "
                                      f"({type(exc).__name__}: {exc}): truncated or corrupted") from None
        cls = np.asarray(rec.classification, dtype=np.int64)
        mask = np.ones(cls.shape[0], dtype=bool)
        if self.options.drop_noise:
            mask &= ~np.isin(cls, NOISE_CLASSES)
        if self.keep_set is not None:
            mask &= np.isin(cls, self.keep_set)
        X, Y, Z = np.asarray(rec.X), np.asarray(rec.Y), np.asarray(rec.Z)
        if not mask.all():
            X, Y, Z = X[mask], Y[mask], Z[mask]
        ox, oy, oz = self.offsets
        out = np.empty((X.shape[0], 3), dtype=np.float64)
        # the arithmetic of LasSource.chunks, so the same points give the same metres
        np.multiply(X, sx * self.f_xy, out=out[:, 0])
        out[:, 0] += ox * self.f_xy
        np.multiply(Y, sy * self.f_xy, out=out[:, 1])
        out[:, 1] += oy * self.f_xy
        np.multiply(Z, sz * self.f_z, out=out[:, 2])
        out[:, 2] += oz * self.f_z
        return out

    def compute(self, i0: int, i1: int, j0: int, j1: int) -> Window:
        from .points import point_layers

        H, W = self.info.shape
        i1, j1 = min(i1, H), min(j1, W)
        h = self.halo
        a0, a1, b0, b1 = max(0, i0 - h), min(H, i1 + h), max(0, j0 - h), min(W, j1 + h)
        ox, oy, res = self.km_args[0], self.km_args[1], self.res
        pts = self.points(ox + b0 * res, ox + b1 * res, oy + a0 * res, oy + a1 * res)
        km = KeyMaker(*self.km_args)
        key = np.empty(pts.shape[0], dtype=np.int64)
        k = km.keys(pts, key)
        key = key[:k]
        del pts
        zb = km.zbits
        cell = key >> zb
        r, c = cell // W, cell % W
        inside = (r >= a0) & (r < a1) & (c >= b0) & (c < b1)
        hh, ww = a1 - a0, b1 - b0
        if not inside.any():
            return unknown_window(i1 - i0, j1 - j0)
        local = ((r[inside] - a0) * ww + (c[inside] - b0)) << zb
        local |= key[inside] & km.zmask
        del key, cell, r, c, inside
        binned = Binned.from_keys(local, zb, km.z0, km.q)
        grids = CellGrids.empty(hh, ww)
        grids.add(binned, self.kind, self.pct)
        if self.options.obstacle_min_points == 1:
            binned = None
            # the small halo where no far hole is near (the keys, needed for
            # obstacle_min_points > 1, are those of the whole region)
            rs, cs = self.layer_box(grids.count.reshape(hh, ww) > 0, (a0, a1, b0, b1),
                                    (i0, i1, j0, j1))
            if rs.start is not None:
                E, cnt, var, zmax = grids.rasters()
                a0, b0 = a0 + rs.start, b0 + cs.start
                grids = CellGrids(rs.stop - rs.start, cs.stop - cs.start,
                                  np.ascontiguousarray(E[rs, cs]).ravel(),
                                  np.ascontiguousarray(cnt[rs, cs]).ravel(),
                                  np.ascontiguousarray(var[rs, cs]).ravel(),
                                  np.ascontiguousarray(zmax[rs, cs]).ravel())
        try:
            elev, valid, obst, U, _ = point_layers(grids, res, self.options, binned)
        except DegenerateInput:
            return unknown_window(i1 - i0, j1 - j0)
        s = (slice(i0 - a0, i1 - a0), slice(j0 - b0, j1 - b0))
        return Window(elevation=np.ascontiguousarray(elev[s]), valid=np.ascontiguousarray(valid[s]),
                      obstacles=np.ascontiguousarray(obst[s]), uncertainty=np.ascontiguousarray(U[s]))

    def read(self, i0: int, i1: int, j0: int, j1: int) -> Window:
        win = super().read(i0, i1, j0, j1)
        if self.on_empty == "error" and not (win.valid == MEASURED).any():
            ox, oy = self.info.origin_m
            res = self.res
            raise DegenerateInput(
                f"{self.path.name}: no point falls in the window rows [{i0}, {i1}) x columns "
                f"[{j0}, {j1}) (x {ox + j0 * res:.2f}..{ox + j1 * res:.2f}, y {oy + i0 * res:.2f}.."
                f"{oy + i1 * res:.2f} m); ask for a window over the data, or open the source with "
                "on_empty='unknown'")
        return win

    def spec(self) -> str:
        return make_spec("copc", self.path, self.options, resolution_m=self.res,
                         compute_block=self.compute_block, cache_blocks=self._cache_n,
                         on_empty=None if self.on_empty == "unknown" else self.on_empty)

    def __repr__(self) -> str:
        H, W = self.info.shape
        return f"CopcSource({self.path.name!r}, {H} x {W} cells at {self.res:g} m)"


def write_copc(path, points: np.ndarray, *, scale_m: float = 0.001, wkt: str | None = None,
               epsg: int | None = None, classification: np.ndarray | None = None,
               levels: int = 3) -> Path:
    """Write (n, 3) points (metres) as a COPC file with ``copclib`` (point format 6):
    ``levels`` octree levels, every 4**(levels - 1 - L)-th remaining point at level L."""
    try:
        import copclib
    except ImportError as exc:
        raise DependencyError(f"copclib is needed to write COPC files ({exc}); `pip install copclib`") from None
    laspy = import_laspy()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 1 or not np.isfinite(pts).all():
        raise ConfigError("points must be a finite (n, 3) array with n >= 1")
    if not (isinstance(levels, int) and 1 <= levels <= 8):
        raise ConfigError(f"levels must be an integer 1..8, got {levels!r}")
    p = Path(path)
    if not p.name.lower().endswith(".copc.laz"):
        raise ConfigError(f"a COPC file name ends in .copc.laz, got {p.name!r}")
    if wkt is None and epsg is not None:
        from .dem_source import crs_wkt

        wkt = crs_wkt(epsg)
    off = np.floor(pts.min(axis=0))
    q = np.rint((pts - off) / scale_m)
    if q.max() >= 2**31:
        raise ConfigError("the points span more than 2**31 quanta of scale_m; use a coarser scale")
    q = q.astype(np.int32)
    qlo, qhi = q.min(axis=0), q.max(axis=0)
    lo = qlo.astype(np.float64) * scale_m + off
    hi = qhi.astype(np.float64) * scale_m + off
    cfg = copclib.CopcConfigWriter(6, copclib.Vector3(scale_m, scale_m, scale_m),
                                   copclib.Vector3(*off), wkt or "")
    tmp = p.with_name(p.name + ".part.copc.laz")
    w = copclib.FileWriter(str(tmp), cfg)
    try:
        hdr = w.copc_config.las_header
        hdr.min = copclib.Vector3(*lo)
        hdr.max = copclib.Vector3(*hi)
        info = w.copc_config.copc_info
        ctr = (lo + hi) / 2.0
        hs = float((hi - lo).max() / 2.0) + scale_m
        info.center_x, info.center_y, info.center_z = (float(v) for v in ctr)
        info.halfsize = hs
        info.spacing = 2.0 * hs / 128.0
        lh = laspy.LasHeader(point_format=6, version="1.4")
        lh.scales = np.array([scale_m] * 3)
        lh.offsets = off
        rec = laspy.ScaleAwarePointRecord.zeros(pts.shape[0], header=lh)
        rec.X, rec.Y, rec.Z = q[:, 0], q[:, 1], q[:, 2]
        if classification is not None:
            rec.classification = np.asarray(classification, dtype=np.uint8)
        raw = rec.array
        n = pts.shape[0]
        idx = np.arange(n)
        level = np.full(n, levels - 1)
        for L in range(levels - 1):
            step = 4 ** (levels - 1 - L)
            level[(idx % step == 0) & (level == levels - 1)] = L
        base = ctr - hs
        for L in range(levels):
            side = 2.0 * hs / 2**L
            sel = np.flatnonzero(level == L)
            if sel.size == 0:
                continue
            ijk = np.clip(np.floor((pts[sel] - base) / side).astype(np.int64), 0, 2**L - 1)
            code = (ijk[:, 0] * 2**L + ijk[:, 1]) * 2**L + ijk[:, 2]
            order = np.argsort(code, kind="stable")
            sel, code, ijk = sel[order], code[order], ijk[order]
            cuts = np.flatnonzero(np.diff(code)) + 1
            for s, e in zip(np.r_[0, cuts], np.r_[cuts, code.shape[0]]):
                key = copclib.VoxelKey(L, *(int(v) for v in ijk[s]))
                data = np.frombuffer(raw[sel[s:e]].tobytes(), dtype=np.int8)
                w.AddNode(key, copclib.VectorChar(data))
    finally:
        w.Close()
    tmp.replace(p)
    return p
