"""``adp-ti bench batch``: batch planning throughput on the paper scenes.

For each scene, the same seeded queries (``adp_ti.batch.make_queries``) are planned by

* the sequential loop: ``Planner.plan`` on one query after the other (this process);
* the ``local`` engine (this process, the same warm planner);
* the ``processes`` engine with 1 and 2 workers (each worker: cores // workers Taichi
  threads);
* the ``ray`` engine with 2 actors on a local Ray (skipped, with a note, when Ray is not
  installed);
* start-up included: the ``processes`` engine (a pool per call; this process plans
  too, and alone: ``caller_plans=False``) and a reused :class:`~adp_ti.batch.Pool`
  (first and second call) with the largest worker count, against the loop, with the
  start-up hidden behind this process's own planning (:func:`measure_pool`).

Every planner gets the same deterministic budget, ``max_expansions`` (default 20,000,
many times a typical query's) and no binding time budget: the few queries that search
long would otherwise set the figures rather than the engines, and a time-out by the
clock would differ between engines (``--default-options`` then plans the same queries
with no expansion cap).

Plans per second count the planning only: the engines' set-up (spawning workers,
Taichi start-up, kernel compilation, the planner's soft walls) is timed apart and
printed as ``set-up s``; the first chunk is held back until every worker is ready.
Every engine's results must agree with the sequential loop's: the same status, the
same cost (relative 1e-9) and the same path length (relative 1e-9, same number of
points).  The sweep plans the first 64 queries (``--sweep-n``) in groups of k with the
``local`` engine (k = 1, 2, 4, ... 64), each k on a fresh warm planner, and prints
plans/s against k.
"""

from __future__ import annotations

import math
import os
import time

from tqdm import tqdm

REL = 1e-9


def _agree(ref, got) -> list[str]:
    """Differences between two result lists (empty when they agree)."""
    bad = []
    for a, b in zip(ref, got):
        if a.status != b.status:
            bad.append(f"{a.id}: status {a.status} vs {b.status}")
        elif a.ok:
            if not math.isclose(a.cost, b.cost, rel_tol=REL, abs_tol=0.0):
                bad.append(f"{a.id}: cost {a.cost!r} vs {b.cost!r}")
            elif not math.isclose(a.length_m, b.length_m, rel_tol=REL, abs_tol=1e-12):
                bad.append(f"{a.id}: length {a.length_m!r} vs {b.length_m!r}")
            elif a.poses is not None and b.poses is not None and a.poses.shape != b.poses.shape:
                bad.append(f"{a.id}: {a.poses.shape[0]} vs {b.poses.shape[0]} points")
    if len(ref) != len(got):
        bad.append(f"{len(ref)} vs {len(got)} results")
    return bad


def _timed(fn):
    """(results, set-up s, planning s) of fn(on_started)."""
    marks = {}
    t0 = time.perf_counter()

    def started():
        marks.setdefault("started", time.perf_counter())

    res = fn(started)
    t1 = time.perf_counter()
    ts = marks.get("started", t0)
    return res, ts - t0, t1 - ts


def measure_scene(density="high", n=256, seed=0, workers=(1, 2), ray_workers=2, sweep=(1, 2, 4, 8, 16, 32, 64),
                  sweep_n=64, echo=print, max_expansions=20_000) -> dict:
    from ..batch import BatchResult, make_queries, plan_many
    from ..batch.local import run_local
    from ..planner import Planner
    from ..scenes import paper_scene

    terrain = paper_scene(density)
    # an expansion budget (deterministic) and a time budget that never binds: every
    # engine then returns the same result for every query, time-outs included
    opts = dict(max_expansions=max_expansions, max_time_s=3600.0)
    base = Planner(terrain, **opts).prepare()
    queries = make_queries(terrain, n + 1, seed=seed, planner=base)
    warm, queries = queries[-1], queries[:-1]

    def fresh():
        """A warm planner (kernels compiled, soft walls and tables built) whose caches of
        per-goal cost maps hold none of the measured queries' goals: every engine and
        every sweep point pays for its heuristics, as the workers do."""
        p = Planner(terrain, **opts).prepare()
        p.plan(warm.start, warm.goal)
        return p

    planner = fresh()
    rows = []

    # the sequential loop
    t0 = time.perf_counter()
    seq = [BatchResult.from_plan(q, planner.plan(q.start, q.goal))
           for q in tqdm(queries, desc=f"{density}: sequential", leave=False, disable=None)]
    t_seq = time.perf_counter() - t0
    rows.append({"engine": "sequential loop", "workers": None, "setup_s": 0.0, "plan_s": t_seq,
                 "agree": None})

    def add(engine, w, fn):
        res, setup, plan_s = _timed(fn)
        bad = _agree(seq, res)
        rows.append({"engine": engine, "workers": w, "setup_s": setup, "plan_s": plan_s, "agree": not bad,
                     "disagree": bad[:3], "n_disagree": len(bad)})

    local_planner = fresh()
    add("local", None, lambda st: plan_many(terrain, queries, engine="local", planner=local_planner,
                                            on_started=st))
    for w in workers:
        add("processes", w, lambda st, w=w: plan_many(terrain, queries, engine="processes", workers=w,
                                                      on_started=st, start_together=True, **opts))
    ray_note = None
    if ray_workers:
        try:
            import ray
        except ImportError:
            ray_note = 'ray: skipped (not installed; pip install "adp-ti[ray]")'
        else:
            started_here = not ray.is_initialized()
            if started_here:
                ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                         logging_level="error")
            try:
                add("ray", ray_workers, lambda st: plan_many(terrain, queries, engine="ray",
                                                             workers=ray_workers, on_started=st,
                                                             start_together=True, **opts))
            finally:
                if started_here:
                    ray.shutdown()
    for r in rows:
        r["plans_per_s"] = n / max(r["plan_s"], 1e-9)
        r["ratio"] = r["plans_per_s"] / rows[0]["plans_per_s"]
    pool_rows = measure_pool(terrain, queries, opts, max(workers), seq, t_seq) if workers else []

    # plans/s against the number of interleaved queries (local engine)
    sw = []
    sub = queries[:min(sweep_n, n)]
    for k in sweep:
        if k > len(sub):
            continue
        planner = fresh()
        t0 = time.perf_counter()
        for a in tqdm(range(0, len(sub), k), desc=f"{density}: sweep k={k}", leave=False, disable=None):
            run_local(planner, sub[a:a + k], lambda i, r: None, max_active=k)
        sw.append((k, len(sub) / (time.perf_counter() - t0)))
    return {"scene": terrain.name, "n": n, "success": sum(r.ok for r in seq), "rows": rows,
            "sweep": sw, "sweep_n": len(sub), "ray_note": ray_note, "pool": pool_rows}


def measure_pool(terrain, queries, opts, workers, seq, t_seq) -> list:
    """Start-up included, on a warm kernel cache, against the sequential loop on a warm
    planner (``t_seq``, its set-up not counted):

    * ``plan_many(processes)``: the hybrid engine as ``plan_many`` runs it (this process
      plans at once, at most ``workers`` workers are started where the batch repays them
      and join when ready; a pool made and closed per call);
    * ``... workers alone``: ``caller_plans=False``, the ``workers`` processes alone
      (the engine before this process planned too);
    * a reused :class:`~adp_ti.batch.Pool` of ``workers``: its first call counts the
      pool's creation (its workers start while this process plans), its second call
      starts nothing.

    Rows: engine, workers, start-up s (until planning starts: at once where this process
    plans, else until every worker is ready), total s, agreement with ``seq``; a hybrid
    row's ``split`` says who planned what, which workers started and how much of their
    start-up ran while this process planned (``startup_hidden_s``)."""
    from ..batch import Pool, plan_many
    from ..batch import processes as P

    n = len(queries)
    rows = [{"engine": "sequential loop", "workers": None, "startup_s": 0.0, "total_s": t_seq, "agree": None}]

    def add(engine, t0, mark, res, t1, split=None):
        bad = _agree(seq, res)
        rows.append({"engine": engine, "workers": workers, "startup_s": mark.get("s", t1) - t0,
                     "total_s": t1 - t0, "agree": not bad, "disagree": bad[:3], "n_disagree": len(bad),
                     "split": split})

    def split_of(st):
        return {k: st.get(k) for k in ("caller_queries", "worker_queries", "workers", "startup_hidden_s",
                                      "spawned", "worker_startup")}

    def started(mark):
        return lambda: mark.setdefault("s", time.perf_counter())

    mark: dict = {}
    t0 = time.perf_counter()
    res = plan_many(terrain, queries, engine="processes", workers=workers, progress=None,
                    on_started=started(mark), **opts)
    add("plan_many(processes)", t0, mark, res, time.perf_counter(), split_of(P.last_stats))
    mark = {}
    t0 = time.perf_counter()
    res = plan_many(terrain, queries, engine="processes", workers=workers, progress=None, caller_plans=False,
                    on_started=started(mark), **opts)
    add("... workers alone", t0, mark, res, time.perf_counter())
    mark = {}
    t0 = time.perf_counter()
    with Pool(terrain, workers, **opts) as pool:
        res = pool.plan_many(queries, progress=None, on_started=started(mark))
        t1 = time.perf_counter()
        add("Pool, 1st call", t0, mark, res, t1, split_of(pool.last_run))
        rows[-1]["worker_startup"] = pool.startup()
        mark = {}
        res = pool.plan_many(queries, progress=None, on_started=started(mark))
        add("Pool, 2nd call", t1, mark, res, time.perf_counter(), split_of(pool.last_run))
    for r in rows:
        r["plans_per_s"] = n / max(r["total_s"], 1e-9)
        r["ratio"] = t_seq / max(r["total_s"], 1e-9)
    return rows


def print_pool(m, echo=print) -> None:
    """The start-up-included table of :func:`measure_pool`."""
    if not m.get("pool"):
        return
    echo(f"start-up included (warm kernel cache), {m['n']} queries; the loop on a warm planner:")
    echo(f"{'engine':<20} {'workers':>7} {'start-up s':>10} {'total s':>8} {'plans/s':>9} {'x loop':>7} "
         f"{'agree':>6}")
    for r in m["pool"]:
        agree = "-" if r["agree"] is None else ("yes" if r["agree"] else f"NO ({r['n_disagree']})")
        echo(f"{r['engine']:<20} {r['workers'] or '-':>7} {r['startup_s']:>10.3f} {r['total_s']:>8.2f} "
             f"{r['plans_per_s']:>9.1f} {r['ratio']:>7.2f} {agree:>6}")
        for d in r.get("disagree", []):
            echo(f"  {r['engine']}: {d}")
    for r in m["pool"]:
        sp = r.get("split")
        if sp:
            echo(f"{r['engine']}: this process planned {sp['caller_queries']}, the workers "
                 f"{sp['worker_queries']} ({sp['workers']} started"
                 + (f" at {', '.join(f'{t:.2f}' for t in sp['spawned'])} s" if sp.get("spawned") else "")
                 + f"); start-up hidden behind this process's planning: {sp['startup_hidden_s'] or 0:.2f} s")
    for r in m["pool"]:
        ws = r.get("worker_startup")
        if ws:
            def each(key, ws=ws):
                return " / ".join(f"{w[key]:.2f}" for w in ws if w.get(key) is not None)

            echo(f"{r['engine']}: each worker's start-up {each('startup_s')} s (its CPU {each('cpu_s')} s, of "
                 f"which its planner {each('planner_cpu_s')} s); soft walls from this process: "
                 + ("yes" if all(w.get("soft_walls_from_parent") for w in ws) else "no"))


def run(n=256, densities=("low", "high"), workers=(1, 2), ray_workers=2, sweep=(1, 2, 4, 8, 16, 32, 64),
        seed=0, plot=None, echo=print, sweep_n=64, max_expansions=20_000, default_options=True) -> list:
    from ..evaluation import runtime

    info = runtime.info()
    out = []
    echo(f"batch planning, {n} seeded queries per scene (seed {seed}), at most {max_expansions:,} "
         "expansions per query (beyond: TIMED_OUT), no time budget; this process: arch "
         f"{info['arch_requested']}, {info['cpu_threads']} Taichi threads; {os.cpu_count()} cores")
    for density in densities:
        m = measure_scene(density, n, seed, workers, ray_workers, sweep, sweep_n, echo, max_expansions)
        out.append(m)
        echo("")
        echo(f"{m['scene']}: {m['n']} queries, {m['success']} solved by the sequential loop")
        echo(f"{'engine':<16} {'workers':>7} {'set-up s':>9} {'plan s':>8} {'plans/s':>9} {'x loop':>7} "
             f"{'agree':>6}")
        for r in m["rows"]:
            agree = "-" if r["agree"] is None else ("yes" if r["agree"] else f"NO ({r['n_disagree']})")
            echo(f"{r['engine']:<16} {r['workers'] or '-':>7} {r['setup_s']:>9.2f} {r['plan_s']:>8.2f} "
                 f"{r['plans_per_s']:>9.1f} {r['ratio']:>7.2f} {agree:>6}")
        for r in m["rows"]:
            for d in r.get("disagree", []):
                echo(f"  {r['engine']} {r['workers'] or ''}: {d}")
        by = {(r["engine"], r["workers"]): r for r in m["rows"]}
        if ("processes", 1) in by and ("processes", 2) in by:
            echo(f"processes 2 workers vs 1: {by[('processes', 2)]['plans_per_s'] / by[('processes', 1)]['plans_per_s']:.2f}x")
        if ("ray", 2) in by and ("processes", 2) in by:
            echo(f"ray 2 actors vs processes 2 workers: "
                 f"{by[('ray', 2)]['plans_per_s'] / by[('processes', 2)]['plans_per_s']:.2f}x")
        if m["ray_note"]:
            echo(m["ray_note"])
        print_pool(m, echo)
        if default_options:
            from .guidance import default_options_batch

            m["default_options"] = default_options_batch(density, n, seed, echo=echo)
        if m["sweep"]:
            echo(f"local engine, {m['sweep_n']} queries planned k at a time:")
            echo("  k       " + " ".join(f"{k:>7}" for k, _ in m["sweep"]))
            echo("  plans/s " + " ".join(f"{v:>7.1f}" for _, v in m["sweep"]))
    if plot is not None and any(m["sweep"] for m in out):
        from ..plotting.batch import plot_interleave_sweep

        # k = 1 (one query at a time, the same subset) is the sweep's own reference
        fig = plot_interleave_sweep({m["scene"]: m["sweep"] for m in out}, plot,
                                    title=f"local engine: {out[0]['sweep_n']} queries, k at a time")
        echo(f"figure {fig}")
    return out
