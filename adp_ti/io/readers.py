"""Point-cloud readers: header checks before any allocation, then the points.

* PLY / PCD / XYZ / PTS: headers are parsed here and checked against the file size.
  ASCII data is parsed here too (``numpy.loadtxt``), with every row checked against the
  header: open3d's ASCII readers return shifted or garbage rows (PLY, PTS, PCD) or drop
  rows (XYZ) on a malformed row and only log it.  Binary PLY / PCD go through open3d.
* LAS / LAZ through laspy in chunks, with the header's scales, offsets and record size
  checked first and the units from the CRS records (:mod:`adp_ti.io.units`).

The reader of a file is chosen by its extension from :data:`READERS` (extension ->
:class:`PointReader`); a new format is one function plus one
``@register_reader(".ext", "fmt")`` line (the extension then passes
:func:`~adp_ti.io.common.check_source` too).
"""

from __future__ import annotations

import dataclasses
import io
import math
import re
import struct
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import ConfigError, DegenerateInput, DependencyError, InputTooLarge, PointCloudReadError
from .common import (
    CHUNK_POINTS,
    GROUND_CLASS,
    LAS_EXTS,
    NOISE_CLASSES,
    OPEN3D_EXTS,
    POINT_EXTS,
    check_point_budget,
    check_source,
    import_laspy,
    import_open3d,
    memory_budget_bytes,
)
from .options import IngestOptions
from ..registry import Registry
from .units import horizontal_wkt, las_units, parse_units


@dataclass
class LoadReport:
    """What :func:`load_points` read, converted and dropped.

    Counts are in points.  ``points_kept`` rows came back; ``points_in_file`` is the
    count the file declares (or holds, for headerless text).  Scales convert file units
    to metres (``x_m = x_file * scale_xy_m``).
    """

    path: str = ""
    format: str = ""
    points_in_file: int = 0
    points_kept: int = 0
    dropped_nonfinite: int = 0
    dropped_noise_class: int = 0
    dropped_by_class: int = 0
    dropped_outliers: int = 0
    removed_by_voxel: int = 0
    units_xy: str = "metre"
    units_z: str = "metre"
    scale_xy_m: float = 1.0
    scale_z_m: float = 1.0
    units_source: str = "assumed"
    crs: str | None = None
    crs_wkt: str | None = None  # the horizontal CRS as WKT (Terrain.crs_wkt); not in as_dict
    class_counts: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    read_s: float = 0.0

    @property
    def dropped_total(self) -> int:
        return (self.dropped_nonfinite + self.dropped_noise_class + self.dropped_by_class
                + self.dropped_outliers + self.removed_by_voxel)

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("crs_wkt")  # kept once, on the Terrain
        d["class_counts"] = {str(k): int(v) for k, v in self.class_counts.items()}
        d["dropped_total"] = self.dropped_total
        return d

    def summary_lines(self) -> list[str]:
        lines = [f"read      {self.path} ({self.format}, {self.points_in_file:,} points in file, "
                 f"{self.read_s:.2f} s)"]
        crs = f", CRS {self.crs!r}" if self.crs else ""
        lines.append(f"units     x/y {self.units_xy} (x{self.scale_xy_m:g} to m), z {self.units_z} "
                     f"(x{self.scale_z_m:g}); {units_origin(self.units_source)}{crs}")
        why = [(self.dropped_nonfinite, "non-finite"), (self.dropped_noise_class, "noise class 7/18"),
               (self.dropped_by_class, "class filter"), (self.dropped_outliers, "statistical outliers"),
               (self.removed_by_voxel, "merged by voxel downsampling")]
        lines.append("dropped   " + ", ".join(f"{n:,} {w}" for n, w in why))
        lines.append(f"kept      {self.points_kept:,} points")
        for note in self.notes:
            lines.append(f"note      {note}")
        return lines
_PLY_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2,
              "ushort": 2, "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4,
              "float": 4, "float32": 4, "double": 8, "float64": 8}


def _check_ply(p: Path) -> tuple[int, dict]:
    """Parse a PLY header; check the declared vertex count against the file size.
    Returns the declared vertex count and the header facts the ASCII parser needs."""
    size = p.stat().st_size
    with open(p, "rb") as fh:
        head = fh.read(min(size, 1 << 16))
    if not head.startswith(b"ply"):
        raise PointCloudReadError(f"{p} is not a PLY file (no 'ply' magic at the start)")
    end = head.find(b"end_header")
    if end < 0:
        raise PointCloudReadError(f"{p}: PLY header has no 'end_header' (truncated or corrupted)")
    nl = head.find(b"\n", end)
    if nl < 0:
        raise PointCloudReadError(f"{p}: PLY header is truncated after 'end_header'")
    header_len = nl + 1
    fmt = None
    elements: list[list] = []  # [name, count, row_bytes or None (list property), n_props, names]
    for raw in head[:end].decode("ascii", "replace").splitlines():
        tok = raw.split()
        if not tok:
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) >= 3:
            try:
                elements.append([tok[1], int(tok[2]), 0, 0, []])
            except ValueError:
                raise PointCloudReadError(f"{p}: bad PLY element line {raw!r}") from None
        elif tok[0] == "property" and elements:
            if len(tok) >= 2 and tok[1] == "list":
                elements[-1][2] = None
            elif len(tok) >= 3 and elements[-1][2] is not None:
                if tok[1] not in _PLY_SIZES:
                    raise PointCloudReadError(f"{p}: unknown PLY property type {tok[1]!r}")
                elements[-1][2] += _PLY_SIZES[tok[1]]
            elements[-1][3] += 1
            elements[-1][4].append(tok[-1] if len(tok) >= 3 else "?")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise PointCloudReadError(f"{p}: PLY header has no valid 'format' line")
    vert = [e for e in elements if e[0] == "vertex"]
    if not vert:
        raise PointCloudReadError(f"{p}: PLY file has no 'vertex' element")
    n = vert[0][1]
    vi = next(k for k, e in enumerate(elements) if e[0] == "vertex")
    info = {"format": fmt, "header_len": header_len, "props": vert[0][4],
            "list_props": vert[0][2] is None,
            "skip_rows": sum(e[1] for e in elements[:vi]),
            "rows_total": sum(e[1] for e in elements)}
    if n < 0:
        raise PointCloudReadError(f"{p}: PLY declares a negative vertex count")
    data = size - header_len
    if fmt == "ascii":
        # every row holds at least one character and one separator per property
        need = n * 2 * max(1, vert[0][3])
    else:
        need = 0
        for name, count, row, _, _ in elements:
            if row is None:  # list properties: variable size; count what precedes them
                break
            need += count * row
    if need > data:
        raise PointCloudReadError(
            f"{p}: PLY header declares {n:,} vertices ({need:,} bytes of data) but the file holds "
            f"only {data:,} bytes after the header: the file is truncated or corrupted"
        )
    return n, info


def _check_pcd(p: Path) -> tuple[int, dict]:
    """Parse a PCD header; check POINTS x row size against the file size.  Returns the
    declared point count and the header facts the ASCII parser needs."""
    size = p.stat().st_size
    with open(p, "rb") as fh:
        head = fh.read(min(size, 1 << 16))
    fields: dict[str, list[str]] = {}
    pos = 0
    header_len = None
    while pos < len(head):
        nl = head.find(b"\n", pos)
        if nl < 0:
            break
        line = head[pos:nl].decode("ascii", "replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        fields[tok[0].upper()] = tok[1:]
        if tok[0].upper() == "DATA":
            header_len = pos
            break
    if header_len is None or "DATA" not in fields:
        raise PointCloudReadError(f"{p}: no PCD header with a DATA line (truncated, corrupted or not PCD)")
    try:
        sizes = [int(s) for s in fields.get("SIZE", [])]
        counts = [int(c) for c in fields.get("COUNT", ["1"] * len(sizes))]
        wh = None
        if "WIDTH" in fields:
            wh = (int(fields["WIDTH"][0]), int(fields.get("HEIGHT", ["1"])[0]))
        if "POINTS" in fields:
            n = int(fields["POINTS"][0])
        else:
            n = wh[0] * wh[1]
    except (ValueError, IndexError, KeyError, TypeError):
        raise PointCloudReadError(f"{p}: malformed PCD header (SIZE/COUNT/POINTS)") from None
    if wh is not None and wh[0] * wh[1] != n:  # PCD v0.7: POINTS = WIDTH x HEIGHT
        raise PointCloudReadError(f"{p}: PCD header declares WIDTH {wh[0]:,} x HEIGHT {wh[1]:,} = "
                                  f"{wh[0] * wh[1]:,} points but POINTS {n:,} (corrupted); fix the header")
    if n < 0 or not sizes or len(sizes) != len(counts):
        raise PointCloudReadError(f"{p}: malformed PCD header (SIZE/COUNT/POINTS)")
    row = sum(s * c for s, c in zip(sizes, counts))
    mode = (fields["DATA"] or ["?"])[0].lower()
    data = size - header_len
    if mode == "binary":
        need = n * row
    elif mode == "binary_compressed":
        if data < 8:
            raise PointCloudReadError(f"{p}: compressed PCD without its size fields (truncated)")
        with open(p, "rb") as fh:
            fh.seek(header_len)
            comp, uncomp = struct.unpack("<II", fh.read(8))
        if uncomp != n * row:
            raise PointCloudReadError(f"{p}: compressed PCD declares {uncomp:,} bytes but "
                                      f"{n:,} points x {row} bytes = {n * row:,} (corrupted)")
        need = 8 + comp
    elif mode == "ascii":
        need = n * 2 * max(1, sum(counts))
    else:
        raise PointCloudReadError(f"{p}: unknown PCD DATA mode {mode!r}")
    if need > data:
        raise PointCloudReadError(
            f"{p}: PCD header declares {n:,} points ({need:,} bytes of data) but the file holds "
            f"only {data:,} bytes after the header: the file is truncated or corrupted"
        )
    return n, {"format": mode, "header_len": header_len, "fields": fields.get("FIELDS", []),
               "counts": counts}


def _text_point_bound(p: Path, fmt: str) -> int:
    """Upper bound on the points of an XYZ/PTS text file (each row >= 6 bytes: 'x y z\\n').
    For PTS, check the leading count line against the size."""
    size = p.stat().st_size
    if fmt == "pts":
        with open(p, "rb") as fh:
            first = fh.readline(256).strip()
        if re.fullmatch(rb"\d+", first):
            n = int(first)
            if n * 6 > size:
                raise PointCloudReadError(
                    f"{p}: PTS declares {n:,} points but the file has only {size:,} bytes "
                    "(truncated or corrupted)")
            return n
    return size // 6 + 1

def _read_point_file(p: Path, fmt: str, budget: int, report: LoadReport) -> np.ndarray:
    """PLY / PCD / XYZ / PTS to (N, 3) float64: header checks, then our ASCII parser or
    open3d for binary data, with the row count checked against the header."""
    info: dict = {}
    if fmt == "ply":
        declared, info = _check_ply(p)
        text = info["format"] == "ascii"
    elif fmt == "pcd":
        declared, info = _check_pcd(p)
        text = info["format"] == "ascii"
    else:
        declared, text = None, True
    bound = declared if declared is not None else _text_point_bound(p, fmt)
    check_point_budget(bound, budget, str(p))
    if text and not (fmt == "ply" and info.get("list_props")):
        size = p.stat().st_size
        if 2 * size > budget:  # the text is read whole: its bytes and the decoded string
            raise InputTooLarge(
                f"{p} holds {size / 1024**2:,.0f} MiB of text (about {2 * size / 1024**2:,.0f} MiB "
                f"to read), over the memory budget of {budget / 1024**2:,.0f} MiB; convert it to "
                "LAS/LAZ (read in chunks) or raise the budget (memory_budget_bytes= / "
                "ADP_TI_MEMORY_BUDGET_MB)")
        pts = _read_text_points(p, fmt, declared, info)
    else:
        pts = _read_binary_open3d(p, fmt, declared)
    report.points_in_file = int(declared if declared is not None else pts.shape[0])
    return pts


def _read_binary_open3d(p: Path, fmt: str, declared: int | None) -> np.ndarray:
    o3d = import_open3d()
    try:
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            pcd = o3d.io.read_point_cloud(str(p), format=fmt, remove_nan_points=False,
                                          remove_infinite_points=False, print_progress=False)
    except Exception as exc:  # open3d raises RuntimeError on some malformed files
        raise PointCloudReadError(f"open3d cannot read {p}: {exc}") from None
    pts = np.asarray(pcd.points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] == 0:
        # open3d reports unreadable files by returning an empty cloud (and a log line)
        raise PointCloudReadError(
            f"open3d read no points from {p}: the file is empty, truncated, corrupted or not a "
            f"valid {fmt.upper()} file")
    pts = np.array(pts, dtype=np.float64, order="C", copy=True)
    if declared is not None and pts.shape[0] != declared:
        raise PointCloudReadError(
            f"{p}: the header declares {declared:,} points but {pts.shape[0]:,} were read: "
            "the file is truncated or corrupted")
    return pts


def _text_layout(p: Path, fmt: str, declared: int | None, info: dict):
    """(header bytes, rows to skip, expected columns or None, minimum columns, x/y/z
    column indices, declared rows or None) of an ASCII point file."""
    if fmt == "ply":
        props = info["props"]
        missing = [a for a in "xyz" if a not in props]
        if missing:
            raise PointCloudReadError(f"{p}: the PLY vertex element has no {'/'.join(missing)} "
                                      f"property (it has {', '.join(props) or 'none'})")
        return info["header_len"], info["skip_rows"], len(props), len(props), \
            [props.index(a) for a in "xyz"], declared
    if fmt == "pcd":
        names, counts = info["fields"], info["counts"]
        if len(names) != len(counts) or any(a not in names for a in "xyz"):
            raise PointCloudReadError(f"{p}: the PCD header has no x, y, z FIELDS matching its "
                                      f"COUNT line (FIELDS {' '.join(names)})")
        offs = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
        ncol = int(sum(counts))
        return info["header_len"], 0, ncol, ncol, [int(offs[names.index(a)]) for a in "xyz"], declared
    # XYZ: rows of x y z [more]; PTS: an optional count line, rows of x y z [i] [r g b]
    header, n = 0, None
    if fmt == "pts":
        with open(p, "rb") as fh:
            first = fh.readline(256)
        if re.fullmatch(rb"\d+", first.strip()):
            header, n = len(first), int(first.strip())
    return header, 0, None, 3, [0, 1, 2], n


def _read_text_points(p: Path, fmt: str, declared: int | None, info: dict) -> np.ndarray:
    """Parse ASCII point rows with ``numpy.loadtxt``; every row must hold the header's
    number of values (PLY, PCD) or the same number, at least 3 (XYZ, PTS), and the row
    count must match the header.  A bad row raises PointCloudReadError naming its line."""
    header_len, skip, ncol, min_col, xyz, n = _text_layout(p, fmt, declared, info)
    with open(p, "rb") as fh:
        fh.seek(header_len)
        raw = fh.read()
    text = raw.decode("ascii", errors="replace")
    del raw
    tail = text.rstrip(" \t")
    if tail and not tail.endswith(("\n", "\r")):
        # a complete text file ends its last row with a line end; without one the file
        # was cut, maybe inside a number ("12.5" read as "12.")
        last = tail[tail.rfind("\n") + 1:]
        raise PointCloudReadError(
            f"{p}: the last row ({last[-60:]!r}) has no line end: the file is truncated "
            "(cut inside a row, maybe inside a number); if it is complete, end it with a newline")
    header_lines = 0
    if header_len:
        with open(p, "rb") as fh:
            header_lines = fh.read(header_len).count(b"\n")
    max_rows = n if fmt == "ply" else None  # PLY: other elements (faces) may follow
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            arr = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2, skiprows=skip,
                             max_rows=max_rows, comments="#")
        except ValueError:
            arr = None
    if arr is None or (arr.size and (arr.shape[1] < min_col or (ncol is not None and arr.shape[1] != ncol))):
        line_no, row, why = _first_bad_row(text, skip, ncol, min_col, max_rows)
        raise PointCloudReadError(
            f"{p}: malformed {fmt.upper()} data at line {header_lines + line_no}: {why} "
            f"({row[:60]!r}); the file is corrupted or was not written as {fmt.upper()}")
    rows = arr.shape[0] if arr.size else 0
    if rows == 0:
        raise PointCloudReadError(f"{p} holds no point rows: the file is empty, truncated or not "
                                  f"a valid {fmt.upper()} file")
    if n is not None and rows != n:
        raise PointCloudReadError(
            f"{p}: the header declares {n:,} points but the file holds {rows:,} rows: "
            + ("truncated or corrupted" if rows < n else "corrupted (extra rows)"))
    if fmt == "ply":  # rows beyond the header's elements (vertices, faces, ...)
        total = info["rows_total"]
        if text.count("\n") != total:  # blank lines, or a row count that differs
            lines = sum(1 for line in text.splitlines() if line.split("#", 1)[0].strip())
            if lines != total:
                raise PointCloudReadError(
                    f"{p}: the PLY header declares {total:,} data rows ({n:,} vertices"
                    + (" and other elements" if total != n else "") + f") but the file holds "
                    f"{lines:,}: " + ("truncated or corrupted" if lines < total else
                                      "corrupted (extra rows; is the vertex count too small?)"))
    return np.ascontiguousarray(arr[:, xyz])


def _first_bad_row(text: str, skip: int, ncol: int | None, min_col: int, max_rows):
    """(1-based line number within the data, the row, what is wrong) of the first row
    that is not ``ncol`` numbers (or at least ``min_col`` numbers, all rows alike)."""
    seen = 0
    width = ncol
    for k, line in enumerate(text.split("\n"), start=1):
        if k <= skip:
            continue
        body = line.split("#", 1)[0]
        tok = body.split()
        if not tok:
            continue
        if max_rows is not None and seen >= max_rows:
            break
        seen += 1
        for t in tok:
            try:
                float(t)
            except ValueError:
                return k, line, f"{t[:20]!r} is not a number"
        if width is None:
            if len(tok) < min_col:
                return k, line, f"{len(tok)} values, at least {min_col} (x y z) needed"
            width = len(tok)
        elif len(tok) != width:
            return k, line, f"{len(tok)} values where the {'header declares' if ncol else 'rows before hold'} {width}"
    return 0, "", "unparsable rows"


#: Size of the public header block of LAS 1.<minor> (the smallest a file may declare).
_LAS_HEADER_SIZES = {0: 227, 1: 227, 2: 227, 3: 235, 4: 375, 5: 393}
#: Bytes of a point record of each LAS point data format (without extra bytes).
_LAS_RECORD_SIZES = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}
_VLR_HEADER = 54  # reserved, user id, record id, record length (u16), description
_EVLR_HEADER = 60  # the same with a u64 record length


@dataclass(frozen=True)
class LasHeaderFacts:
    """What :func:`check_las_header` read from a LAS/LAZ public header block."""

    version: tuple
    point_format: int
    compressed: bool
    record_size: int
    point_count: int
    offset_to_points: int
    n_vlrs: int
    n_evlrs: int


def _walk_records(fh, pos: int, n: int, header: int, length_fmt: str, limit: int):
    """Step over ``n`` (extended) variable-length records from byte ``pos``, each a
    ``header``-byte header whose record length (``length_fmt``) sits at byte 20; the index
    of the first record that runs past byte ``limit`` (or is cut short), None when all
    fit.  One read of ``header`` bytes a record: a corrupt count cannot grow memory."""
    for k in range(n):
        fh.seek(pos)
        vh = fh.read(header)
        if len(vh) != header:
            return k
        pos += header + struct.unpack_from(length_fmt, vh, 20)[0]
        if pos > limit:
            return k
    return None


def check_las_header(p: Path) -> LasHeaderFacts:
    """Validate a LAS/LAZ file's header block against the file size before laspy sees it.

    laspy trusts the header: it loops over the declared number of VLRs (up to 2^32) and
    EVLRs whether or not the file holds them, so a corrupted count hangs while memory
    grows.  Here every field that sizes a read is checked with bounded reads (the VLR
    chain is walked record by record, each read at most 60 bytes): the signature, the
    version, the header size, the offset to the point data, every VLR inside the space
    before the points, the point format and record size, the points (uncompressed)
    or the LAZ chunk table offset (compressed) inside the file, and the EVLRs (1.4+).
    Raises PointCloudReadError naming the field."""
    size = p.stat().st_size
    bad = f"{p}: not a valid LAS/LAZ file"
    with open(p, "rb") as fh:
        head = fh.read(400)
        if len(head) < 4 or head[:4] != b"LASF":
            raise PointCloudReadError(f"{bad} (no 'LASF' signature at the start)")
        if len(head) < 227:
            raise PointCloudReadError(f"{bad}: {size:,} bytes, shorter than a LAS header block "
                                      "(227 bytes): truncated")
        major, minor = head[24], head[25]
        if major != 1 or minor not in _LAS_HEADER_SIZES:
            raise PointCloudReadError(f"{bad}: the header declares LAS version {major}.{minor}; "
                                      "versions 1.0 to 1.5 exist (the header is corrupted)")
        header_size, offset, n_vlrs, fmt_id, rec = struct.unpack_from("<HIIBH", head, 94)
        legacy_count = struct.unpack_from("<I", head, 107)[0]
        need_header = _LAS_HEADER_SIZES[minor]
        if not need_header <= header_size <= size:
            raise PointCloudReadError(
                f"{bad}: the header size is {header_size:,} bytes; LAS 1.{minor} needs at least "
                f"{need_header} and the file has {size:,} (the header is corrupted)")
        if len(head) < need_header:
            raise PointCloudReadError(f"{bad}: the file ends inside its header block (truncated)")
        if not header_size <= offset <= size:
            raise PointCloudReadError(
                f"{bad}: the offset to the point data is {offset:,}; it must lie between the "
                f"header ({header_size:,} bytes) and the end of the file ({size:,} bytes) "
                "(truncated or corrupted)")
        room = offset - header_size
        if n_vlrs * _VLR_HEADER > room:
            raise PointCloudReadError(
                f"{bad}: the header declares {n_vlrs:,} variable-length records (at least "
                f"{n_vlrs * _VLR_HEADER:,} bytes) but only {room:,} bytes lie between the header "
                "and the points (the header is corrupted)")
        k = _walk_records(fh, header_size, n_vlrs, _VLR_HEADER, "<H", offset)
        if k is not None:
            raise PointCloudReadError(
                f"{bad}: variable-length record {k + 1} of {n_vlrs} runs past the start of "
                f"the point data (byte {offset:,}): truncated or corrupted")
        compressed = bool(fmt_id & 0x80) and not fmt_id & 0x40
        base = fmt_id & 0x3F
        if base not in _LAS_RECORD_SIZES:
            raise PointCloudReadError(f"{bad}: unknown point data format {base} (LAS has 0 to "
                                      "10; the header is corrupted)")
        if rec < _LAS_RECORD_SIZES[base]:
            raise PointCloudReadError(
                f"{bad}: point records of {rec} bytes are shorter than point format {base}'s "
                f"{_LAS_RECORD_SIZES[base]} bytes (the header is corrupted)")
        count, n_evlrs = legacy_count, 0
        if minor >= 4:
            evlr_start, n_evlrs, count = struct.unpack_from("<QIQ", head, 235)
            if count == 0:  # writers may fill only the legacy field
                count = legacy_count
            if n_evlrs:
                if not (offset <= evlr_start and evlr_start + n_evlrs * _EVLR_HEADER <= size):
                    raise PointCloudReadError(
                        f"{bad}: the header declares {n_evlrs:,} extended variable-length records "
                        f"from byte {evlr_start:,} but the file has {size:,} bytes (truncated or "
                        "corrupted)")
                k = _walk_records(fh, evlr_start, n_evlrs, _EVLR_HEADER, "<Q", size)
                if k is not None:
                    raise PointCloudReadError(
                        f"{bad}: extended variable-length record {k + 1} of {n_evlrs} runs "
                        f"past the end of the file ({size:,} bytes): truncated or corrupted")
        if compressed:
            fh.seek(offset)
            raw = fh.read(8)
            table = struct.unpack("<q", raw)[0] if len(raw) == 8 else None
            if table is None or (table != -1 and not offset + 8 <= table <= size - 8):
                raise PointCloudReadError(
                    f"{bad}: the LAZ chunk table offset {table if table is not None else '(missing)'} "
                    f"lies outside the file ({size:,} bytes): truncated or corrupted")
            if table != -1:
                fh.seek(table)
                _, n_chunks = struct.unpack("<II", fh.read(8))
                if n_chunks > max(1, count) or n_chunks > size:
                    raise PointCloudReadError(
                        f"{bad}: the LAZ chunk table declares {n_chunks:,} chunks for {count:,} "
                        f"points in {size:,} bytes (corrupted)")
        elif offset + count * rec > size:
            raise PointCloudReadError(
                f"{p}: the LAS header declares {count:,} points of {rec} bytes "
                f"({offset + count * rec:,} bytes with the header) but the file has {size:,} "
                "bytes: truncated or corrupted")
    return LasHeaderFacts((major, minor), base, compressed, rec, count, offset, n_vlrs, n_evlrs)


class LasSource:
    """A LAS/LAZ file with its header checked, units resolved and class filter set up.

    :meth:`chunks` yields the kept points in metres, ``(m, 3)`` float64 per chunk of
    ``chunk_points`` records; each call re-opens the file, so the streamed ingestion can
    read it twice.  The first full pass (``count=True``) fills the report's class
    counts and drops and the exact bounds of the kept points."""

    def __init__(self, p: Path, fmt: str, opts: IngestOptions, report: LoadReport):
        self.p, self.fmt, self.opts, self.report = p, fmt, opts, report
        laspy = import_laspy()
        size = p.stat().st_size
        check_las_header(p)  # before laspy, which trusts the header's counts
        try:
            reader = laspy.open(str(p))
        except Exception as exc:
            raise PointCloudReadError(f"cannot read {p} as {fmt.upper()}: {exc}") from None
        with reader:
            h = reader.header
            self.n = n = int(h.point_count)
            report.points_in_file = n
            report.format = f"{fmt} {h.version}, point format {h.point_format.id}"
            if n <= 0:
                raise DegenerateInput(f"{p} declares no points")
            if not h.are_points_compressed:
                need = int(h.offset_to_point_data) + n * int(h.point_format.size)
                if need > size:
                    raise PointCloudReadError(
                        f"{p}: the LAS header declares {n:,} points of {h.point_format.size} bytes "
                        f"({need:,} bytes with the header) but the file has {size:,} bytes: "
                        "truncated or corrupted")
            self.scales = tuple(float(v) for v in h.scales)
            self.offsets = tuple(float(v) for v in h.offsets)
            _check_las_transform(p, self.scales, self.offsets)
            self.header_bounds = (tuple(float(v) for v in h.mins), tuple(float(v) for v in h.maxs))
            units, z_units = opts.units, opts.z_units
            if units is not None:
                name, f_xy = parse_units(units)
                report.units_xy, report.scale_xy_m, report.units_source = name, f_xy, "override (units=)"
                name_z, f_z = parse_units(z_units) if z_units is not None else (name, f_xy)
                report.units_z, report.scale_z_m = name_z, f_z
                try:
                    c = h.parse_crs()
                    report.crs = c.name if c is not None else None
                    report.crs_wkt = horizontal_wkt(c) if c is not None else None
                except Exception:
                    pass
            else:
                f_xy, f_z = las_units(h, report)
                if z_units is not None:
                    report.units_z, f_z = parse_units(z_units)
                    report.scale_z_m = f_z
        self.f_xy, self.f_z = f_xy, f_z
        classes = opts.classes
        if opts.ground_only:
            classes = (GROUND_CLASS,) if classes is None else tuple(set(classes) & {GROUND_CLASS})
        self.keep_set = None if classes is None else np.unique(np.asarray(list(classes), dtype=np.int64))
        self.kept = 0
        self.lo = np.full(3, np.inf)
        self.hi = np.full(3, -np.inf)

    def chunks(self, count: bool = True, progress=None, points: bool = True):
        """Yield the kept points chunk by chunk ((m, 3) float64 metres); ``count`` also
        gathers the bounds, class counts and drops; ``points=False`` (with ``count``)
        yields None per chunk, skipping the conversion to metres (a bounds-only pass)."""
        laspy = import_laspy()
        p, n, report = self.p, self.n, self.report
        sx, sy, sz = self.scales
        ox, oy, oz = self.offsets
        f_xy, f_z = self.f_xy, self.f_z
        seen = 0
        class_hist = np.zeros(256, dtype=np.int64)
        try:
            with laspy.open(str(p)) as reader:
                for chunk in reader.chunk_iterator(int(self.opts.chunk_points)):
                    m = len(chunk)
                    if seen + m > n:
                        raise PointCloudReadError(f"{p} holds more points than its header declares")
                    seen += m
                    if progress is not None:
                        progress.update(m)
                    cls = np.asarray(chunk.classification, dtype=np.int64)
                    mask = None
                    if count:
                        class_hist += np.bincount(cls, minlength=256)[:256]
                    if self.opts.drop_noise:
                        noise = np.isin(cls, NOISE_CLASSES)
                        k = int(noise.sum())
                        if k:
                            if count:
                                report.dropped_noise_class += k
                            mask = ~noise
                    if self.keep_set is not None:
                        sel = np.isin(cls, self.keep_set)
                        if count:
                            report.dropped_by_class += int(((mask & ~sel) if mask is not None else ~sel).sum())
                        mask = sel if mask is None else (mask & sel)
                    X, Y, Z = chunk.X, chunk.Y, chunk.Z
                    if mask is not None and not mask.all():
                        X, Y, Z = X[mask], Y[mask], Z[mask]
                    k = len(X)
                    scaled_ok = sx > 0 and sy > 0 and sz > 0 and f_xy > 0 and f_z > 0
                    if count and not points and scaled_ok:
                        dst = None
                    else:
                        dst = np.empty((k, 3), dtype=np.float64)
                    if dst is not None:
                        np.multiply(X, sx * f_xy, out=dst[:, 0])
                        dst[:, 0] += ox * f_xy
                        np.multiply(Y, sy * f_xy, out=dst[:, 1])
                        dst[:, 1] += oy * f_xy
                        np.multiply(Z, sz * f_z, out=dst[:, 2])
                        dst[:, 2] += oz * f_z
                    if count and k:
                        self.kept += k
                        if scaled_ok:
                            # the extremes of the integers, scaled as above: the same
                            # floats as the extremes of dst (x * s + o is monotonic in x),
                            # a contiguous int32 reduction instead of a strided float one
                            for c, (Q, s, o) in enumerate(((X, sx * f_xy, ox * f_xy),
                                                           (Y, sy * f_xy, oy * f_xy),
                                                           (Z, sz * f_z, oz * f_z))):
                                q = np.asarray(Q)
                                lo_c = np.float64(q.min()) * s + o
                                hi_c = np.float64(q.max()) * s + o
                                if lo_c < self.lo[c]:
                                    self.lo[c] = lo_c
                                if hi_c > self.hi[c]:
                                    self.hi[c] = hi_c
                        else:
                            np.minimum(self.lo, dst.min(axis=0), out=self.lo)
                            np.maximum(self.hi, dst.max(axis=0), out=self.hi)
                    yield dst
        except (PointCloudReadError, DegenerateInput):
            raise
        except GeneratorExit:
            raise
        except Exception as exc:
            name = type(exc).__name__
            if "Laz" in name or "lazrs" in str(exc).lower() or "laszip" in str(exc).lower():
                if "backend" in str(exc).lower():
                    raise DependencyError(f"no LAZ backend to decompress {p}: "
                                          "`pip install 'laspy[lazrs]'`") from None
            raise PointCloudReadError(f"cannot read the points of {p} ({name}: {exc}): "
                                      "truncated or corrupted") from None
        if seen < n:
            raise PointCloudReadError(f"{p}: the header declares {n:,} points but only {seen:,} "
                                      "could be read: truncated or corrupted")
        if count:
            report.class_counts = {int(c): int(v) for c, v in enumerate(class_hist) if v}
            self._note_header_bounds()

    def _note_header_bounds(self):
        """A note when the points fall outside the header's bounding box (a stale or
        hand-edited header); the points are what counts."""
        if not self.kept:
            return
        (x0, y0, z0), (x1, y1, z1) = self.header_bounds
        f = np.array([self.f_xy, self.f_xy, self.f_z])
        tol = np.array(self.scales) * f + 1e-9 * np.maximum(np.abs(self.lo), np.abs(self.hi))
        hlo, hhi = np.array([x0, y0, z0]) * f, np.array([x1, y1, z1]) * f
        if np.any(self.lo < hlo - tol) or np.any(self.hi > hhi + tol):
            self.report.notes.append(
                "the points fall outside the bounding box in the LAS header (a stale header); "
                "the points are used as they are")


def _check_las_transform(p: Path, scales, offsets):
    """Scale factors must be finite and > 0, offsets finite: a scale of 0 turns every
    coordinate into the offset (all points on one spot), NaN or inf into nonsense."""
    for axis, s, o in zip("xyz", scales, offsets):
        if not (math.isfinite(s) and s > 0):
            raise PointCloudReadError(
                f"{p}: the LAS header's {axis} scale factor is {s!r}; it must be a finite number "
                f"> 0 (typically 0.01 or 0.001), or every {axis} becomes {'the offset' if s == 0 else 'nonsense'}: "
                "the header is corrupted; rewrite the file with a valid scale (e.g. `pdal translate` "
                "or laspy)")
        if not math.isfinite(o):
            raise PointCloudReadError(f"{p}: the LAS header's {axis} offset is {o!r}; it must be "
                                      "finite: the header is corrupted")


def _read_las(p: Path, fmt: str, opts: IngestOptions, budget: int, report: LoadReport) -> np.ndarray:
    src = LasSource(p, fmt, opts, report)
    check_point_budget(src.n, budget, str(p))
    out = np.empty((src.n, 3), dtype=np.float64)
    pos = 0
    for blk in src.chunks(count=True):
        k = blk.shape[0]
        out[pos:pos + k] = blk
        pos += k
    if pos < src.n:
        out.resize((pos, 3), refcheck=False)
    return out


@dataclass(frozen=True)
class PointReader:
    """One point-cloud format's reader.

    Attributes:
        format: the format's short name (``ply``, ``las``, ...; ``LoadReport.format``).
        read: ``read(path, format, options, budget_bytes, report) -> (N, 3) float64``
            points in metres (an :class:`IngestOptions`, the memory budget in bytes, the
            :class:`LoadReport` to fill: at least ``points_in_file``).
        classified: the reader applies the classification filters (``ground_only``,
            ``classes``, ``drop_noise``) and the file's units itself (LAS / LAZ); for the
            others :func:`load_points` refuses the filters and applies ``units=``.
    """

    format: str
    read: Callable
    classified: bool = False


#: extension (lower case, with the dot) -> :class:`PointReader`
READERS: Registry = Registry("point-cloud reader")


def register_reader(ext: str, fmt: str, *, classified: bool = False):
    """Decorator: register ``read`` (see :class:`PointReader`) for files ending in
    ``ext`` (``".ply"``); the extension is then a point cloud everywhere
    (:data:`~adp_ti.io.common.POINT_EXTS`)."""
    if not (isinstance(ext, str) and ext.startswith(".") and ext == ext.lower() and len(ext) > 1):
        raise ConfigError(f"a reader's extension must be lower case with its dot ('.ply'), got {ext!r}")

    def add(read):
        READERS.register(ext, PointReader(fmt, read, classified))
        POINT_EXTS[ext] = fmt
        return read

    return add


def unregister_reader(ext: str) -> PointReader:
    """Remove the reader of ``ext`` (the extension is no longer a point cloud)."""
    reader = READERS.unregister(ext)
    POINT_EXTS.pop(ext, None)
    return reader


def _read_plain(p: Path, fmt: str, opts: IngestOptions, budget: int, report: LoadReport) -> np.ndarray:
    return _read_point_file(p, fmt, budget, report)


for _ext, _fmt in OPEN3D_EXTS.items():
    register_reader(_ext, _fmt)(_read_plain)
for _ext, _fmt in LAS_EXTS.items():
    register_reader(_ext, _fmt, classified=True)(_read_las)
del _ext, _fmt


def load_points(path, options: IngestOptions | None = None, *, return_report: bool = False, **kw):
    """Read a point cloud into an (N, 3) float64 array of x, y, z in metres.

    Formats by extension: ``.ply .pcd .xyz .pts`` (headers and ASCII rows parsed here,
    binary PLY/PCD through open3d) and ``.las .laz`` through laspy (read in chunks of
    ``chunk_points``; LAZ needs the lazrs backend).

    Options come as an :class:`~adp_ti.io.options.IngestOptions` and/or as its field
    names (keywords override the dataclass).  The ones used here:

    * ``units`` / ``z_units``: file units ('m', 'ft', 'us-ft', ... or metres per unit),
      overriding the file.  Without them, LAS units come from the CRS records (feet
      become metres, a geographic CRS is refused); other formats are metres.
    * ``ground_only`` (LAS class 2 only), ``classes`` (keep these LAS classes),
      ``drop_noise`` (drop classes 7 and 18).
    * ``remove_outliers`` (open3d statistical outlier removal with
      ``outlier_neighbors`` / ``outlier_std_ratio``), ``voxel_m`` (voxel downsampling).
    * ``memory_budget`` (bytes; declared counts are checked before allocating),
      ``min_points``, ``chunk_points``.

    Returns:
        points, or ``(points, report)`` with ``return_report=True``.  Rows with a NaN or
        infinite coordinate are dropped and counted in ``report.dropped_nonfinite``.

    Raises:
        PointCloudReadError: missing, directory, unknown extension, empty, truncated or
            corrupted file, a malformed ASCII row, a LAS header with a zero or
            non-finite scale or offset.
        DegenerateInput: all points non-finite, fewer than ``min_points``, degree CRS.
        InputTooLarge: the declared point count exceeds the memory budget.
        DependencyError: the reader library is missing.
        ConfigError: an unknown or invalid option.
    """
    opts = IngestOptions.from_kwargs(options, **kw)
    t0 = time.perf_counter()
    p, ext = check_source(path)
    if ext not in READERS:
        raise PointCloudReadError(f"{p} is not a point cloud ({ext}); point clouds are "
                                  f"{', '.join(sorted(READERS))}")
    reader = READERS.get(ext)
    fmt = reader.format
    budget = memory_budget_bytes(opts.memory_budget)
    report = LoadReport(path=p.name, format=fmt)
    if reader.classified:
        pts = reader.read(p, fmt, opts, budget, report)
        if opts.ground_only and pts.shape[0] == 0:
            raise DegenerateInput(f"{p} has no ground-class (2) points; drop ground_only")
    else:
        if opts.classes is not None or opts.ground_only:
            raise ConfigError(f"classification filters need LAS/LAZ; {p.name} is {fmt.upper()}")
        pts = reader.read(p, fmt, opts, budget, report)
        if opts.units is not None or opts.z_units is not None:
            name, f = parse_units(opts.units) if opts.units is not None else ("metre", 1.0)
            name_z, fz = parse_units(opts.z_units) if opts.z_units is not None else (name, f)
            report.units_xy, report.scale_xy_m = name, f
            report.units_z, report.scale_z_m = name_z, fz
            report.units_source = "override (units=)"
            if f != 1.0:
                pts[:, :2] *= f
            if fz != 1.0:
                pts[:, 2] *= fz
        else:
            report.notes.append(f"{fmt.upper()} carries no CRS: metres assumed (pass units= to override)")
    pts, report.dropped_nonfinite = _drop_nonfinite(pts)
    if pts.shape[0] == 0:
        raise DegenerateInput(f"all {report.points_in_file:,} points of {p.name} are NaN, infinite "
                              "or filtered out: nothing to build a terrain from")
    if opts.remove_outliers or opts.voxel_m is not None:
        pts = _open3d_filters(pts, opts.remove_outliers, opts.outlier_neighbors,
                              opts.outlier_std_ratio, opts.voxel_m, report)
    if pts.shape[0] < opts.min_points:
        raise DegenerateInput(f"{p.name} gives {pts.shape[0]} usable points; at least "
                              f"{opts.min_points} are needed")
    report.points_kept = int(pts.shape[0])
    report.read_s = time.perf_counter() - t0
    return (pts, report) if return_report else pts


def _drop_nonfinite(pts: np.ndarray) -> tuple[np.ndarray, int]:
    """Drop rows with a non-finite coordinate, chunk by chunk (no (N, 3) temporaries)."""
    n = pts.shape[0]
    if n == 0 or (np.isfinite(pts.min()) and np.isfinite(pts.max())):  # NaN propagates
        return pts, 0
    bad_total = 0
    masks = []
    for s in range(0, n, CHUNK_POINTS):
        blk = pts[s:s + CHUNK_POINTS]
        ok = np.isfinite(blk).all(axis=1)
        nb = blk.shape[0] - int(np.count_nonzero(ok))
        bad_total += nb
        masks.append(ok if nb else None)
    if bad_total == 0:
        return pts, 0
    keep = np.concatenate([m if m is not None else np.ones(min(CHUNK_POINTS, n - i * CHUNK_POINTS), bool)
                           for i, m in enumerate(masks)])
    return np.ascontiguousarray(pts[keep]), bad_total


def _open3d_filters(pts, remove_outliers, nb, ratio, voxel_m, report) -> np.ndarray:
    o3d = import_open3d()
    if remove_outliers:
        if not (isinstance(nb, int) and nb >= 2):
            raise ConfigError(f"outlier_neighbors must be an integer >= 2, got {nb!r}")
        if not (math.isfinite(ratio) and ratio > 0):
            raise ConfigError(f"outlier_std_ratio must be > 0, got {ratio!r}")
    if voxel_m is not None and not (math.isfinite(float(voxel_m)) and float(voxel_m) > 0):
        raise ConfigError(f"voxel_m must be > 0, got {voxel_m!r}")
    # open3d works in float64 but its KD-tree and voxel grid lose precision on UTM-sized
    # coordinates; filter around the cloud's minimum corner and shift back.
    ref = pts.min(axis=0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts - ref))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        if remove_outliers:
            n0 = len(pcd.points)
            pcd, _ = pcd.remove_statistical_outlier(nb_neighbors=nb, std_ratio=float(ratio))
            report.dropped_outliers = n0 - len(pcd.points)
        if voxel_m is not None:
            n0 = len(pcd.points)
            pcd = pcd.voxel_down_sample(float(voxel_m))
            report.removed_by_voxel = n0 - len(pcd.points)
    out = np.asarray(pcd.points, dtype=np.float64) + ref
    return np.ascontiguousarray(out)


def units_origin(source) -> str:
    """Where the summary's units came from, as words ("from the CRS record", or that
    metres were assumed)."""
    if source in (None, "", "assumed"):
        return "assumed: no units on record (override with --units / units=)"
    return f"from the {source}" if source in ("CRS record", "GeoTIFF keys") else f"from {source}"
