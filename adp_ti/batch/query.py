"""Batch queries: :class:`Query` and the query file (CSV).

A query file has a header row and one query per row, in the units of ``adp-ti plan``::

    id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg
    q0,6.0,6.0,45,92,142,90

An optional ``max_time_s`` column gives a query its own time budget (empty = the
planner's).  Extra columns are ignored.  Every error names the file, the row (1 = the
header) and the column.

Ids are kept exactly as written (no trimming; quoted commas, quotes, newlines and any
Unicode character survive :func:`write_queries` -> :func:`read_queries`).  Numbers are
parsed strictly, by the one parser of :mod:`adp_ti.batch.poses` that ``adp-ti plan
--start/--goal`` uses too: decimal notation only (``1_0``, ``0x10``, ``nan``, ``inf`` are
refused), a yaw within +-1440 degrees (four turns; anything larger is a unit mistake),
x and y within +-1e9 m.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional, Sequence

import numpy as np

from ..errors import ConfigError, QueryFileError
from ..validation import is_finite, need, real_array
from .poses import MAX_COORD_M, MAX_YAW_DEG, check_yaw_deg, parse_number  # one parser (plan too)

COLUMNS = ("id", "start_x", "start_y", "start_yaw_deg", "goal_x", "goal_y", "goal_yaw_deg")
OPTIONAL_COLUMNS = ("max_time_s",)
#: the largest |yaw| a query may give: four turns (in degrees in the file, radians in a Query)
MAX_YAW_RAD = math.radians(MAX_YAW_DEG)
# the largest query file read (a query file of a million queries is ~70 MB)
MAX_QUERY_FILE_BYTES = 1 << 30


@dataclass(frozen=True)
class Query:
    """One batch query: a unique ``id`` and world poses ``start``, ``goal`` as
    (x_m, y_m, yaw_rad) of the rear-axle centre (as :meth:`adp_ti.Planner.plan` takes).
    ``max_time_s`` overrides the planner's time budget for this query (None = keep it)."""

    id: str
    start: tuple
    goal: tuple
    max_time_s: Optional[float] = None

    def __post_init__(self):
        need(isinstance(self.id, str) and self.id.strip(),
             f"Query.id must be a non-empty string, got {self.id!r}")
        need("\0" not in self.id, f"Query.id must not contain NUL characters, got {self.id!r}")
        need(_is_text(self.id),
             f"Query.id must be valid Unicode text (no lone surrogates), got {self.id!r}")
        for name in ("start", "goal"):
            object.__setattr__(self, name, _pose(self.id, name, getattr(self, name)))
        if self.max_time_s is not None:
            m = self.max_time_s
            need(is_finite(m) and m > 0,
                 f"Query {self.id!r}: max_time_s must be a number > 0, got {m!r}")
            object.__setattr__(self, "max_time_s", float(m))


def _is_text(s: str) -> bool:
    """True when ``s`` encodes to UTF-8 (no lone surrogates)."""
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _pose(qid: str, name: str, value) -> tuple:
    """A query's ``start`` or ``goal`` as a tuple of three finite floats, yaw within
    +-MAX_YAW_RAD, or ConfigError naming the query."""
    try:
        real_array(value, f"Query {qid!r}: {name}")  # bool is no number: (True, 5, 0)
        t = tuple(float(a) for a in np.asarray(value, dtype=np.float64).ravel())
    except (TypeError, ValueError):  # ConfigError is a ValueError: one message for all
        t = None
    need(t is not None, f"Query {qid!r}: {name} must be (x_m, y_m, yaw_rad), got {value!r}")
    need(len(t) == 3 and all(math.isfinite(a) for a in t),
         f"Query {qid!r}: {name} must be three finite numbers (x_m, y_m, yaw_rad), got {value!r}")
    need(abs(t[2]) <= MAX_YAW_RAD + 1e-9,
         f"Query {qid!r}: the {name} yaw must be within +-{MAX_YAW_RAD:.4f} rad (four turns), "
         f"got {t[2]!r}; yaw is in radians")
    return t


def as_queries(queries: Iterable) -> list[Query]:
    """Queries from :class:`Query` objects or (start, goal) pairs (ids "0", "1", ...).
    Ids must be unique."""
    out = []
    for k, q in enumerate(queries):
        if isinstance(q, Query):
            out.append(q)
            continue
        try:
            start, goal = q
        except (TypeError, ValueError):
            raise ConfigError(f"query {k} must be an adp_ti.batch.Query or a (start, goal) pair, "
                              f"got {q!r}") from None
        out.append(Query(str(k), start, goal))
    seen = {}
    for k, q in enumerate(out):
        if q.id in seen:
            raise ConfigError(f"query ids must be unique: {q.id!r} is query {seen[q.id]} and query {k}")
        seen[q.id] = k
    return out


def _cell(row, col, fname, rown, header, strip=True):
    j = header[col]
    raw = row[j] if j < len(row) else ""
    v = raw.strip() if strip else raw
    if not raw.strip():
        raise QueryFileError(f"{fname}: row {rown}, column {col!r} is empty; every query needs "
                             f"{', '.join(COLUMNS)}")
    return v


def _number(row, col, fname, rown, header) -> float:
    """A cell as a number under the rules of :mod:`adp_ti.batch.poses` (the parser of
    ``adp-ti plan --start/--goal`` too)."""
    v = _cell(row, col, fname, rown, header)
    where = f"{fname}: row {rown}, column {col!r}"
    x = parse_number(v, where, QueryFileError)
    if col.endswith("_yaw_deg"):
        check_yaw_deg(x, where, v, QueryFileError)
    elif col[-2:] in ("_x", "_y") and abs(x) > MAX_COORD_M:
        raise QueryFileError(f"{where} must lie within +-{MAX_COORD_M:g} m (map coordinates), got {v!r}")
    return x


def read_queries(path, *, terrain=None, units=None) -> list[Query]:
    """Read a query file (see the module docstring); a :class:`QueryFileError` names the
    row and column of the first problem.  A ``.gpkg`` / ``.geojson`` point layer, or a
    CSV in other units than metres (``units``), goes to :func:`read_query_layer`."""
    if units is not None or Path(path).suffix.lower() in POINT_LAYER_EXTS:
        return read_query_layer(path, terrain=terrain, units=units)
    path = Path(path)
    fname = str(path)
    if not path.exists():
        raise QueryFileError(f"query file not found: {fname}")
    if not path.is_file():
        raise QueryFileError(f"the query file {fname} is not a regular file; give a CSV file")
    try:
        if path.stat().st_size > MAX_QUERY_FILE_BYTES:
            raise QueryFileError(f"the query file {fname} is larger than {MAX_QUERY_FILE_BYTES >> 20} MiB; "
                                 "split it into several batches")
        with open(path, encoding="utf-8-sig", newline="") as fh:  # no newline translation
            text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise QueryFileError(f"cannot read the query file {fname}: {exc}") from None
    # the csv module splits records itself (a quoted field may hold a newline; U+2028 and
    # the other characters str.splitlines breaks at are ordinary characters in a CSV)
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        rows = []
        for r in reader:
            if any(c.strip() for c in r):
                rows.append((reader.line_num, r))
    except csv.Error as exc:
        raise QueryFileError(f"{fname}: row {reader.line_num + 1} is not valid CSV ({exc})") from None
    if not rows:
        raise QueryFileError(f"{fname} is empty; it needs the header row {','.join(COLUMNS)} "
                             "and one query per row (write one with `adp-ti batch make-queries`)")
    hrow, head = rows[0]
    header = {}
    for j, name in enumerate(c.strip() for c in head):
        if name in header:
            raise QueryFileError(f"{fname}: row {hrow}: column {name!r} appears twice in the header")
        header[name] = j
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise QueryFileError(f"{fname}: the header row lacks the column(s) {', '.join(missing)}; "
                             f"it must be {','.join(COLUMNS)} (optionally max_time_s)")
    out, seen = [], {}
    for rown, row in rows[1:]:
        qid = _cell(row, "id", fname, rown, header, strip=False)
        if qid in seen:
            raise QueryFileError(f"{fname}: row {rown}, column 'id': {qid!r} repeats row {seen[qid]}; "
                                 "query ids must be unique")
        seen[qid] = rown
        vals = {c: _number(row, c, fname, rown, header) for c in COLUMNS[1:]}
        mt = None
        if "max_time_s" in header and header["max_time_s"] < len(row) and row[header["max_time_s"]].strip():
            mt = _number(row, "max_time_s", fname, rown, header)
            if mt <= 0:
                raise QueryFileError(f"{fname}: row {rown}, column 'max_time_s' must be > 0, got {mt!r}")
        out.append(Query(qid, (vals["start_x"], vals["start_y"], math.radians(vals["start_yaw_deg"])),
                         (vals["goal_x"], vals["goal_y"], math.radians(vals["goal_yaw_deg"])), mt))
    if not out:
        raise QueryFileError(f"{fname} has a header but no query rows")
    return out


#: Query files read as point layers (docs/batch.md, "Query point layers").
POINT_LAYER_EXTS = (".gpkg", ".geojson")


def read_query_layer(path, *, terrain=None, units=None) -> list[Query]:
    """Queries from a point layer or from a CSV in the source CRS's own units.

    * ``.gpkg`` (a point layer, read with pyogrio) or ``.geojson`` (WGS 84 lon/lat):
      one point per start and per goal, attributes ``id``, ``role`` (``start`` /
      ``goal``), ``yaw_deg`` and optionally ``max_time_s``; converted to the terrain's
      metres by :func:`adp_ti.io.geo.read_query_points` (GeoJSON needs ``terrain`` with
      a CRS).  Queries come in the order their first point appears.
    * a CSV (the columns of the module docstring) whose x and y are in ``units``:
      ``"crs"`` (the terrain's source units: x, y times ``terrain.unit_m``), a unit name
      (``"ft"``, ``"us-ft"``, ...) or metres per unit; ``"m"`` is the plain CSV.  Yaws
      stay degrees."""
    ext = Path(path).suffix.lower()
    if ext in POINT_LAYER_EXTS:
        if units is not None and units != "crs":
            raise QueryFileError(f"{path}: a {ext} query layer carries its own CRS; drop the query "
                                 f"units ({units!r}), which apply to CSV files")
        from ..io.geo import read_query_points

        return _paired(read_query_points(path, terrain), str(path))
    qs = read_queries(path)
    if units is None:
        return qs
    if units == "crs":
        if terrain is None:
            raise ConfigError(f"{path}: query units 'crs' (the terrain's source units) need the "
                              "terrain; pass terrain=")
        f = float(terrain.unit_m)
    else:
        from ..io.units import parse_units

        f = parse_units(units)[1]
    if f == 1.0:
        return qs
    return [Query(q.id, (q.start[0] * f, q.start[1] * f, q.start[2]),
                  (q.goal[0] * f, q.goal[1] * f, q.goal[2]), q.max_time_s) for q in qs]


def _paired(points, fname: str) -> list[Query]:
    """Start and goal points (:class:`adp_ti.io.geo.QueryPoint`) to queries: exactly one
    of each per id, in the order the ids first appear."""
    by_id: dict = {}
    for pt in points:
        ends = by_id.setdefault(pt.id, {})
        if pt.role in ends:
            raise QueryFileError(f"{fname}: feature {pt.n}: query {pt.id!r} has a second {pt.role} point "
                                 f"(feature {ends[pt.role].n}); each query has one start and one goal")
        ends[pt.role] = pt
    out = []
    for qid, ends in by_id.items():
        missing = [r for r in ("start", "goal") if r not in ends]
        if missing:
            n = next(iter(ends.values())).n
            raise QueryFileError(f"{fname}: query {qid!r} (feature {n}) has no {missing[0]} point; each "
                                 "query has one start and one goal")
        s, g = ends["start"], ends["goal"]
        times = {t for t in (s.max_time_s, g.max_time_s) if t is not None}
        if len(times) > 1:
            raise QueryFileError(f"{fname}: query {qid!r}: its start and goal give different max_time_s "
                                 f"({s.max_time_s!r}, {g.max_time_s!r}); give it on one of them")
        try:
            out.append(Query(qid, (s.x_m, s.y_m, math.radians(s.yaw_deg)),
                             (g.x_m, g.y_m, math.radians(g.yaw_deg)), times.pop() if times else None))
        except ConfigError as exc:
            raise QueryFileError(f"{fname}: {exc}") from None
    return out


def write_queries(path, queries: Sequence[Query]) -> Path:
    """Write queries as a query file (UTF-8), atomically
    (:func:`adp_ti.io.writers.atomic_output`: an existing device, FIFO or other
    non-regular file at ``path`` is refused; a failed write, a full disk included, leaves
    no partial file; both are a :class:`~adp_ti.errors.ConfigError`)."""
    from ..io.writers import atomic_output

    path = Path(path)
    with_time = any(q.max_time_s is not None for q in queries)
    with atomic_output(path, "the query file") as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            # csv quotes a field with a comma, a quote, CR or LF; the reader keeps the rest as is
            wr = csv.writer(fh)
            wr.writerow(COLUMNS + (OPTIONAL_COLUMNS if with_time else ()))
            for q in queries:
                row = [q.id, *(f"{v:.6f}" for v in (q.start[0], q.start[1], math.degrees(q.start[2]),
                                                     q.goal[0], q.goal[1], math.degrees(q.goal[2])))]
                if with_time:
                    row.append("" if q.max_time_s is None else repr(q.max_time_s))
                wr.writerow(row)
    return path


def make_queries(terrain, n: int, seed: int = 0, min_dist_m: Optional[float] = None,
                 planner=None, max_tries: int = 200, connected: bool = True) -> list[Query]:
    """``n`` seeded random queries whose start and goal pass the planner's endpoint check
    (inside the map, the vehicle fits, no pitch/roll/clearance/hazard violation) and lie at
    least ``min_dist_m`` apart (default: 30 m, at most 40 % of the map's diagonal).

    Candidates are screened in batches by the path evaluator and each pair is confirmed
    by the planner's own endpoint check, so ``adp-ti plan`` accepts every query written;
    a start whose reachable states, or a goal whose zone's reverse-time states, run dry
    within 512 states (:func:`adp_ti.search.enclosed`: a pose boxed in by rejected
    terrain or obstacles, whose query could only end ``NO_VALID_PATH``) is drawn again.
    Poses are rounded to what the query file stores (1e-6 m, 1e-6 deg).

    ``connected`` (the default): a start and a goal are paired only when their vehicle
    centres lie in the same region of the map's hard-wall-free cells (the regions whose
    difference the planner reports as "obstacles separate the start from the goal",
    :meth:`adp_ti.heuristics.HeuristicBuilder.regions`), so no query is spent on a
    pair that can only end ``NO_VALID_PATH``; ``connected=False`` pairs any two valid
    poses."""
    from ..planner import Planner
    from ..search import enclosed

    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ConfigError(f"the number of queries must be an integer >= 1, got {n!r}")
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    planner = planner or Planner(terrain, terrain_walls=False)
    region = _region_of(planner) if connected else None
    x0, x1, y0, y1 = terrain.extent_m
    diag = math.hypot(x1 - x0, y1 - y0)
    if min_dist_m is None:
        min_dist_m = min(30.0, 0.4 * diag)
    if not (math.isfinite(min_dist_m) and 0 <= min_dist_m < diag):
        raise ConfigError(f"min_dist_m must be in [0, {diag:.1f}) (the map's diagonal), got {min_dist_m!r}")
    rng = np.random.default_rng(seed)
    ev = planner.evaluator
    out: list[Query] = []
    tries = 0
    margin = min(2.0, 0.1 * (x1 - x0), 0.1 * (y1 - y0))
    while len(out) < n:
        tries += 1
        if tries > max_tries:
            raise ConfigError(f"found only {len(out)} of {n} valid queries at least {min_dist_m:.1f} m "
                              f"apart after {max_tries} batches of candidates; the terrain has too few "
                              "valid poses" + (" in one connected region" if connected else "")
                              + ": lower min_dist_m or use another terrain"
                              + (" (or --any-pairs)" if connected else ""))
        c = np.stack([rng.uniform(x0 + margin, x1 - margin, 256), rng.uniform(y0 + margin, y1 - margin, 256),
                      rng.uniform(-180.0, 180.0, 256)], 1)
        c = np.round(c, 6)
        world = c.copy()
        world[:, 2] = np.radians(c[:, 2])
        ok = world[ev.evaluate_path(world).valid]
        for k in range(0, ok.shape[0] - 1, 2):
            if len(out) >= n:
                break
            s, g = ok[k], ok[k + 1]
            if math.hypot(*(s[:2] - g[:2])) < min_dist_m:
                continue
            if region is not None:
                rs, rg = region(s), region(g)
                if rs != rg or rs == 0:
                    continue
            sp, gp = planner_pose(s), planner_pose(g)
            st, _, _ = planner._check_endpoints(sp, gp)
            if st is None and not (enclosed(ev, planner.options, ev.to_local(sp[None, :])[0], "start")
                                   or enclosed(ev, planner.options, ev.to_local(gp[None, :])[0], "goal")):
                out.append(Query(f"q{len(out):05d}", tuple(s), tuple(g)))
    return out


def _region_of(planner):
    """pose -> the label of the hard-wall-free region holding its vehicle centre (0: a
    wall), from the planner's heuristic builder (the labels its separation test uses)."""
    from ..model.geometry import vehicle_centre

    lab = planner.heuristics.regions()
    t = planner.terrain
    ox, oy = t.origin_m
    H, W = t.shape
    res = t.resolution_m
    v = planner.vehicle

    def region(p) -> int:
        cx, cy = vehicle_centre(float(p[0]), float(p[1]), float(p[2]), v)
        i = int(np.clip((cy - oy) // res, 0, H - 1))
        j = int(np.clip((cx - ox) // res, 0, W - 1))
        return int(lab[i, j])

    return region


def planner_pose(p) -> np.ndarray:
    """A pose as the planner normalises it (yaw in [-pi, pi))."""
    from ..planner import _pose

    return _pose(p, "pose")
