"""Writers: an (N, 3) array to LAS/LAZ/PLY/PCD/XYZ/PTS, a chunked LAS writer for clouds
larger than memory (fixtures, benchmarks), and the atomic output file every command
writes through.

* :func:`output_target` -- where an output path is written: a symbolic link is followed
  (its target is written, the link stays; deliberate and documented), and an existing
  path that is not a regular file (a device such as ``/dev/null`` or ``/dev/full``, a
  FIFO, a socket, a directory) is refused with a typed error before any work, without
  opening it (so a FIFO never blocks).
* :func:`atomic_output` -- a context manager that yields a temporary name beside the
  target (``<stem>.<pid>.part<suffix>``: writers that pick the format by extension keep
  it), fsyncs it and renames it over the target; on any error (a full disk included)
  the temporary file is removed, the target is left as it was, and an ``OSError``
  becomes one typed line.
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from ..errors import ConfigError, DependencyError, PointCloudReadError
from .common import LAS_CHUNK_POINTS, LAS_EXTS, OPEN3D_EXTS, import_laspy, import_open3d


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def output_target(path, option: str = "output", error=ConfigError) -> Path:
    """The file to write for the output ``path`` (checked before any work, nothing opened).

    A symbolic link is followed: its target is what gets written (the link stays).  A
    missing path is fine (it will be created).  An existing path, or a link's target,
    that is not a regular file -- a directory, a device (``/dev/null``, ``/dev/full``),
    a FIFO, a socket -- is refused with ``error`` naming what it is and the fix."""
    p = Path(path)
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        return p
    except OSError as exc:
        raise error(f"{option} {path} cannot be used ({exc.strerror or exc}); choose another path") from None
    if stat.S_ISLNK(st.st_mode):
        target = Path(os.path.realpath(p))
        try:
            st = os.stat(target)
        except FileNotFoundError:
            return target  # a dangling link: its target is created
        except OSError as exc:
            raise error(f"{option} {path} is a symbolic link that cannot be followed "
                        f"({exc.strerror or exc}); choose another path") from None
        p = target
    if not stat.S_ISREG(st.st_mode):
        via = f" (the target of the link {path})" if p != Path(path) else ""
        raise error(f"{option} {p}{via} is {_kind(st.st_mode)}, not a regular file; adp-ti writes "
                    "regular files only: give a file name")
    return p


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_output(path, option: str = "output", error=ConfigError) -> Iterator[Path]:
    """Yield a temporary path to write; then fsync it and rename it over ``path``.

    The target is checked first (:func:`output_target`); the temporary file
    (``<stem>.<pid>.part<suffix>`` beside the target) is removed on any error, so a
    failed or interrupted write (a full disk, an exception, Ctrl-C) leaves the target as
    it was and no partial file.  An ``OSError`` becomes ``error``: one line naming the
    path and the cause."""
    target = output_target(path, option, error)
    tmp = target.with_name(f"{target.stem}.{os.getpid()}.part{target.suffix}")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        try:  # a replaced file keeps its permissions
            os.chmod(tmp, stat.S_IMODE(os.stat(target).st_mode))
        except FileNotFoundError:
            pass
        os.replace(tmp, target)
    except OSError as exc:
        _unlink_quietly(tmp)
        raise error(f"cannot write {option} {path}: {exc.strerror or exc}; free some space or "
                    "choose another path") from None
    except BaseException:
        _unlink_quietly(tmp)
        raise
    _fsync_dir(target.parent)


def _unlink_quietly(p: Path) -> None:
    try:
        p.unlink()
    except OSError:
        pass


def write_text_atomic(path, text: str, option: str = "output", error=ConfigError) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_output`."""
    with atomic_output(path, option, error) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
    return Path(path)


def write_points(path, points, *, scale_m: float = 0.001, epsg: int | None = None,
                 wkt: str | None = None, classification=None,
                 chunk_points: int = LAS_CHUNK_POINTS) -> Path:
    """Write an (N, 3) array as LAS/LAZ (laspy; point format 0, ``scale_m`` quantum, CRS
    from ``epsg`` or ``wkt`` if given, optional per-point ``classification``) or as PLY,
    PCD, XYZ, PTS (open3d), by extension.  Coordinates are written as given (file units).
    Written through :func:`atomic_output`, so a failed write leaves nothing behind."""
    p = Path(path)
    ext = p.suffix.lower()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConfigError(f"points must be (N, 3), got shape {pts.shape}")
    if ext not in LAS_EXTS and ext not in OPEN3D_EXTS:
        raise ConfigError(f"cannot write points as {ext!r}; use .las, .laz, .ply, .pcd, .xyz or .pts")
    # open3d picks the writer by extension, so the temporary name keeps it
    with atomic_output(p, "the point file") as tmp:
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
        else:
            o3d = import_open3d()
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                ok = o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=ext in (".xyz", ".pts"))
            if not ok:
                raise PointCloudReadError(f"open3d could not write {p}")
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
    with atomic_output(p, "the point file") as tmp:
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
    return p
