"""Batch results and their JSON-lines file.

* :class:`BatchResult`: one query's outcome, whatever the engine (query order in
  :func:`adp_ti.plan_many`'s list).
* :class:`PlanFailure`: what an engine reports, in place of a
  :class:`~adp_ti.planner.PlanResult`, for a query that raised (an :class:`AdpError`
  keeps its code; anything else is ``INTERNAL_ERROR``) or whose worker died
  (``WORKER_DIED``): the same attributes (status, message, path, stats), so the others
  go on.
* :class:`RecordWriter`: appends one JSON line per result and flushes + fsyncs it, so a
  ``SIGKILL`` loses at most the line being written; :func:`read_records` drops such a
  torn last line (and the writer truncates it before appending), so a re-run with the
  same file plans exactly the queries without a record.
* The manifest: the first line of every result file, ``{"adp_ti_batch": 1, ...}``
  (:func:`make_manifest`): the package version, the terrain's fingerprint, the
  planner options, the queries' fingerprint and whether poses are stored.  A file
  is resumed only under the same manifest (:func:`manifest_changes` names what
  differs), and only a file that starts with a manifest is ever repaired or appended
  to: anything else is refused untouched.
* :class:`OutputLock`: ``<file>.lock`` beside the result file, held (``flock``) by the
  one batch writing it, with the owner's pid; a second batch on the same file is
  refused, a lock left by a dead owner is taken over.
* :data:`RETRY_STATUSES`: the failures that say nothing about the query (a dead
  worker, a cancelled batch, a bug): a resume plans those queries again.

A record (one line)::

    {"id": "q00007", "status": "SUCCESS", "error_code": null, "message": null,
     "time_s": 0.051, "expansions": 412, "length_m": 163.2, "reverse_m": 0.0,
     "cost": 201.7, "epsilon": 3.0, "start": [x, y, yaw_rad], "goal": [x, y, yaw_rad],
     "poses": [[x, y, yaw_rad], ...]}

``time_s`` is the planning time charged to the query (heuristic + search + analytic
shots; engines that interleave queries share wall time between them, so the wall time
of one query is not defined); ``cost`` is the path's cost under the weights the search
used (reverse steps at its reverse penalty); ``epsilon`` the heuristic inflation the
search ended with, the bound its path holds (above the planner's epsilon when the query
escalated; ``null`` when no search ran); ``reverse_m`` the length driven in
reverse gear (``null`` on failure); ``poses`` is the path at sub-step spacing (``[]`` on failure; ``null`` when the
writer was told not to store poses); ``message`` the failure's one-line reason (``null``
on success), the word :class:`~adp_ti.planner.PlanResult` and ``adp-ti plan``'s JSON use
too (files written before it was named so hold it as ``error_msg``: still read).

Every record read back is checked (:func:`read_records`): an ``id`` that is not a
string, a ``status`` adp-ti never writes, a field of the wrong type is a one-line
:class:`ResultFileError` naming the line, never a record trusted as done.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import socket
import stat
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import AdpError, ResultFileError

SUCCESS = "SUCCESS"
INTERNAL_ERROR = "INTERNAL_ERROR"
WORKER_DIED = "WORKER_DIED"
CANCELLED = "CANCELLED"

#: failures of the machinery, not planning outcomes: a resume plans these queries again
#: (the planning outcomes -- SUCCESS, the endpoint checks, NO_VALID_PATH, TIMED_OUT, a
#: query's own CONFIG_ERROR -- are kept unless ``adp-ti batch --retry-failed``)
RETRY_STATUSES = frozenset({WORKER_DIED, CANCELLED, INTERNAL_ERROR, "DEPENDENCY_MISSING",
                            "GPU_UNAVAILABLE"})


@dataclass
class PlanFailure:
    """A PlanResult-like failure for a query that raised or whose worker died."""

    status: str
    message: str
    path: None = None
    stats: dict = field(default_factory=dict)
    weights: Optional[np.ndarray] = None
    explanation: str = ""
    metrics: dict = field(default_factory=dict)

    ok = False

    @property
    def error_code(self) -> str:
        return self.status


def plan_failure(exc: BaseException) -> PlanFailure:
    """The failure record of an exception raised while planning one query."""
    if isinstance(exc, AdpError):
        return PlanFailure(exc.code, str(exc))
    where = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
    at = f" (at {os.path.basename(where[0].filename)}:{where[0].lineno})" if where else ""
    return PlanFailure(INTERNAL_ERROR, f"{type(exc).__name__}: {exc}{at}; this is a bug in adp_ti, "
                                       "please report it with the query")


def worker_died(detail: str) -> PlanFailure:
    return PlanFailure(WORKER_DIED, f"the worker planning this query died ({detail}); the other "
                                    "queries went on: re-run the query alone to see its error")


def _status_code(s) -> str:
    """The plain string of a status: a :class:`~adp_ti.planning.Status` (whose ``str()`` is
    its code) or a failure's code string."""
    return str(s)


@dataclass
class BatchResult:
    """One query's outcome (see the module docstring for the fields' meaning).

    ``path`` is the :class:`~adp_ti.model.path.Path` when the engine returned it (the
    ``local`` and ``processes`` engines do; a record read back from a file has only
    ``poses``)."""

    id: str
    status: str
    message: Optional[str]
    time_s: float
    expansions: int
    length_m: Optional[float]
    cost: Optional[float]
    start: tuple
    goal: tuple
    poses: Optional[np.ndarray] = None
    path: object = None
    stats: dict = field(default_factory=dict)
    reverse_m: Optional[float] = None

    @property
    def ok(self) -> bool:
        return self.status == SUCCESS

    @property
    def error_code(self) -> Optional[str]:
        return None if self.ok else self.status

    @property
    def error_msg(self) -> Optional[str]:
        """The former name of :attr:`message` (kept for existing code)."""
        return self.message

    @classmethod
    def from_plan(cls, query, res, keep_path: bool = True) -> "BatchResult":
        """From a :class:`~adp_ti.planner.PlanResult` or a :class:`PlanFailure`."""
        st = dict(res.stats or {})
        for k in ("pass_rate", "pass_fail_by_term", "min_obstacle_dist_m"):  # for the record
            if k in (res.metrics or {}):
                st[k] = res.metrics[k]
        status = _status_code(res.status)
        time_s = float(st.get("time_heuristic_s", 0.0) + st.get("time_search_s", 0.0)
                       + st.get("time_shot_s", 0.0) + st.get("time_smooth_s", 0.0))
        length = cost = poses = reverse = None
        path = res.path
        if status == SUCCESS and path is not None:
            length = float(path.length_m)
            reverse = float(path.reverse_length_m)
            cost = float(path.cost(res.weights))
            poses = np.asarray(path.poses, dtype=np.float64)
        elif path is not None and len(path):  # a partial path (time-out): its poses
            poses = np.asarray(path.poses, dtype=np.float64)
        return cls(query.id, status, res.message or None, time_s, int(st.get("expansions", 0)),
                   length, cost, tuple(query.start), tuple(query.goal), poses,
                   path if keep_path else None, st, reverse)

    def to_record(self, poses: bool = True) -> dict:
        d = {
            "id": self.id,
            "status": self.status,
            "error_code": self.error_code,
            "message": self.message,
            "time_s": round(self.time_s, 6),
            "expansions": self.expansions,
            "length_m": self.length_m,
            "reverse_m": None if self.reverse_m is None else round(self.reverse_m, 6),
            "cost": self.cost,
            "epsilon": float(self.stats["epsilon_final"]) if self.stats.get("epsilon_final") else None,
            "start": [float(v) for v in self.start],
            "goal": [float(v) for v in self.goal],
        }
        if self.ok and "pass_rate" in self.stats:  # the pass rate and what fails it (docs/model.md)
            d["pass_rate"] = float(self.stats["pass_rate"])
            d["pass_fail_by_term"] = {k: float(v) for k, v in self.stats.get("pass_fail_by_term", {}).items()}
            d["min_obstacle_dist_m"] = self.stats.get("min_obstacle_dist_m")  # None: no obstacle within 75 m
        sm = self.stats.get("smoother")
        if self.ok and isinstance(sm, dict):  # what the smoother did (docs/design.md, smoothing)
            d["smoother"] = {k: sm[k] for k in ("segments_smoothed", "segments_kept", "cost_before", "cost_after",
                                                "smoothness_before", "smoothness_after",
                                                "max_steer_rate_after", "time_s") if k in sm}
        if poses:
            d["poses"] = [] if self.poses is None else np.round(self.poses, 6).tolist()
        else:
            d["poses"] = None
        return d


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean(v):
    # JSON has no NaN / inf: null
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


# ---- the manifest ------------------------------------------------------------------------

MANIFEST_KEY = "adp_ti_batch"
MANIFEST_FORMAT = 1
#: the longest line read from a result file (a record of a 2 km path at sub-step spacing
#: is under 1 MiB); a longer one is not a record
MAX_LINE_BYTES = 64 << 20


def terrain_fingerprint(terrain) -> str:
    """A digest of what the planner sees of ``terrain``: every layer (values, shape,
    dtype), the resolution, the origin and the hazards (not the name or metadata).  A
    tiled terrain is not read for it: its source's spec (the file and the options its
    layers are made with), the size and modification time of the files the spec names,
    its shape and frame and the hazards; an in-memory source, the terrain it holds."""
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((float(terrain.resolution_m), tuple(float(v) for v in terrain.origin_m))).encode())
    src = getattr(terrain, "source", None)
    if src is not None:
        inner = getattr(src, "terrain", None)  # an in-memory source: its terrain's layers
        if inner is not None:
            h.update(b"tiled:" + terrain_fingerprint(inner).encode())
        else:
            h.update(repr((tuple(int(v) for v in terrain.shape), src.spec())).encode())
            for p in _spec_files(src):
                try:
                    st = p.stat()
                    h.update(f"{p.name}:{st.st_size}:{st.st_mtime_ns};".encode())
                except OSError:
                    h.update(f"{p.name}:missing;".encode())
        h.update(np.ascontiguousarray(terrain.hazard_array()).tobytes())
        return h.hexdigest()
    layers = {"elevation": terrain.elevation, "obstacles": terrain.obstacles,
              "uncertainty": terrain.uncertainty, "hazards": terrain.hazard_array(),
              "valid": terrain.valid, "variance": terrain.variance, "count": terrain.count}
    for name, arr in layers.items():
        if arr is None:
            h.update(f"{name}:none;".encode())
            continue
        a = np.ascontiguousarray(arr)
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(memoryview(a.reshape(-1)).cast("B"))
    return h.hexdigest()


def _spec_files(src):
    """The files a tiled terrain's source reads: its path (a file, or a store's folder
    and the files in it), sorted."""
    from pathlib import Path

    p = getattr(src, "path", None)
    if p is None:
        return []
    p = Path(p)
    if p.is_dir():
        return sorted(q for q in p.iterdir() if q.is_file())
    return [p]


def queries_fingerprint(queries) -> str:
    """A digest of the queries: ids, poses (exact floats) and time budgets, in order."""
    h = hashlib.blake2b(digest_size=16)
    for q in queries:
        row = [q.id, [float(v).hex() for v in q.start], [float(v).hex() for v in q.goal],
               None if q.max_time_s is None else float(q.max_time_s).hex()]
        h.update(json.dumps(row).encode() + b"\n")
    return h.hexdigest()


def _canonical(v):
    """JSON-safe, comparable form of a planner option."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return [_canonical(a) for a in v]
    if isinstance(v, dict):
        return {str(k): _canonical(a) for k, a in sorted(v.items())}
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    import dataclasses

    if dataclasses.is_dataclass(v) and not isinstance(v, type):  # a Vehicle, a PrimitiveTable
        return {"type": type(v).__name__,
                **{f.name: _canonical(getattr(v, f.name)) for f in dataclasses.fields(v)}}
    if hasattr(v, "__dict__"):
        return {"type": type(v).__name__, **{k: _canonical(a) for k, a in sorted(vars(v).items())
                                             if not k.startswith("_")}}
    return repr(v)


def make_manifest(*, terrain=None, queries=None, planner: Optional[dict] = None,
                  poses: bool = True) -> dict:
    """The manifest line of a result file: what its records depend on.

    ``terrain``: the :class:`~adp_ti.Terrain` planned on (its :func:`terrain_fingerprint`);
    ``queries``: the queries of the batch (:func:`queries_fingerprint`); ``planner``:
    the planner options (weights, mode, time budget, ...; not the engine's, which do not
    change results); ``poses``: whether records keep their poses."""
    from .._version import __version__

    return {MANIFEST_KEY: MANIFEST_FORMAT, "version": __version__,
            "terrain": None if terrain is None else terrain_fingerprint(terrain),
            "queries": None if queries is None else queries_fingerprint(queries),
            "planner": _canonical(dict(planner or {})), "poses": bool(poses)}


def is_manifest(d) -> bool:
    return isinstance(d, dict) and MANIFEST_KEY in d


def _loads(raw: bytes):
    """``json.loads`` of one line, or the sentinel :data:`_BAD` when it is no JSON (a
    deeply nested line, ``[[[[...``, is no JSON either: no RecursionError)."""
    try:
        return json.loads(raw)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return _BAD


_BAD = object()

#: what each manifest field may be (a manifest that fails these was not written by us)
_MANIFEST_TYPES = {"version": (str,), "terrain": (str, type(None)), "queries": (str, type(None)),
                   "planner": (dict,), "poses": (bool,)}


def check_manifest_line(path, d: dict) -> dict:
    """``d`` when it is a manifest of this format with well-typed fields, else a one-line
    :class:`ResultFileError` (another format version, or a manifest changed by hand)."""
    fmt = d.get(MANIFEST_KEY)
    if fmt != MANIFEST_FORMAT or isinstance(fmt, bool):
        raise ResultFileError(f"{path} is a batch result file of format {_short(fmt)}; this adp_ti reads "
                              f"format {MANIFEST_FORMAT} only: resume it with the adp_ti that wrote it, or "
                              "choose another --out (the file is left untouched)")
    for k, types in _MANIFEST_TYPES.items():
        if k in d and not isinstance(d[k], types):
            raise ResultFileError(f"{path}: the manifest's {k!r} is {_short(d[k])}, which adp-ti batch "
                                  "never writes (the file was changed by hand?); choose another --out, "
                                  "or delete the file to start over (it is left untouched)")
    return d


_STATUSES: Optional[frozenset] = None


def known_statuses() -> frozenset:
    """Every status a record may hold: the :class:`~adp_ti.planning.Status` outcomes,
    the code of every :class:`~adp_ti.errors.AdpError` (a query's own error) and the
    batch machinery's (:data:`RETRY_STATUSES`)."""
    global _STATUSES
    if _STATUSES is None:
        from ..planning import Status

        codes, todo = set(), [AdpError]
        while todo:
            c = todo.pop()
            codes.add(c.code)
            todo += c.__subclasses__()
        _STATUSES = frozenset({s.value for s in Status} | codes | RETRY_STATUSES
                              | {SUCCESS, INTERNAL_ERROR, WORKER_DIED, CANCELLED})
    return _STATUSES


def _is_num(v) -> bool:
    """A number as a writer writes one: a finite float or an int64 (JSON's NaN, Infinity
    and 400-digit integers are not)."""
    if isinstance(v, bool):
        return False
    if isinstance(v, int):
        return -(1 << 63) <= v < (1 << 63)
    return isinstance(v, float) and math.isfinite(v)


def _is_pose(v) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(_is_num(a) for a in v)


def _field_error(k: str, v) -> Optional[str]:
    """Why the record field ``k`` holding ``v`` is not what a writer writes (None: fine)."""
    if k in ("time_s", "length_m", "reverse_m", "cost", "epsilon"):
        return None if v is None or _is_num(v) else "a number or null"
    if k == "expansions":
        return None if v is None or (isinstance(v, int) and not isinstance(v, bool)) else "an integer"
    if k in ("start", "goal"):
        return None if _is_pose(v) else "[x, y, yaw_rad]"
    if k in ("message", "error_code"):
        return None if v is None or isinstance(v, str) else "a string or null"
    if k == "poses":
        if v is None:
            return None
        if isinstance(v, list) and all(_is_pose(p) for p in v):
            return None
        return "a list of [x, y, yaw_rad] or null"
    return None


def check_record(path, n: int, d, fields=None) -> dict:
    """``d`` (line ``n`` of ``path``) when it is a record as :class:`RecordWriter` writes
    them -- an ``id`` string, a known status (:func:`known_statuses`), well-typed fields
    (only ``fields`` and the id and status are checked when given) -- else a one-line
    :class:`ResultFileError`.  A record of an older file holding ``error_msg`` gets it
    as ``message``."""
    if not isinstance(d, dict) or "id" not in d or "status" not in d:
        raise ResultFileError(f"{path}: line {n} is not a batch record (no 'id'/'status'); choose "
                              "another --out, or delete it to start over")
    if "message" not in d and "error_msg" in d:
        d["message"] = d.pop("error_msg")
    qid, status = d["id"], d["status"]
    if not isinstance(qid, str) or not qid:
        raise ResultFileError(f"{path}: line {n}: the record's id is {_short(qid)}, not a query id (the "
                              "file was changed by hand?); choose another --out, or delete the line or "
                              "the file to plan it again")
    if not isinstance(status, str) or status not in known_statuses():
        raise ResultFileError(f"{path}: line {n} (id {_short(qid)}): status {_short(status)} is not a "
                              "status adp-ti writes (the file was changed by hand?); delete the line to "
                              "plan the query again, or choose another --out")
    for k in (d if fields is None else fields):
        if k in d:
            why = _field_error(k, d[k])
            if why is not None:
                raise ResultFileError(f"{path}: line {n} (id {_short(qid)}): {k!r} is {_short(d[k])}, "
                                      f"not {why} (the file was changed by hand?); delete the line to plan "
                                      "the query again, or choose another --out")
    return d


def _short(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 40 else s[:37] + "..."


def manifest_changes(old: dict, new: dict, keys=None) -> list[str]:
    """What differs between two manifests, each as a short phrase (empty: the same).
    ``keys`` limits the comparison (e.g. everything but ``terrain`` before the terrain
    is loaded)."""
    keys = keys or ("version", "terrain", "queries", "planner", "poses")
    out = []
    for k in keys:
        a, b = old.get(k), new.get(k)
        if a == b:
            continue
        if k == "version":
            out.append(f"the adp_ti version ({a} -> {b})")
        elif k == "terrain":
            out.append(f"the terrain (fingerprint {str(a)[:8]} -> {str(b)[:8]})")
        elif k == "queries":
            out.append("the queries (ids, poses or max_time_s in the query file)")
        elif k == "poses":
            out.append(f"--poses/--no-poses ({'poses' if a else 'no poses'} -> {'poses' if b else 'no poses'})")
        else:
            a, b = a or {}, b or {}
            for name in sorted(set(a) | set(b)):
                if a.get(name) != b.get(name):
                    out.append(f"{name} ({_short(a.get(name))} -> {_short(b.get(name))})")
    return out


def check_manifest(path, old: dict, new: dict, keys=None) -> None:
    """A :class:`ResultFileError` naming what changed when the manifests differ."""
    changes = manifest_changes(old, new, keys)
    if changes:
        raise ResultFileError(f"{path} was started with other settings: {'; '.join(changes)} changed. "
                              "Re-run with the settings it was started with, or choose another "
                              "--out (the file is left untouched)")


# ---- the file ---------------------------------------------------------------------------


def _open_regular(path: Path, flags: int, what: str = "the result file") -> int:
    """``os.open`` that never blocks on a FIFO and refuses anything but a regular file."""
    try:
        fd = os.open(path, flags | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise ResultFileError(f"cannot open {what} {path}: {exc.strerror or exc}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        from ..io.writers import _kind

        raise ResultFileError(f"{what} {path} is {_kind(st.st_mode)}, not a regular file; give a "
                              "file name (results.jsonl)")
    if hasattr(os, "set_blocking"):
        os.set_blocking(fd, True)
    return fd


def _lines(path: Path):
    """(line number, raw bytes without the newline, whether the newline was there) of a
    regular file, each line at most :data:`MAX_LINE_BYTES` (longer: a ResultFileError)."""
    fd = _open_regular(path, os.O_RDONLY)
    with os.fdopen(fd, "rb") as fh:
        n = 0
        while True:
            raw = fh.readline(MAX_LINE_BYTES + 1)
            if not raw:
                return
            n += 1
            whole = raw.endswith(b"\n")
            if not whole and len(raw) > MAX_LINE_BYTES:
                raise ResultFileError(f"{path}: line {n} is longer than {MAX_LINE_BYTES >> 20} MiB; this "
                                      "is not a batch result file (choose another --out)")
            yield n, (raw[:-1] if whole else raw), whole


def _not_ours(path) -> ResultFileError:
    return ResultFileError(f"{path} is not a result file of adp-ti batch (its first line is not a batch "
                           "manifest): it belongs to another program or another batch; choose another "
                           "--out (the file is left untouched)")


def read_manifest(path) -> Optional[dict]:
    """The manifest of a result file; None when the file is missing or empty (0 bytes);
    a :class:`ResultFileError` when it is not a regular file or does not start with one."""
    path = Path(path)
    if not os.path.lexists(path):
        return None
    if path.is_dir():
        raise ResultFileError(f"{path} is a directory; --out must be a file (results.jsonl)")
    for n, raw, whole in _lines(path):
        d = _loads(raw)
        if not whole or not is_manifest(d):
            raise _not_ours(path)
        return check_manifest_line(path, d)
    return None


def read_records(path, *, tolerate_torn: bool = True, fields=None, check=None) -> list[dict]:
    """The records of a result file, in file order (the manifest line is skipped).

    A last line without its newline (a write cut by SIGKILL or a full disk) is dropped;
    any other line that is not a record is a :class:`ResultFileError` naming the line.
    ``fields`` keeps only those keys of each record (less memory for a large file);
    ``check`` names the fields checked (:func:`check_record`; default: ``fields``, or
    all when None), so that fields not kept can be checked too.
    The file is read line by line: a device, FIFO or other non-regular file is refused
    without reading it, and a line longer than :data:`MAX_LINE_BYTES` is an error."""
    path = Path(path)
    if not os.path.lexists(path):
        return []
    if path.is_dir():
        raise ResultFileError(f"{path} is a directory; --out must be a file (results.jsonl)")
    out = []
    for n, raw, whole in _lines(path):
        if not whole:
            if raw.strip() and not tolerate_torn:
                raise ResultFileError(f"{path}: the last line is incomplete")
            break
        if not raw.strip():
            continue
        d = _loads(raw)
        if d is _BAD:
            raise ResultFileError(f"{path}: line {n} is not a JSON record; this is not a batch result "
                                  "file (choose another --out, or delete it to start over)")
        if n == 1 and is_manifest(d):
            check_manifest_line(path, d)
            continue
        d = check_record(path, n, d, fields if check is None else check)
        out.append(d if fields is None else {k: d.get(k) for k in fields})
    return out


def drop_records(path, ids) -> int:
    """Rewrite a result file (atomically, manifest kept) without the records of ``ids``
    (and without a torn last line); returns how many records were dropped.  Only a file
    that starts with a manifest is rewritten."""
    from ..io.writers import atomic_output

    path = Path(path)
    ids = set(ids)
    if read_manifest(path) is None:
        return 0
    dropped = 0
    with atomic_output(path, "the result file", ResultFileError) as tmp:
        with open(tmp, "wb") as fh:
            for n, raw, whole in _lines(path):
                if not whole:
                    break
                if n > 1 and raw.strip():
                    d = _loads(raw)
                    if isinstance(d, dict) and isinstance(d.get("id"), str) and d["id"] in ids:
                        dropped += 1
                        continue
                fh.write(raw + b"\n")
    return dropped


class OutputLock:
    """One writer per result file: ``<file>.lock`` beside it, ``flock``-ed by its owner,
    and an ``flock`` on the result file itself.

    The lock file holds the owner's pid, host and start time (for the message).  The
    kernel releases an ``flock`` when its owner dies, however it dies, so a lock file
    left by a dead batch (SIGKILL, power cut) is stale and simply taken over; a live one
    makes :meth:`acquire` raise a one-line :class:`ResultFileError`.  The lock on the
    result file (:meth:`hold_file`, re-taken whenever the file is replaced) ties the
    lock to the file, not its name: a batch on a hard link of a file another batch
    writes is refused too.  Only our own lock is ever written or removed: a symbolic
    link, a FIFO, a device, a file with other links or other content at the lock's name
    is refused untouched (``O_NOFOLLOW``).  Where ``fcntl`` is missing (Windows) the
    lock is the file's existence, and a lock whose pid no longer runs on this host is
    stale."""

    def __init__(self, path):
        self.path = Path(path)
        self.lock_path = self.path.with_name(self.path.name + ".lock")
        self._fd: Optional[int] = None
        self._file_fd: Optional[int] = None  # the flock on the result file itself

    def _owner(self) -> str:
        try:
            fd = os.open(self.lock_path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0))
            try:
                d = json.loads(os.read(fd, 4096) or b"{}")
            finally:
                os.close(fd)
            since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(d.get("since", 0))))
            return f"pid {int(d['pid'])} on {d.get('host', '?')}, since {since}"
        except (OSError, ValueError, KeyError, TypeError, AttributeError, OverflowError, RecursionError):
            return "owner unknown"

    def _busy(self, other_name: bool = False) -> ResultFileError:
        if other_name:
            return ResultFileError(f"{self.path} is being written by another batch under another name (a "
                                   "hard link of the same file); wait for it to finish or choose another "
                                   "--out")
        return ResultFileError(f"{self.path} is being written by another batch ({self._owner()}); wait for "
                               f"it to finish or choose another --out (a lock of a batch that no longer "
                               f"runs is taken over: {self.lock_path})")

    def _foreign(self, what: str) -> ResultFileError:
        return ResultFileError(f"{self.lock_path} is {what}, not a lock of adp-ti batch; it is left "
                               "untouched: move it away or choose another --out")

    def _check_lock_file(self, st) -> None:
        """A ResultFileError when ``st`` (an lstat or fstat) is not a lock we may use."""
        from ..io.writers import _kind

        if stat.S_ISLNK(st.st_mode):
            raise self._foreign("a symbolic link")
        if not stat.S_ISREG(st.st_mode):
            raise self._foreign(_kind(st.st_mode))
        if st.st_nlink > 1:
            raise self._foreign(f"a file with {st.st_nlink} names (hard links)")

    def _ours(self, fd: int) -> bool:
        """True when the open lock file is empty or holds a lock stamp (pid, host, since)."""
        raw = os.pread(fd, 4097, 0)
        if not raw:
            return True
        if len(raw) > 4096:
            return False
        d = _loads(raw)
        return isinstance(d, dict) and set(d) == {"pid", "host", "since"}

    def _stamp(self, fd: int) -> None:
        try:
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                     "since": time.time()}).encode() + b"\n")
        except OSError as exc:
            raise ResultFileError(f"cannot write the lock {self.lock_path}: {exc.strerror or exc}; choose "
                                  "a writable --out") from None

    def acquire(self) -> "OutputLock":
        if self._fd is not None:
            return self
        try:
            self.lock_path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ResultFileError(f"cannot create the folder of {self.lock_path}: {exc.strerror or exc}") from None
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows
            return self._acquire_by_pid()
        flags = (os.O_RDWR | os.O_CREAT | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0)
                 | getattr(os, "O_NOFOLLOW", 0))
        for _ in range(20):
            try:
                self._check_lock_file(os.lstat(self.lock_path))
            except FileNotFoundError:
                pass
            except OSError as exc:
                raise ResultFileError(f"cannot use the lock {self.lock_path}: {exc.strerror or exc}; "
                                      "choose another --out") from None
            try:
                fd = os.open(self.lock_path, flags, 0o644)
            except OSError as exc:
                if exc.errno == errno.ELOOP:  # a link put there since the lstat
                    raise self._foreign("a symbolic link") from None
                raise ResultFileError(f"cannot create the lock {self.lock_path}: {exc.strerror or exc}; "
                                      "choose a writable --out") from None
            try:
                self._check_lock_file(os.fstat(fd))
            except ResultFileError:
                os.close(fd)
                raise
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise self._busy() from None
            try:  # the owner may have removed the file between our open and our flock
                same = os.stat(self.lock_path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            try:
                ours = self._ours(fd)
            except OSError:
                ours = False
            if not ours:
                os.close(fd)
                raise self._foreign("a file with other content")
            try:
                self._stamp(fd)
            except ResultFileError:
                os.close(fd)
                raise
            self._fd = fd
            try:
                self.hold_file()
            except BaseException:
                self.release()
                raise
            return self
        raise self._busy()  # pragma: no cover - a lock file replaced 20 times in a row

    def hold_file(self) -> None:
        """Hold an ``flock`` on the result file as it is now (call again after the file
        was replaced); a ResultFileError when another batch holds it under another name.
        A missing or non-regular result file holds nothing (other checks refuse it)."""
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows
            return
        if self._fd is None:
            return
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
        except OSError:
            fd = None
        if fd is not None:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                os.close(fd)
                fd = None
            elif self._file_fd is not None and os.fstat(self._file_fd).st_ino == st.st_ino:
                os.close(fd)
                return  # already held
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise self._busy(other_name=True) from None
        if self._file_fd is not None:
            os.close(self._file_fd)
        self._file_fd = fd

    def _acquire_by_pid(self) -> "OutputLock":  # pragma: no cover - Windows
        for _ in range(3):
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                try:
                    with open(self.lock_path, "rb") as fh:
                        d = json.loads(fh.read(4096) or b"{}")
                    pid, host = int(d["pid"]), d.get("host")
                except (OSError, ValueError, KeyError, TypeError):
                    raise self._busy() from None
                if host == socket.gethostname() and not _pid_alive(pid):
                    self.lock_path.unlink(missing_ok=True)
                    continue
                raise self._busy() from None
            self._stamp(fd)
            self._fd = fd
            return self
        raise self._busy()

    def release(self) -> None:
        if self._file_fd is not None:
            os.close(self._file_fd)
            self._file_fd = None
        if self._fd is None:
            return
        try:
            if os.stat(self.lock_path).st_ino == os.fstat(self._fd).st_ino:
                os.unlink(self.lock_path)  # while still holding it: no one can take a removed file
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def _pid_alive(pid: int) -> bool:  # pragma: no cover - Windows
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


class RecordWriter:
    """Append records to a JSON-lines result file, one durable line per result.

    A new (missing or empty) file is created with its manifest line first (``manifest``,
    default: :func:`make_manifest` with nothing but the version), written atomically.
    An existing file must start with a manifest -- anything else is refused untouched
    -- equal to ``manifest`` when one is given (else a :class:`ResultFileError` names
    what changed); its torn last line (left by a killed writer) is truncated, so the
    file stays a sequence of whole records.  ``write`` appends one line, flushes it and
    fsyncs the file (``fsync=False`` skips the fsync: faster, and a power cut may then
    lose the last lines, never corrupt earlier ones); a write that fails (a full disk)
    is cut back to the last whole record and raised as a one-line
    :class:`ResultFileError`.  ``lock=True`` holds an :class:`OutputLock` while open;
    ``lock`` may also be an :class:`OutputLock` the caller holds (it is told when the
    file is replaced, and the caller releases it).  ``created`` says whether this writer
    made the file (it was missing) and ``written`` counts its records, so that
    a run that fails before its first record can remove what it made (:meth:`discard`).
    A symbolic link is written through; a device, FIFO or directory is refused."""

    def __init__(self, path, *, poses: bool = True, fsync: bool = True,
                 manifest: Optional[dict] = None, lock=True):
        from ..io.writers import atomic_output, output_target

        self.path = output_target(path, "the result file", ResultFileError)
        self.poses, self.fsync = poses, fsync
        self._fd: Optional[int] = None
        self.created, self.written = False, 0
        self._held = lock if isinstance(lock, OutputLock) else None
        self._lock = OutputLock(self.path) if lock is True else None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ResultFileError(f"cannot create the folder of {self.path}: {exc.strerror or exc}") from None
        if self._lock is not None:
            self._lock.acquire()
        try:
            existed = os.path.lexists(self.path)
            old = read_manifest(self.path)
            if old is None:
                m = manifest if manifest is not None else make_manifest(poses=poses)
                line = json.dumps(m, separators=(",", ":"), default=_json_default).encode() + b"\n"
                with atomic_output(self.path, "the result file", ResultFileError) as tmp:
                    with open(tmp, "wb") as fh:
                        fh.write(line)
                self.created = not existed
            elif manifest is not None:
                check_manifest(self.path, old, manifest)
            for lk in (self._lock, self._held):
                if lk is not None:
                    lk.hold_file()  # the file as it is now (a new one was renamed into place)
            self._fd = _open_regular(self.path, os.O_RDWR | os.O_APPEND)
            self._ino = os.fstat(self._fd).st_ino
            end = _valid_end(self._fd)
            if end != os.fstat(self._fd).st_size:
                os.ftruncate(self._fd, end)
        except BaseException:
            self.close()
            raise

    def write(self, result: BatchResult) -> None:
        d = {k: _clean(v) for k, v in result.to_record(self.poses).items()}
        line = json.dumps(d, separators=(",", ":"), default=_json_default, allow_nan=False).encode() + b"\n"
        fd = self._fd
        if fd is None:
            raise ResultFileError(f"the result file {self.path} is closed")
        end = os.fstat(fd).st_size
        try:
            view = memoryview(line)
            while view:
                k = os.write(fd, view)
                view = view[k:]
            if self.fsync:
                os.fsync(fd)
            self.written += 1
        except OSError as exc:
            try:
                os.ftruncate(fd, end)  # no torn line left behind
            except OSError:
                pass
            raise ResultFileError(f"cannot write to {self.path}: {exc.strerror or exc}; the records "
                                  "written so far are kept: free some space and re-run the same command "
                                  "to resume") from None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self._lock is not None:
            self._lock.release()

    def discard(self) -> bool:
        """Remove the file when this writer created it and wrote no record into it (a run
        that failed before its first result leaves nothing behind); True when removed.
        Call before :meth:`close` (while the lock is held)."""
        if not (self.created and self.written == 0 and self._fd is not None):
            return False
        try:
            if os.stat(self.path).st_ino != self._ino:
                return False
            os.unlink(self.path)
        except OSError:
            return False
        return True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _valid_end(fd: int) -> int:
    """Byte length of the open file up to and including its last newline (0 when none)."""
    size = os.fstat(fd).st_size
    pos = size
    block = 1 << 16
    while pos > 0:
        start = max(0, pos - block)
        chunk = os.pread(fd, pos - start, start)
        k = chunk.rfind(b"\n")
        if k >= 0:
            return start + k + 1
        pos = start
    return 0
