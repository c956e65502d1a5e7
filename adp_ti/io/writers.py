"""Point writers: an (N, 3) array to LAS/LAZ/PLY/PCD/XYZ/PTS, and a chunked LAS writer
for clouds larger than memory (fixtures, benchmarks)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import ConfigError, DependencyError, PointCloudReadError
from .common import LAS_CHUNK_POINTS, LAS_EXTS, OPEN3D_EXTS, import_laspy, import_open3d


def write_points(path, points, *, scale_m: float = 0.001, epsg: int | None = None,
                 wkt: str | None = None, classification=None,
                 chunk_points: int = LAS_CHUNK_POINTS) -> Path:
    """Write an (N, 3) array as LAS/LAZ (laspy; point format 0, ``scale_m`` quantum, CRS
    from ``epsg`` or ``wkt`` if given, optional per-point ``classification``) or as PLY,
    PCD, XYZ, PTS (open3d), by extension.  Coordinates are written as given (file units).
    Written to ``<stem>.part<ext>`` and renamed, so a failed write leaves nothing behind."""
    p = Path(path)
    ext = p.suffix.lower()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConfigError(f"points must be (N, 3), got shape {pts.shape}")
    # open3d picks the writer by extension, so the temporary name keeps it
    tmp = p.with_name(p.stem + ".part" + p.suffix)
    try:
        if ext in LAS_EXTS:
            laspy = import_laspy()
            fin = np.isfinite(pts).all(axis=1)
            if not fin.all():
                raise ConfigError("LAS cannot store NaN or infinite coordinates")
            lo = np.floor(pts.min(axis=0)) if pts.shape[0] else np.zeros(3)
            header = _las_header(laspy, scale_m, lo, epsg, wkt)
            cls = None if classification is None else np.broadcast_to(
                np.asarray(classification, dtype=np.uint8), (pts.shape[0],))
            with laspy.open(str(tmp), mode="w", header=header, do_compress=(ext == ".laz")) as w:
                for s in range(0, pts.shape[0], chunk_points):
                    blk = pts[s:s + chunk_points]
                    rec = laspy.ScaleAwarePointRecord.zeros(blk.shape[0], header=header)
                    rec.X = np.rint((blk[:, 0] - lo[0]) / scale_m).astype(np.int32)
                    rec.Y = np.rint((blk[:, 1] - lo[1]) / scale_m).astype(np.int32)
                    rec.Z = np.rint((blk[:, 2] - lo[2]) / scale_m).astype(np.int32)
                    if cls is not None:
                        rec.classification = cls[s:s + chunk_points]
                    w.write_points(rec)
        elif ext in OPEN3D_EXTS:
            o3d = import_open3d()
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                ok = o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=ext in (".xyz", ".pts"))
            if not ok:
                raise PointCloudReadError(f"open3d could not write {p}")
        else:
            raise ConfigError(f"cannot write points as {ext!r}; use .las, .laz, .ply, .pcd, .xyz or .pts")
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return p


def _las_header(laspy, scale_m: float, offset, epsg, wkt):
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales = np.array([scale_m] * 3)
    header.offsets = np.asarray(offset, dtype=np.float64)
    if epsg is not None or wkt is not None:
        try:
            import pyproj
        except ImportError as exc:
            raise DependencyError(f"pyproj is needed to write a CRS ({exc})") from None
        header.add_crs(pyproj.CRS.from_epsg(epsg) if epsg is not None else pyproj.CRS.from_wkt(wkt))
    return header


def write_las_chunks(path, chunks: Iterable[np.ndarray], offset, *, scale_m: float = 0.001,
                     epsg: int | None = None, wkt: str | None = None) -> Path:
    """Write (m, 3) chunks of points to one LAS/LAZ file without holding them all
    (point format 0, ``scale_m`` quantum, ``offset`` = the header offsets, which must lie
    within 2**31 quanta of every point).  Atomic like :func:`write_points`."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in LAS_EXTS:
        raise ConfigError(f"write_las_chunks writes .las or .laz, got {ext!r}")
    laspy = import_laspy()
    lo = np.asarray(offset, dtype=np.float64)
    header = _las_header(laspy, scale_m, lo, epsg, wkt)
    tmp = p.with_name(p.stem + ".part" + p.suffix)
    try:
        with laspy.open(str(tmp), mode="w", header=header, do_compress=(ext == ".laz")) as w:
            for blk in chunks:
                blk = np.asarray(blk, dtype=np.float64)
                if blk.ndim != 2 or blk.shape[1] != 3 or not np.isfinite(blk).all():
                    raise ConfigError("chunks must be finite (m, 3) arrays")
                rec = laspy.ScaleAwarePointRecord.zeros(blk.shape[0], header=header)
                q = np.rint((blk - lo) / scale_m)
                if q.size and (q.min() < -2**31 or q.max() >= 2**31):
                    raise ConfigError("a point lies more than 2**31 quanta from the offset")
                rec.X, rec.Y, rec.Z = (q[:, c].astype(np.int32) for c in range(3))
                w.write_points(rec)
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return p
