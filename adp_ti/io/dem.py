"""DEM rasters (GeoTIFF or anything rasterio reads) to a :class:`~adp_ti.model.terrain.Terrain`."""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import ConfigError, DegenerateInput, DependencyError, InputTooLarge, PointCloudReadError
from ..model.terrain import MIN_RESOLUTION_M, Terrain
from .common import DEM_EXTS, GRID_BYTES_PER_CELL, check_source, memory_budget_bytes
from .gridding import check_resolution
from .layers import build_layers
from .options import IngestOptions

#: The finest DEM pixel accepted, in metres: a Terrain's finest resolution (0.1 mm, finer
#: than any terrain survey; a pixel of 1e-9 m is a geotransform in the wrong unit, and its
#: ground filter and hole fill would size their windows in billions of cells).
MIN_PIXEL_M = MIN_RESOLUTION_M
from .units import REPROJECT_HINT, parse_units, unit_name


def terrain_from_dem(path, options: IngestOptions | None = None, *, resolution_m: float | None = None,
                     **kw) -> Terrain:
    """Read a DEM raster (GeoTIFF or any format rasterio reads) into a :class:`Terrain`.

    Nodata (and masked) pixels become UNKNOWN, or FILLED within ``max_fill_m`` when
    ``fill_holes``.  GeoTIFF row 0 is north; Terrain row 0 is south, so rows are flipped
    for north-up rasters, columns for a negative x pixel size (east to west), and a
    transposed transform (x along the rows) is transposed; rotated or sheared ones are
    refused.  Units: from the CRS (feet become metres; a geographic CRS is
    refused), ``units=`` / ``z_units=`` override; z is taken in the horizontal unit when
    the file records none.  Non-square pixels, or ``resolution_m`` set, resample
    bilinearly.  Obstacles come from the step and object tests of
    :func:`terrain_from_points` (no points, so no within-cell test); uncertainty is 0 on
    measured cells, 0.5..1 on filled ones.

    Options: an :class:`~adp_ti.io.options.IngestOptions` and/or its field names
    (``band``, ``units``, ``z_units``, ``fill_holes``, ``max_fill_m``, ``vehicle``,
    ``obstacle_m``, ``ground_slope``, ``dh_max_m``, ``max_object_m``,
    ``memory_budget``, ``name``); point-cloud-only options are refused.
    """
    opts = IngestOptions.from_kwargs(options, **kw)
    cloud = opts.cloud_only_set()
    if cloud:
        raise ConfigError(f"{', '.join(cloud)} apply to point clouds, not to a DEM")
    band, units, z_units = opts.band, opts.units, opts.z_units
    t0 = time.perf_counter()
    p, ext = check_source(path)
    if ext not in DEM_EXTS:
        raise PointCloudReadError(f"{p} is not a DEM raster ({ext}); DEMs are "
                                  f"{', '.join(sorted(DEM_EXTS))}")
    budget = memory_budget_bytes(opts.memory_budget)
    try:
        import rasterio
        from rasterio.enums import Resampling
    except ImportError as exc:
        raise DependencyError(f"rasterio is needed to read DEMs ({exc}); `pip install rasterio`") from None
    try:
        ds = rasterio.open(str(p))
    except Exception as exc:
        raise PointCloudReadError(f"cannot read {p} as a raster: {exc}") from None
    with ds:
        g = raster_frame(ds, p, band, units, z_units)
        T, swapped, dx, dy, nx, ny = g["T"], g["swapped"], g["dx"], g["dy"], g["nx"], g["ny"]
        crs_name, crs_wkt, notes = g["crs_name"], g["crs_wkt"], g["notes"]
        uxy, fxy, uz, fz, src, px, py = g["uxy"], g["fxy"], g["uz"], g["fz"], g["src"], g["px"], g["py"]
        if resolution_m is not None:
            res = check_resolution(resolution_m)
        else:
            res = min(px, py)
        Wn = int(round(nx * px / res))
        Hn = int(round(ny * py / res))
        cells = float(Hn) * float(Wn)
        need = cells * GRID_BYTES_PER_CELL
        if need > budget:
            raise InputTooLarge(
                f"{p.name} at {res:g} m is {Hn:,} x {Wn:,} cells (about {need / 1024**2:,.0f} MiB), "
                f"over the memory budget of {budget / 1024**2:,.0f} MiB to hold whole; open it by tiles "
                f"(--terrain {p.name}, or adp_ti.io.specs.open_tiled(path)) or use a coarser resolution")
        if Hn < 2 or Wn < 2:
            raise DegenerateInput(f"{p.name} at {res:g} m is only {Hn} x {Wn} cells; a terrain needs 2 x 2")
        resample = (Hn, Wn) != (ny, nx) or abs(px - py) > 1e-9 * max(px, py)
        try:
            if resample:
                arr = ds.read(band, out_shape=(Wn, Hn) if swapped else (Hn, Wn),
                              resampling=Resampling.bilinear, masked=True)
                notes.append(f"resampled {ds.height} x {ds.width} -> {Hn} x {Wn} (bilinear)")
            else:
                arr = ds.read(band, masked=True)
        except Exception as exc:
            raise PointCloudReadError(f"cannot read the pixels of {p.name} ({type(exc).__name__}: "
                                      f"{exc}): truncated or corrupted") from None
        x_left = min(T.c, T.c + dx * nx) * fxy
        y_bottom = min(T.f, T.f + dy * ny) * fxy
    data = np.ma.getdata(arr).astype(np.float64)
    mask = np.ma.getmaskarray(arr) | ~np.isfinite(data)
    if swapped:  # raster rows run along x: Terrain rows run along y
        data, mask = data.T, mask.T
    if mask.all():
        raise DegenerateInput(f"{p.name}: every pixel is nodata")
    E = np.where(mask, np.nan, data * fz)
    # Terrain row 0 is south and column 0 west: flip the axes that run the other way
    # (y decreasing along the rows: north-up; x decreasing along the columns)
    if dy < 0:
        E = E[::-1]
    if dx < 0:
        E = E[:, ::-1]
    elevation, valid, obst, U, info = build_layers(
        np.ascontiguousarray(E), None, None, res, fill_holes=opts.fill_holes,
        max_fill_m=opts.max_fill_m, vehicle=opts.vehicle, obstacle_m=opts.obstacle_m,
        ground_slope=opts.ground_slope, dh_max_m=opts.dh_max_m, max_object_m=opts.max_object_m,
        sigma_ref_m=1.0, density_ref=0.0)
    meta = {"source": "dem", "file": p.name, "band": band, "crs": crs_name, "units_xy": uxy,
            "units_z": uz, "scale_xy_m": fxy, "scale_z_m": fz, "units_source": src,
            "nodata_cells": int(mask.sum()), "notes": notes,
            "total_s": round(time.perf_counter() - t0, 6), **info}
    return Terrain(elevation=elevation, resolution_m=res, origin_m=(x_left, y_bottom),
                   obstacles=obst, uncertainty=U, valid=valid, name=opts.name or p.stem,
                   metadata={"ingest": meta}, crs_wkt=crs_wkt, unit_m=fxy)


def raster_frame(ds, p, band: int = 1, units=None, z_units=None) -> dict:
    """The frame of an open rasterio dataset in the Terrain's terms, shared by the whole
    read (:func:`terrain_from_dem`) and the windowed one
    (:class:`~adp_ti.io.dem_source.DemSource`): the axes (x along columns and y along
    rows, b = d = 0, a or e negative mirroring that axis; or transposed, x along rows,
    a = e = 0; anything else is rotated or sheared and refused), the CRS (WKT, name),
    the horizontal and vertical units (``units`` / ``z_units`` override; a geographic
    CRS is refused; no CRS: metres) and the pixel size in metres (finite, > 0 and at
    least ``MIN_PIXEL_M``, else a one-line error naming the fix).  Returns a dict: ``T``,
    ``swapped``, ``dx``, ``dy``, ``nx``, ``ny``, ``crs_name``, ``crs_wkt``, ``uxy``,
    ``fxy``, ``uz``, ``fz``, ``src``, ``px``, ``py``, ``notes``; ``band`` must exist and the
    origin be finite."""
    if not (1 <= band <= ds.count):
        raise ConfigError(f"{p.name} has {ds.count} band(s); band {band} does not exist")
    T = ds.transform
    on, off = max(abs(T.a), abs(T.e)), max(abs(T.b), abs(T.d))
    if off <= 1e-12 * on:
        swapped, dx, dy = False, T.a, T.e  # x per column, y per row
    elif on <= 1e-12 * off:
        swapped, dx, dy = True, T.b, T.d  # x per row, y per column
    else:
        raise DegenerateInput(f"{p.name} is rotated or sheared (transform {tuple(T)[:6]}); "
                              "warp it north-up first (`gdalwarp`)")
    nx, ny = (ds.height, ds.width) if swapped else (ds.width, ds.height)
    crs, notes = ds.crs, []
    crs_name = None if crs is None else crs.to_string()
    crs_wkt = None if crs is None or crs.is_geographic else crs.to_wkt()  # Terrain.crs_wkt
    if units is not None:
        uxy, fxy = parse_units(units)
        src = "override (units=)"
    elif crs is not None:
        if crs.is_geographic:
            raise DegenerateInput(f"{p.name} uses the geographic CRS {crs_name} (degrees); "
                                  f"{REPROJECT_HINT}")
        uname, f = crs.linear_units_factor
        uxy, fxy, src = unit_name(uname), float(f), "CRS"
    else:
        uxy, fxy, src = "metre", 1.0, "assumed"
        notes.append("no CRS: metres assumed (pass units= to override)")
    if z_units is not None:
        uz, fz = parse_units(z_units)
    else:
        uz, fz = uxy, fxy
        if fxy != 1.0:
            notes.append(f"no vertical unit on record: z taken in the horizontal unit ({uxy})")
    px, py = abs(dx) * fxy, abs(dy) * fxy
    if not (math.isfinite(px) and math.isfinite(py) and px > 0 and py > 0):
        raise PointCloudReadError(
            f"{p.name}: the raster's pixel size is {abs(dx)!r} x {abs(dy)!r}; it must be finite "
            "and > 0 (the geotransform is corrupted); fix it with `gdal_edit.py -tr` or "
            "rewrite the file")
    if min(px, py) < MIN_PIXEL_M:
        raise DegenerateInput(
            f"{p.name}: the raster's pixel size is {px:.3g} x {py:.3g} m, below {MIN_PIXEL_M:g} m "
            "(the geotransform or its unit is probably wrong); fix the transform "
            "(`gdal_edit.py -tr`) or pass units= with the raster's true unit")
    if not (math.isfinite(T.c) and math.isfinite(T.f)):
        raise PointCloudReadError(f"{p.name}: the raster's origin ({T.c!r}, {T.f!r}) is not "
                                  "finite (the geotransform is corrupted)")
    return dict(T=T, swapped=swapped, dx=dx, dy=dy, nx=nx, ny=ny, crs_name=crs_name,
                crs_wkt=crs_wkt, uxy=uxy, fxy=fxy, uz=uz, fz=fz, src=src, px=px, py=py,
                notes=notes)
