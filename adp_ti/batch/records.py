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

A record (one line)::

    {"id": "q00007", "status": "SUCCESS", "error_code": null, "error_msg": null,
     "time_s": 0.051, "expansions": 412, "length_m": 163.2, "cost": 201.7,
     "start": [x, y, yaw_rad], "goal": [x, y, yaw_rad], "poses": [[x, y, yaw_rad], ...]}

``time_s`` is the planning time charged to the query (heuristic + search + analytic
shots; engines that interleave queries share wall time between them, so the wall time
of one query is not defined); ``cost`` is the path's cost under the weights the search
used; ``poses`` is the path at sub-step spacing (``[]`` on failure; ``null`` when the
writer was told not to store poses).
"""

from __future__ import annotations

import json
import math
import os
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import AdpError, ResultFileError

SUCCESS = "SUCCESS"
INTERNAL_ERROR = "INTERNAL_ERROR"
WORKER_DIED = "WORKER_DIED"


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
    return s.value if hasattr(s, "value") else str(s)


@dataclass
class BatchResult:
    """One query's outcome (see the module docstring for the fields' meaning).

    ``path`` is the :class:`~adp_ti.path.Path` when the engine returned it (the
    ``local`` and ``processes`` engines do; a record read back from a file has only
    ``poses``)."""

    id: str
    status: str
    error_msg: Optional[str]
    time_s: float
    expansions: int
    length_m: Optional[float]
    cost: Optional[float]
    start: tuple
    goal: tuple
    poses: Optional[np.ndarray] = None
    path: object = None
    stats: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == SUCCESS

    @property
    def error_code(self) -> Optional[str]:
        return None if self.ok else self.status

    @classmethod
    def from_plan(cls, query, res, keep_path: bool = True) -> "BatchResult":
        """From a :class:`~adp_ti.planner.PlanResult` or a :class:`PlanFailure`."""
        st = dict(res.stats or {})
        status = _status_code(res.status)
        time_s = float(st.get("time_heuristic_s", 0.0) + st.get("time_search_s", 0.0)
                       + st.get("time_shot_s", 0.0))
        length = cost = poses = None
        path = res.path
        if status == SUCCESS and path is not None:
            length = float(path.length_m)
            cost = float(path.cost(res.weights))
            poses = np.asarray(path.poses, dtype=np.float64)
        elif path is not None and len(path):  # a partial path (time-out): its poses
            poses = np.asarray(path.poses, dtype=np.float64)
        return cls(query.id, status, res.message or None, time_s, int(st.get("expansions", 0)),
                   length, cost, tuple(query.start), tuple(query.goal), poses,
                   path if keep_path else None, st)

    def to_record(self, poses: bool = True) -> dict:
        d = {
            "id": self.id,
            "status": self.status,
            "error_code": self.error_code,
            "error_msg": self.error_msg,
            "time_s": round(self.time_s, 6),
            "expansions": self.expansions,
            "length_m": self.length_m,
            "cost": self.cost,
            "start": [float(v) for v in self.start],
            "goal": [float(v) for v in self.goal],
        }
        if poses:
            d["poses"] = [] if self.poses is None else np.round(self.poses, 6).tolist()
        else:
            d["poses"] = None
        return d

    @classmethod
    def from_record(cls, d: dict) -> "BatchResult":
        p = d.get("poses")
        return cls(d["id"], d["status"], d.get("error_msg"), float(d.get("time_s", 0.0)),
                   int(d.get("expansions", 0)), d.get("length_m"), d.get("cost"),
                   tuple(d.get("start") or ()), tuple(d.get("goal") or ()),
                   None if p is None else np.asarray(p, dtype=np.float64).reshape(-1, 3))


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean(v):
    # JSON has no NaN / inf: null
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


# ---- the file ---------------------------------------------------------------------------


def _valid_end(path: Path) -> int:
    """Byte length of the file up to and including its last newline (0 when none)."""
    size = path.stat().st_size
    if size == 0:
        return 0
    with open(path, "rb") as fh:
        pos = size
        block = 1 << 16
        while pos > 0:
            start = max(0, pos - block)
            fh.seek(start)
            chunk = fh.read(pos - start)
            k = chunk.rfind(b"\n")
            if k >= 0:
                return start + k + 1
            pos = start
    return 0


def read_records(path, *, tolerate_torn: bool = True) -> list[dict]:
    """The records of a result file, in file order.  A last line without its newline (a
    write cut by SIGKILL or a full disk) is dropped; any other line that is not a record
    is a :class:`ResultFileError` naming the line."""
    path = Path(path)
    if not path.exists():
        return []
    if path.is_dir():
        raise ResultFileError(f"{path} is a directory; --out must be a file (results.jsonl)")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ResultFileError(f"cannot read {path}: {exc}") from None
    lines = data.split(b"\n")
    torn = lines[-1]  # b"" when the file ends with a newline
    lines = lines[:-1]
    out = []
    for n, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            d = json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            raise ResultFileError(f"{path}: line {n} is not a JSON record; this is not a batch result "
                                  "file (choose another --out, or delete it to start over)") from None
        if not isinstance(d, dict) or "id" not in d or "status" not in d:
            raise ResultFileError(f"{path}: line {n} is not a batch record (no 'id'/'status'); choose "
                                  "another --out, or delete it to start over")
        out.append(d)
    if torn.strip() and not tolerate_torn:
        raise ResultFileError(f"{path}: the last line is incomplete")
    return out


class RecordWriter:
    """Append records to a JSON-lines file, one durable line per result.

    Opening truncates a torn last line (left by a killed writer), so the file stays a
    sequence of whole records.  ``write`` appends one line, flushes it and fsyncs the
    file (``fsync=False`` skips the fsync: faster, and a power cut may then lose the
    last lines, never corrupt earlier ones)."""

    def __init__(self, path, *, poses: bool = True, fsync: bool = True):
        self.path = Path(path)
        self.poses, self.fsync = poses, fsync
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            end = _valid_end(self.path)
            if end != self.path.stat().st_size:
                with open(self.path, "r+b") as fh:
                    fh.truncate(end)
        self._fh = open(self.path, "ab")

    def write(self, result: BatchResult) -> None:
        d = {k: _clean(v) for k, v in result.to_record(self.poses).items()}
        line = json.dumps(d, separators=(",", ":"), default=_json_default, allow_nan=False)
        self._fh.write(line.encode() + b"\n")
        self._fh.flush()
        if self.fsync:
            os.fsync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
