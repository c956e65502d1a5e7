"""A reusable pool of planning worker processes on this machine.

::

    from adp_ti.batch import Pool

    with Pool(terrain, workers=2, max_time_s=10) as pool:   # workers start here
        first = pool.plan_many(queries)
        second = pool.plan_many(more_queries)               # the same warm workers

* A pool starts its workers once and keeps them, with their Taichi runtimes, compiled
  kernels, planners and the shared terrain, until :meth:`Pool.close` (the end of the
  ``with`` block): a second ``plan_many`` call starts nothing.
* Each worker is a fresh interpreter running the package's own entry point
  (``python -c "from adp_ti.batch.pool import ..."``, a new session, its stdout sent
  to the null device): it never imports the caller's ``__main__`` module, so a script
  needs no ``if __name__ == "__main__":`` guard, and it is never a fork of a process
  whose Taichi runtime is running.
* The terrain is written once as ``.npy`` layers in a folder ``adp_ti_batch_<pid>_*``
  of the temporary directory, with an ``owner.json`` (the owner's pid and start time);
  every worker memory-maps it read-only.  Where the pool's process already runs Taichi
  on the CPU, it adds the small map's soft walls (``soft_walls.npy``,
  :func:`_soft_walls_for_workers`), which the workers adopt instead of computing them.  The folder is removed by :meth:`Pool.close`
  (after an error or Ctrl-C too), by the pool's SIGTERM handler, or, when the owner was
  killed with SIGKILL, by its workers, which notice the closed pipe or their new parent
  and exit quietly.  A new pool removes the folders of owners that no longer run.
* ``plan_many(engine="processes")`` makes a pool for the one call
  (:func:`adp_ti.batch.processes.run_processes`).
"""

from __future__ import annotations

import contextvars
import itertools
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from collections import deque
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from ..errors import ConfigError, WorkerDied
from ..validation import positive_int
from .chunks import region_order, split_chunks
from .local import caller_can_plan, plan_chunk, portable_error, start_planner
from .records import INTERNAL_ERROR, WORKER_DIED, PlanFailure, worker_died
from .run import plan_many as _plan_many
from .shared_terrain import load_shared_terrain, share_terrain

TEMP_PREFIX = "adp_ti_batch_"
OWNER_FILE = "owner.json"
#: Seconds between a worker's checks that its parent still runs.
WATCHDOG_S = 0.5
# testing hook: the first worker to remove the file this names SIGKILLs itself during its
# start-up, just before it would report ready (_start_fault)
START_FAULT_ENV = "ADP_TI_BATCH_FAULT_AT_START"

_current = contextvars.ContextVar("adp_ti_pool", default=None)  # the pool plan_many runs on
_live: "weakref.WeakSet[Pool]" = weakref.WeakSet()
_sigterm = {"installed": False, "previous": None}
_ids = itertools.count()


# ---- the shared terrain's folder ----------------------------------------------------------


def _start_time(pid: int) -> Optional[str]:
    """The start time (clock ticks since boot) of process ``pid``, or None where it does
    not run or /proc is missing."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]


def _alive(pid: int, start: Optional[str]) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    now = _start_time(pid)
    return start is None or now is None or now == start  # a reused pid is another process


def clean_stale_folders(base=None) -> list:
    """Remove the shared-terrain folders (``adp_ti_batch_*`` with an ``owner.json``) of
    owners that no longer run (killed with SIGKILL before they could clean up); returns
    the folders removed.  Folders without an owner file, or of a live owner, are kept."""
    base = Path(base or tempfile.gettempdir())
    removed = []
    try:
        candidates = list(base.glob(TEMP_PREFIX + "*"))
    except OSError:
        return removed
    for d in candidates:
        try:
            owner = json.loads((d / OWNER_FILE).read_text())
            pid, start = int(owner["pid"]), owner.get("start")
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if not _alive(pid, start):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def _make_folder(terrain) -> Path:
    clean_stale_folders()
    folder = Path(tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{os.getpid()}_"))
    try:
        (folder / OWNER_FILE).write_text(json.dumps({"pid": os.getpid(), "start": _start_time(os.getpid())}))
        share_terrain(terrain, folder)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return folder


SOFT_WALLS_FILE = "soft_walls.npy"
_prep_lock = threading.Lock()  # pools made at once in several threads: one Taichi user at a time


def _soft_walls_for_workers(folder, planner_kwargs: dict) -> Optional[str]:
    """Write the whole map's soft walls, as every worker's first query would compute
    them, into the shared ``folder`` and return the file's name; or None where this
    process should not make them.

    Made here only where it is cheap and exact: a map small enough that each worker's
    first query computes every cell (``HeuristicBuilder.SMALL_MAP_CELLS``: one whole-map
    window), on the shared terrain itself, by a planner of the workers' arguments, and
    only when this process already runs Taichi on the CPU and the workers will too (so
    nothing here is initialised on a worker's behalf, and the kernel and its inputs are
    the workers' own), from the main thread (not beside another thread's kernels).  Each
    worker then neither loads the soft-wall kernel nor does its work on its first
    query."""
    from ..evaluation import runtime

    kw = dict(planner_kwargs)
    info = runtime.info()
    if (not info["initialised"] or info["arch"] not in runtime.CPU_ARCH_NAMES
            or str(kw.pop("arch", None) or os.environ.get("ADP_TI_ARCH") or "cpu").lower() != "cpu"
            or kw.get("evaluator", "taichi") != "taichi" or not kw.get("terrain_walls", True)
            or threading.current_thread() is not threading.main_thread()):
        return None
    kw.pop("threads", None)  # the verdicts do not depend on it
    from ..heuristics import HeuristicBuilder

    try:
        from ..planner import Planner

        terrain = load_shared_terrain(folder)
        if terrain.shape[0] * terrain.shape[1] > HeuristicBuilder.SMALL_MAP_CELLS:
            return None
        with _prep_lock:
            planner = Planner(terrain, **kw)
            soft = planner.soft_walls()
        if soft is None:
            return None
        np.save(Path(folder) / SOFT_WALLS_FILE, np.ascontiguousarray(soft, dtype=bool), allow_pickle=False)
    except Exception:  # noqa: BLE001 - bad arguments: each worker raises its own typed error
        return None
    return SOFT_WALLS_FILE


def _soft_walls_from(planner, folder, planner_kwargs: dict) -> Optional[str]:
    """As :func:`_soft_walls_for_workers`, from this process's own ``planner`` of the same
    terrain and arguments (the caller of a hybrid batch): its whole-map soft walls,
    which it has made or will make anyway, written for the workers to adopt."""
    from ..evaluation import runtime
    from ..heuristics import HeuristicBuilder

    kw = dict(planner_kwargs)
    info = runtime.info()
    if (not info["initialised"] or info["arch"] not in runtime.CPU_ARCH_NAMES
            or kw.get("evaluator", "taichi") != "taichi" or not kw.get("terrain_walls", True)
            or threading.current_thread() is not threading.main_thread()):
        return None
    H, W = planner.terrain.shape
    if H * W > HeuristicBuilder.SMALL_MAP_CELLS:
        return None
    soft = planner.soft_walls()
    if soft is None:
        return None
    np.save(Path(folder) / SOFT_WALLS_FILE, np.ascontiguousarray(soft, dtype=bool), allow_pickle=False)
    return SOFT_WALLS_FILE


def _adopt_soft_walls(planner, folder, name) -> bool:
    """A worker takes the soft walls its parent wrote (``name`` in the shared folder)."""
    if name is None:
        return False
    soft = np.load(Path(folder) / name, allow_pickle=False)
    return bool(planner.heuristics.adopt_soft_walls(soft))


# ---- the worker process ---------------------------------------------------------------------

_WORKER_CODE = ("import sys; sys.path.insert(0, sys.argv[2]); "
                "from adp_ti.batch.pool import _worker_entry; _worker_entry()")


def _worker_entry() -> None:
    """A worker's main (``python -c _WORKER_CODE FD PACKAGE_ROOT``): quiet when its parent
    goes away, whatever it is doing."""
    conn = Connection(int(sys.argv[1]))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    cfg = {}
    try:
        sys.path[:0] = [p for p in conn.recv() if p not in sys.path]  # a list of str
        cfg = pickle.loads(conn.recv_bytes())
        _serve(conn, cfg)
    except (EOFError, OSError):  # the parent closed its end without a stop message: it is gone
        _orphaned(cfg)
    except BaseException:  # noqa: BLE001 - a failure with the parent gone: nobody to tell
        if _parent_gone(cfg):
            _orphaned(cfg)
        raise
    os._exit(0)


def _parent_gone(cfg) -> bool:
    return "parent" in cfg and os.getppid() != cfg["parent"]


def _orphaned(cfg) -> None:
    """The parent died: remove the shared terrain (another worker may have already) and
    exit at once, without a traceback."""
    if cfg.get("folder"):
        shutil.rmtree(cfg["folder"], ignore_errors=True)
    os._exit(0)


def _watchdog(cfg) -> None:
    while True:
        time.sleep(WATCHDOG_S)
        if _parent_gone(cfg):  # re-parented while planning a long query
            _orphaned(cfg)


def _serve(conn, cfg) -> None:
    threading.Thread(target=_watchdog, args=(cfg,), daemon=True, name="adp-ti-watchdog").start()
    try:
        try:
            kwargs = pickle.loads(cfg["planner_kwargs"])
        except Exception as exc:  # noqa: BLE001 - a class of the caller's main script, ...
            raise ConfigError(f"the planner arguments cannot be read in a worker process ({type(exc).__name__}: "
                              f"{exc}); define their classes in an importable module, not in the main "
                              "script") from None
        terrain = load_shared_terrain(cfg["folder"])
        cpu0 = time.process_time()
        planner = start_planner(terrain, kwargs, threads=cfg["threads"])
        cpu_planner = time.process_time() - cpu0
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("init_error", portable_error(exc)))
        return
    # the parent's per-terrain preparation, announced once it is made (while this worker
    # started): the name of the soft walls' file in the shared folder, or None
    name = conn.recv()
    try:
        adopted = _adopt_soft_walls(planner, cfg["folder"], name)
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("init_error", portable_error(exc)))
        return
    _start_fault()
    conn.send(("ready", os.getpid(), {"cpu_s": time.process_time(), "planner_cpu_s": cpu_planner,
                                      "soft_walls_from_parent": bool(adopted)}))
    while True:
        msg = conn.recv()
        if msg is None:  # the parent's stop message
            return
        chunk_id, items = msg
        plan_chunk(planner, items, lambda index, res, chunk_id=chunk_id: conn.send(("result", chunk_id, index, res)),
                   fault_hook=True)
        conn.send(("done", chunk_id))


def _start_fault() -> None:
    """Testing hook (fault injection): with ``$ADP_TI_BATCH_FAULT_AT_START`` naming a
    file, the first worker that removes it SIGKILLs itself just before it would report
    ready, as a worker that crashes during its start-up."""
    flag = os.environ.get(START_FAULT_ENV)
    if not flag:
        return
    try:
        os.remove(flag)
    except OSError:
        return
    os.kill(os.getpid(), signal.SIGKILL)


_PENDING = object()  # the parent's preparation is still being made


class _Worker:
    def __init__(self, folder, planner_kwargs: bytes, threads: int, prep=_PENDING):
        self.t_start = time.perf_counter()
        self.startup_s: Optional[float] = None  # from the start to its ready message
        self.stats: dict = {}  # what its ready message said (cpu_s, soft_walls_from_parent)
        parent, child = _socketpair()
        root = str(Path(__file__).resolve().parents[2])  # the folder holding the adp_ti package
        try:
            self.proc = subprocess.Popen([sys.executable, "-c", _WORKER_CODE, str(child.fileno()), root],
                                         pass_fds=(child.fileno(),), stdin=subprocess.DEVNULL,
                                         stdout=subprocess.DEVNULL, start_new_session=True)
        finally:
            child.close()
        self.conn = parent
        self.ready = False
        self.dead = False
        self.chunk = None  # the chunk id being planned
        self.outstanding: set = set()  # its query indices without a result yet
        try:
            parent.send([p for p in sys.path if isinstance(p, str)])
            parent.send_bytes(pickle.dumps({"folder": str(folder), "threads": threads, "parent": os.getpid(),
                                            "planner_kwargs": planner_kwargs}))
        except OSError:
            self.dead = True
        self.prep_sent = False
        if prep is not _PENDING:
            self.send_prep(prep)

    def send_prep(self, name) -> None:
        """The parent's preparation (:func:`_soft_walls_for_workers`: a file name in the
        shared folder, or None), which the worker waits for once its planner is built."""
        self.prep_sent = True
        try:
            self.conn.send(name)
        except (OSError, ValueError):  # it died: its closed pipe tells the pool
            pass

    def give(self, chunk_id, items) -> bool:
        try:
            self.conn.send((chunk_id, items))
        except (OSError, ValueError):  # it died: the caller hands the chunk to another
            self.dead = True
            return False
        self.chunk = chunk_id
        self.order = [i for i, _ in items]  # the order the worker plans them in
        self.outstanding = {i for i, _ in items}
        return True

    def stop(self, timeout=5.0) -> None:
        if self.proc.poll() is None:
            if not self.prep_sent:  # stopped while the pool still prepared
                self.send_prep(None)
            try:
                self.conn.send(None)
            except (OSError, ValueError):
                pass
            _wait(self.proc, timeout)
        if self.proc.poll() is None:
            self.proc.terminate()
            _wait(self.proc, 2.0)
        if self.proc.poll() is None:  # pragma: no cover - a worker stuck in a kernel
            self.proc.kill()
            _wait(self.proc, 2.0)
        try:
            self.conn.close()
        except OSError:  # pragma: no cover
            pass

    def detail(self) -> str:
        code = self.proc.poll()
        if code is None:
            _wait(self.proc, 2.0)
            code = self.proc.poll()
        if code is None:
            return "its pipe broke"
        if code < 0:
            try:
                return f"killed by {signal.Signals(-code).name}"
            except ValueError:
                return f"killed by signal {-code}"
        return f"exit code {code}"


def _socketpair():
    import socket

    a, b = socket.socketpair()
    return Connection(a.detach()), Connection(b.detach())


def _wait(proc, timeout) -> None:
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        pass


# ---- SIGTERM: clean up, then die of it ----------------------------------------------------


def _on_sigterm(signum, frame):  # pragma: no cover - exercised in a subprocess by the tests
    for pool in list(_live):
        pool._abandon()
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)


def _install_sigterm() -> None:
    if _sigterm["installed"] or threading.current_thread() is not threading.main_thread():
        return
    try:
        if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
            return  # the application has its own handler: leave it
        signal.signal(signal.SIGTERM, _on_sigterm)
    except (ValueError, OSError):  # pragma: no cover
        return
    _sigterm["installed"] = True


def _uninstall_sigterm() -> None:
    if not _sigterm["installed"] or _live or threading.current_thread() is not threading.main_thread():
        return
    try:
        if signal.getsignal(signal.SIGTERM) is _on_sigterm:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    except (ValueError, OSError):  # pragma: no cover
        return
    _sigterm["installed"] = False


# ---- the pool -------------------------------------------------------------------------------


class Pool:
    """``workers`` planning processes on this machine, started once and reused.

    Args:
        terrain: an :class:`~adp_ti.Terrain` or a spec as ``adp-ti plan --terrain`` takes.
        workers: worker processes (default: the cores of this machine).
        threads: Taichi CPU threads per worker (default: cores // workers).
        start: start the workers now (default); False: none until a call asks for them
            (the pool ``plan_many(engine="processes")`` makes for one call, whose
            :class:`~adp_ti.batch.processes.Sizer` decides).
        caller_plans: whether this process plans beside the workers while fewer ready
            workers than cores plan (default yes; False: the workers alone).
        **planner_kwargs: :class:`~adp_ti.Planner` arguments (weights, mode, vehicle,
            max_time_s, max_expansions, ...), the same for every worker and every call.

    The workers start at once, in the background; :meth:`wait_ready` waits for them.
    Use the pool as a context manager, or call :meth:`close`.
    """

    def __init__(self, terrain, workers: Optional[int] = None, *, threads: Optional[int] = None,
                 max_start_failures: int = 3, start: bool = True, caller_plans: Optional[bool] = None,
                 **planner_kwargs):
        self.workers = (max(1, os.cpu_count() or 1) if workers is None
                        else positive_int(workers, "workers"))
        self.threads = (max(1, (os.cpu_count() or 1) // self.workers) if threads is None
                        else positive_int(threads, "threads"))
        if "cancel" in planner_kwargs:
            raise ConfigError("the processes engine cannot send a cancel callable to its workers; pass "
                              "cancel= to plan_many instead")
        try:
            self._kwargs = pickle.dumps(dict(planner_kwargs))
        except Exception as exc:  # noqa: BLE001 - lambdas, open files, ...
            raise ConfigError(f"the planner arguments must be picklable to reach the worker processes "
                              f"({type(exc).__name__}: {exc}); pass plain values or adp_ti objects") from None
        if isinstance(terrain, str):
            from ..io.specs import load_terrain_spec

            terrain = load_terrain_spec(terrain)
        self.terrain = terrain
        self.max_start_failures = max_start_failures
        self.caller_plans = caller_plans
        #: the cores this process and the workers share: this process plans beside the
        #: workers while fewer ready workers than this are planning
        self.cores = max(1, os.cpu_count() or 1)
        self._planner_kwargs = dict(planner_kwargs)
        self._caller = None  # this process's own planner (built at the first call that plans here)
        self.last_run: dict = {}  # how the last call went (see run)
        self._pool: list[_Worker] = []
        self._error: Optional[BaseException] = None
        self._start_failures = 0
        self._closed = False
        self._lock = threading.Lock()
        self.folder: Optional[Path] = None
        self._soft = _PENDING
        _live.add(self)
        _install_sigterm()
        if not start:  # workers started by run(), when a batch can repay them
            return
        self.folder = _make_folder(terrain)
        try:
            self._pool = [_Worker(self.folder, self._kwargs, self.threads) for _ in range(self.workers)]
            # while the workers start: what they would each compute on their first query
            self._soft = _soft_walls_for_workers(self.folder, planner_kwargs)
            for w in self._pool:
                w.send_prep(self._soft)
        except BaseException:
            self.close()
            raise

    # ---- lifetime ---------------------------------------------------------------------
    def __enter__(self) -> "Pool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - a pool the caller forgot to close
        try:
            self._abandon()
        except Exception:  # noqa: BLE001
            pass

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self, timeout: float = 5.0) -> None:
        """Stop the workers and remove the shared terrain.  A second Ctrl-C while this
        runs does not stop it half-way (the interrupt is raised once it is done)."""
        if self._closed:
            return
        self._closed = True
        interrupted = None
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)  # first: the workers hold it mapped
        for w in list(self._pool):
            try:
                w.stop(timeout if w.chunk is None else 0.2)
            except KeyboardInterrupt as exc:  # finish the clean-up first
                interrupted = exc
                w.proc.kill()
        self._pool = []
        _live.discard(self)
        _uninstall_sigterm()
        if interrupted is not None:
            raise interrupted

    def _abandon(self) -> None:
        """The fast clean-up (SIGTERM, a pool never closed): kill the workers, remove the folder."""
        if self._closed:
            return
        self._closed = True
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
        for w in self._pool:
            try:
                w.proc.kill()
            except OSError:  # pragma: no cover
                pass
        _live.discard(self)

    def pids(self) -> list:
        """The process ids of the live workers."""
        return [w.proc.pid for w in self._pool if not w.dead]

    def startup(self) -> list:
        """One dict per live worker that is ready: ``pid``, ``startup_s`` (from its start
        to its ready message, as this process saw it), ``cpu_s`` (the worker's CPU time
        until then), ``planner_cpu_s`` (of which its planner's construction: Taichi's
        start, the kernels from the offline cache, the terrain's upload) and
        ``soft_walls_from_parent`` (whether it took this process's soft walls instead
        of computing its own on its first query)."""
        return [{"pid": w.proc.pid, "startup_s": w.startup_s, **w.stats}
                for w in self._pool if w.ready and not w.dead]

    def wait_ready(self, timeout: Optional[float] = None) -> "Pool":
        """Wait until every worker is ready to plan (or raise the error of one that could
        not start)."""
        t0 = time.monotonic()
        while not all(w.ready for w in self._pool):
            self._poll(lambda *a: None, {}, 0.2)
            self._replace()
            if timeout is not None and time.monotonic() - t0 > timeout:
                raise WorkerDied(f"the pool's workers were not ready within {timeout:g} s")
        return self

    # ---- planning -----------------------------------------------------------------------
    def plan_many(self, queries: Sequence, *, chunk_size: Optional[int] = None, progress: bool = True,
                  on_result: Optional[Callable] = None, cancel: Optional[Callable[[], bool]] = None,
                  keep_paths: bool = True, on_started: Optional[Callable[[], None]] = None,
                  start_together: bool = False, caller_plans: Optional[bool] = None) -> list:
        """Plan ``queries`` on the pool's workers: the arguments and the results are those
        of :func:`adp_ti.batch.plan_many` (one :class:`BatchResult` per query, in order).
        ``caller_plans`` (default: the pool's, else yes): this process plans too while
        fewer ready workers than cores are planning (a new pool's first call)."""
        if self._closed:
            raise ConfigError("this Pool is closed; make a new one (with Pool(terrain) as pool: ...)")
        token = _current.set(self)
        try:
            return _plan_many(self.terrain, queries, engine="processes", workers=self.workers,
                             threads=self.threads, chunk_size=chunk_size, progress=progress,
                             on_result=on_result, cancel=cancel, keep_paths=keep_paths,
                             on_started=on_started, start_together=start_together,
                             caller_plans=self.caller_plans if caller_plans is None else caller_plans)
        finally:
            _current.reset(token)

    def _ensure_folder(self) -> Path:
        if self.folder is None:
            self.folder = _make_folder(self.terrain)
        return self.folder

    def caller_planner(self):
        """This process's own planner of the pool's terrain and arguments (built once)."""
        if self._caller is None:
            self._caller = start_planner(self.terrain, self._planner_kwargs)
        return self._caller

    def run(self, queries, on_result, *, chunk_size=None, cancel=None, start_together=False,
            on_started=None, caller_plans=None, caller=None, sizer=None, stop_late: bool = True,
            plan_tail: bool = True, on_startup: Optional[Callable[[float], None]] = None) -> None:
        """The engine's loop (:func:`adp_ti.batch.processes.run_processes`):
        ``on_result(index, PlanResult | PlanFailure)`` as results arrive.

        ``caller``: a planner of this process that plans chunks too (the hybrid loop,
        :meth:`_run_hybrid`); by default this pool's own (:meth:`caller_planner`) unless
        ``caller_plans`` is False, ``start_together`` is set or this process's Taichi
        runs on another arch.  ``sizer``: a :class:`~adp_ti.batch.processes.Sizer` that
        decides how many workers to start (a pool made with ``start=False``).  The
        engine's rules for the hybrid loop: ``stop_late`` (stop a starting worker that
        cannot be ready before this process would finish alone), ``plan_tail`` (with
        the queue empty, plan the last queries of a worker's chunk here too) and
        ``on_startup(seconds)`` (told each worker's measured start-up)."""
        if not self._lock.acquire(blocking=False):
            raise ConfigError("this Pool is already planning a batch (from another thread); one "
                              "plan_many at a time, or one Pool per thread")
        try:
            if self._closed:
                raise ConfigError("this Pool is closed; make a new one")
            queries = list(queries)
            if caller is None and caller_plans is not False and not start_together \
                    and threading.current_thread() is threading.main_thread() \
                    and caller_can_plan(self._planner_kwargs):
                caller = self.caller_planner()
            if caller is None and self._error is not None:
                raise self._error
            if not queries:
                return
            order = region_order(self.terrain, queries)
            pending = deque((next(_ids), c) for c in split_chunks([(i, queries[i]) for i in order],
                                                                    self.workers + (caller is not None),
                                                                    chunk_size))
            if caller is not None:
                self._run_hybrid(queries, pending, on_result, caller, sizer, cancel, on_started,
                                 stop_late=stop_late, steal=plan_tail, on_startup=on_startup)
                return
            self._ensure_folder()
            while len(self._pool) < self.workers:  # workers lost after an earlier batch
                self._pool.append(_Worker(self.folder, self._kwargs, self.threads, self._soft))
            mine = {cid for cid, _ in pending}
            hold, announced = start_together, False
            t0 = time.perf_counter()
            while True:
                if cancel is not None and cancel():
                    return  # the workers finish their chunks; their results are dropped
                if not announced and all(w.ready for w in self._pool):
                    announced, hold = True, False
                    if on_started is not None:
                        on_started()
                if not hold:
                    for w in self._pool:
                        if w.ready and w.chunk is None and pending:
                            chunk = pending.popleft()
                            if not w.give(*chunk):
                                pending.appendleft(chunk)  # it never reached the worker
                if not pending and not any(w.chunk in mine for w in self._pool):
                    break
                self._poll(on_result, mine, 1.0)
                self._replace(bool(pending))
            self.last_run = {"caller_queries": 0, "worker_queries": len(queries), "workers": len(self._pool),
                             "wall_s": time.perf_counter() - t0, "startup_hidden_s": 0.0}
        except BaseException:
            self.close(0.2)  # Ctrl-C or an error: no waiting for chunks in progress
            raise
        finally:
            self._lock.release()

    def _run_hybrid(self, queries, pending, on_result, caller, sizer, cancel, on_started, *,
                    stop_late: bool, steal: bool, on_startup) -> None:
        """This process plans chunks from ``pending`` with ``caller`` while a thread
        serves the workers (starts those the ``sizer`` asks for, or the pool's own, hands
        them chunks from the same queue, collects their results).  Every result is
        reported from this thread, once; a worker that cannot start (it dies, or its
        planner fails) is no loss: this process plans what the workers do not."""
        import queue as _queue

        n = len(queries)
        lk = threading.Lock()
        inbox: "_queue.SimpleQueue" = _queue.SimpleQueue()
        stop = threading.Event()
        mine = {cid for cid, _ in pending}
        done: set = set()
        wanted = [self.workers if sizer is None else 0]
        blocked = [self._error is not None]  # no (more) workers for this call
        problems: list = []
        crashed = threading.Event()
        stats = {"caller_queries": 0, "worker_queries": 0, "caller_busy_s": 0.0, "spawned": [],
                 "sizer": None}
        t0 = time.perf_counter()

        def serve():
            try:
                while not stop.is_set():
                    doomed = [w for w in self._pool if getattr(w, "doomed", False) and not w.ready]
                    for w in doomed:  # started, but the batch will end before they are ready
                        w.stop(0.1)
                        self._pool.remove(w)
                    want = wanted[0]
                    if not blocked[0] and not self._closed and len(self._pool) < want:
                        try:
                            self._ensure_folder()
                            while len(self._pool) < want:
                                self._pool.append(_Worker(self.folder, self._kwargs, self.threads, self._soft))
                                stats["spawned"].append(time.perf_counter())
                        except Exception as exc:  # noqa: BLE001 - no folder, no process: plan here
                            blocked[0] = True
                            problems.append(exc)
                    with lk:
                        for w in self._pool:
                            if w.ready and not w.dead and w.chunk is None and pending:
                                chunk = pending.popleft()
                                if not w.give(*chunk):
                                    pending.appendleft(chunk)
                    if not any(not w.dead for w in self._pool):
                        stop.wait(0.02)
                    else:
                        try:
                            self._poll(lambda i, r: inbox.put((i, r, "worker")), mine, 0.05)
                        except Exception as exc:  # noqa: BLE001 - a worker that cannot start
                            blocked[0] = True
                            problems.append(exc)
                    for w in self._pool:
                        if w.ready and w.startup_s is not None and not getattr(w, "noted", False):
                            w.noted = True
                            if on_startup is not None:
                                on_startup(w.startup_s)
                    with lk:
                        more = bool(pending)
                    self._replace(more and not blocked[0])
            except BaseException as exc:  # noqa: BLE001 - the caller plans what is left
                problems.append(exc)
                crashed.set()

        stolen: set = set()  # queries of a worker's chunk this process plans too (the tail)

        def report(i, res, who) -> None:
            if i in done:
                return
            if who == "worker" and i in stolen and getattr(res, "status", None) == WORKER_DIED:
                return  # this process is planning it: its result counts
            done.add(i)
            stats["worker_queries" if who == "worker" else "caller_queries"] += 1
            on_result(i, res)

        def deliver() -> None:
            while True:
                try:
                    i, res, who = inbox.get_nowait()
                except _queue.Empty:
                    return
                report(i, res, who)

        def cancelled() -> bool:
            deliver()
            return cancel is not None and cancel()

        def caller_may_plan() -> bool:
            ready = sum(1 for w in list(self._pool) if w.ready and not w.dead)
            return crashed.is_set() or ready < self.cores or (blocked[0] and ready == 0)

        if sizer is not None:
            sizer.start(time.perf_counter())
        th = threading.Thread(target=serve, name="adp-ti-pool-server", daemon=True)
        th.start()
        try:
            if on_started is not None:
                on_started()
            while len(done) < n:
                if cancelled():
                    return
                chunk = None
                if caller_may_plan():
                    with lk:
                        chunk = pending.popleft() if pending else None
                if chunk is not None:
                    _, items = chunk
                    tc = time.perf_counter()

                    def own(i, res):
                        if sizer is not None:  # first: a worker to start starts now
                            with lk:
                                left = sum(len(c) for _, c in pending)
                            now = time.perf_counter()
                            want = sizer.update(now, left)
                            if want > wanted[0]:
                                self._prepare_for_workers(caller)
                                wanted[0] = want
                            elif sizer.done >= 2 and stop_late:
                                # a worker that cannot be ready before this process would
                                # finish the rest alone only takes CPU from it: stopped
                                late = [w for w in list(self._pool) if not w.ready and not w.dead
                                        and not getattr(w, "doomed", False)
                                        and left * sizer.pace(now) < sizer.startup_s - (now - w.t_start)]
                                for w in late:
                                    w.doomed = True
                                if late:
                                    sizer.max = sizer.wanted = wanted[0] = max(0, wanted[0] - len(late))
                                    stats["stopped_late"] = stats.get("stopped_late", 0) + len(late)
                        report(i, res, "caller")
                        deliver()

                    plan_chunk(caller, items, own, cancel=cancelled)
                    stats["caller_busy_s"] += time.perf_counter() - tc
                    stats["caller_last"] = time.perf_counter()
                    if cancel is not None and cancel():
                        return
                    continue
                if chunk is None and caller_may_plan() and steal:
                    i = self._tail_query(mine, done, stolen)
                    if i is not None:
                        # nothing left in the queue, a worker still holds unplanned queries:
                        # this process plans the last of them too (first result counts; both
                        # equal planning alone), rather than wait idle for that worker
                        stolen.add(i)
                        tc = time.perf_counter()
                        plan_chunk(caller, [(i, queries[i])], lambda j, res: report(j, res, "caller"),
                                   cancel=cancelled)
                        stats["caller_busy_s"] += time.perf_counter() - tc
                        stats["caller_last"] = time.perf_counter()
                        stats["tail_taken"] = stats.get("tail_taken", 0) + 1
                        continue
                if crashed.is_set():  # the server is gone: what it held is planned here
                    with lk:
                        held = {i for _, c in pending for i, _ in c}
                        rest = [(i, queries[i]) for i in range(n) if i not in done and i not in held]
                        if rest:
                            pending.append((next(_ids), rest))
                    continue
                try:
                    i, res, who = inbox.get(timeout=0.05)
                except _queue.Empty:
                    continue
                report(i, res, who)
        finally:
            stop.set()
            th.join(5.0)
            t_end = time.perf_counter()
            # the workers' start-up that ran while this process planned: from the call's
            # start (or the worker's) to its ready message (or the call's end), up to the
            # end of this process's last chunk
            hidden = 0.0
            planned_until = stats.pop("caller_last", t0)
            for w in self._pool:
                ready_at = w.t_start + w.startup_s if w.startup_s is not None else t_end
                hidden += max(0.0, min(ready_at, planned_until) - max(w.t_start, t0))
            stats.update(wall_s=t_end - t0, workers=len(self._pool), startup_hidden_s=hidden,
                         worker_startup=[w.startup_s for w in self._pool if w.startup_s is not None],
                         soft_walls_from_parent=[bool(w.stats.get("soft_walls_from_parent"))
                                                 for w in self._pool if w.ready],
                         spawned=[round(t - t0, 3) for t in stats["spawned"]],
                         sizer=None if sizer is None else list(sizer.decisions),
                         problems=[f"{type(e).__name__}: {e}" for e in problems])
            self.last_run = stats
        if problems:
            import warnings

            warnings.warn(f"batch workers could not start or serve ({stats['problems'][0]}); this process "
                          "planned their share of the batch", RuntimeWarning, stacklevel=4)

    def _tail_query(self, mine, done, stolen):
        """The last query (in the order it would plan them) of a worker's chunk of this
        call that has no result yet and that this process is not planning: from the
        worker with the most such queries; None when there is none."""
        best, best_n = None, 0
        for w in list(self._pool):
            if w.dead or w.chunk not in mine:
                continue
            left = [i for i in list(getattr(w, "order", ())) if i in w.outstanding and i not in done
                    and i not in stolen]
            if len(left) > best_n:
                best, best_n = left[-1], len(left)
        return best

    def _prepare_for_workers(self, caller) -> None:
        """Before the first worker of a lazily started pool: the shared folder, and the
        soft walls of this process's planner for the workers to adopt (the
        small-map rule of :func:`_soft_walls_for_workers`)."""
        if self._soft is not _PENDING:
            return
        self._soft = None
        try:
            folder = self._ensure_folder()
            self._soft = _soft_walls_from(caller, folder, self._planner_kwargs)
        except Exception:  # noqa: BLE001 - the workers make their own
            self._soft = None

    def _poll(self, on_result, mine, timeout) -> None:
        by = {w.conn: w for w in self._pool if not w.dead}
        if not by:
            return
        for conn in wait(list(by), timeout=timeout):
            w = by[conn]
            self._drain(w, on_result, mine)
            if w.dead:
                if w.chunk in mine:
                    for index in sorted(w.outstanding):
                        on_result(index, worker_died(w.detail()))
                w.outstanding, w.chunk = set(), None
                if not w.ready:
                    self._start_failures += 1
                    if self._start_failures > self.max_start_failures:
                        self._error = WorkerDied(
                            f"batch workers keep dying at start-up ({self._start_failures} times, last "
                            f"{w.detail()}); their error is printed above; check that adp_ti imports "
                            "in this Python (python -c 'import adp_ti')")
                        raise self._error

    def _replace(self, needed: bool = True) -> None:
        alive = []
        for w in self._pool:
            if not w.dead:
                alive.append(w)
                continue
            w.stop(0.1)
            if needed and not self._closed:
                alive.append(_Worker(self.folder, self._kwargs, self.threads, self._soft))
        self._pool = alive

    def _drain(self, w: _Worker, on_result, mine) -> None:
        """Handle every message the worker has sent (also after it died)."""
        while True:
            try:
                if not w.conn.poll():
                    return
                msg = w.conn.recv()
            except Exception:  # noqa: BLE001 - EOF, or a message torn by the worker's death
                w.dead = True
                return
            kind = msg[0]
            if kind == "ready":
                w.ready = True
                w.startup_s = time.perf_counter() - w.t_start
                w.stats = msg[2] if len(msg) > 2 else {}
            elif kind == "result":
                _, chunk_id, index, res = msg
                if chunk_id in mine and index in w.outstanding:
                    w.outstanding.discard(index)
                    on_result(index, res)
            elif kind == "done":
                if msg[1] in mine:
                    for index in sorted(w.outstanding):  # pragma: no cover - run_local reports all
                        on_result(index, PlanFailure(INTERNAL_ERROR, "the worker finished its chunk "
                                                     "without a result for this query; a bug in adp_ti"))
                w.outstanding, w.chunk = set(), None
            elif kind == "init_error":
                err = msg[1]
                self._error = err if isinstance(err, BaseException) else WorkerDied(str(err))
                raise self._error


def current_pool() -> Optional[Pool]:
    """The pool that :meth:`Pool.plan_many` is running on (None outside one)."""
    return _current.get()


def _close_all_at_exit() -> None:  # pragma: no cover - interpreter shutdown
    for pool in list(_live):
        try:
            pool._abandon()
        except Exception:  # noqa: BLE001
            pass


import atexit  # noqa: E402

atexit.register(_close_all_at_exit)
