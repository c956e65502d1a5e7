"""The paper's experiments (Section 4, Tables 2 and 3, Figs. 11-28), reproduced.

:func:`run_experiments` plans the same seeded start/goal pairs with every planner and
scores every path with one metric suite (:func:`adp_ti.model.metrics.score_path`: the same path
evaluator, vehicle model and scoring weights for all):

* **comparison** on the low- and high-density paper scenes and on a real LiDAR tile (by
  default the one shipped with the package): traditional 2-D A*, FMT*, Informed RRT*
  (point masses on the 2-D map), ADP with the default weights and ADP with the fuzzy
  network's weights (task mode ``conveying``);
* **ablations** of the vehicle model on both paper scenes (ADP planned with a reduced model,
  then scored by the full one): the suspension replaced by a rigid plane fit through the
  four wheel contacts, no clearance check, no uncertainty / hazard terms;
* **task modes**: the four modes of the fuzzy network on the high-density scene, over
  seeded pairs whose straight line passes a hazard's general radius.

Outputs (in ``out``): one Markdown and one CSV table per block with mean +- std and the
95 % CI half-width, ``runs.csv`` with every run, ``report.md`` with every table, and the
figures of :mod:`adp_ti.plotting.experiments`.

How the reduced models are made without touching the planner (see docs/experiments.md):

* plane fit: a :class:`~adp_ti.Vehicle` with the centre of mass at the roll / pitch
  centre (z_m = 0) and springs so soft (k = 1 kN/m, free length raised to keep the same
  underbody offset) that no wheel can lift off; the suspension equations then give the
  least-squares plane through the four wheel contacts as the body plane and its angles
  Delta / (2 arm) -- a rigid plane fit with no load transfer and no lift-off test;
* no clearance check: ``CostParams(clearance_margin_m=-1000)`` (no pose scrapes);
* no uncertainty / hazard terms: weights with w_u = w_f = 0 (lethal radii still reject).
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path as FsPath

import numpy as np

from .baselines import BASELINES, make_baseline
from .model.costs import DEFAULT_WEIGHTS, I_F, I_U, CostParams
from .errors import ConfigError, TerrainError
from .validation import is_integer, need
from .model.metrics import score_path, summarise
from .model.vehicle import Vehicle

#: The paper's Tables 2 and 3 (computation time in minutes, smoothness, obstacle distance
#: in metres; mean +- std; the 95 % CI half-widths are the same in every cell of the paper).
PAPER_TABLES = {
    "low": {"A*": (1.31, 0.45, 12.13), "FMT*": (0.56, 1.48, 8.75),
            "Informed RRT*": (2.05, 0.33, 15.14), "ADP": (1.45, 0.21, 18.25)},
    "high": {"A*": (1.47, 0.59, 5.14), "FMT*": (1.34, 1.39, 6.38),
             "Informed RRT*": (2.15, 0.51, 8.21), "ADP": (1.58, 0.46, 12.59)},
}
#: The paper's pass rates (Fig. 14): ADP against the traditional A*.
PAPER_PASS_RATE = {"ADP": 0.984, "A*": 0.816}

#: The ADP planners of the comparison; the baselines are the registered ones
#: (:data:`adp_ti.baselines.BASELINES`).
ADP_COMPARED = ("ADP", "ADP (fuzzy)", "ADP (smoothed)")


def comparison() -> tuple:
    """The planners of the comparison tables and figures, in order: every registered
    baseline, then :data:`ADP_COMPARED` (the one list; the experiments hand it to
    :mod:`adp_ti.plotting.experiments`)."""
    return (*BASELINES.names(), *ADP_COMPARED)


#: The comparison's planners when this module was imported: A*, FMT*, Informed RRT*, ADP,
#: ADP (fuzzy).
COMPARISON = comparison()
ABLATIONS = ("ADP", "ADP plane fit", "ADP no clearance", "ADP no u/f terms")
MODES = ("conveying", "reconnaissance", "sweeping", "takeoff_landing")
#: The real LiDAR tile shipped in ``adp_ti/data`` and ``ExperimentConfig.real_terrain``'s
#: default, which stands for it (see :func:`default_real_terrain`).
SAMPLE_TILE = "autzen_trim.las"
DEFAULT_REAL = "default"

#: (metric key, column label, format) of the tables.
COLUMNS = (
    ("time_s", "time [s]", "{:.3f}"),
    ("smoothness", "smoothness [1/m²]", "{:.4f}"),
    ("mean_obstacle_dist_m", "mean obst. dist [m]", "{:.2f}"),
    ("min_obstacle_dist_m", "min obst. dist [m]", "{:.2f}"),
    ("min_hazard_dist_m", "min hazard dist [m]", "{:.2f}"),
    ("pass_rate", "pass rate", "{:.3f}"),
    ("interference_share", "interference share", "{:.3f}"),
    ("length_m", "length [m]", "{:.1f}"),
    ("gear_shifts", "gear shifts", "{:.2f}"),
    ("max_abs_pitch_deg", "max |pitch| [°]", "{:.1f}"),
    ("max_abs_roll_deg", "max |roll| [°]", "{:.1f}"),
    ("min_clearance_m", "min clearance [m]", "{:.3f}"),
    ("max_steer_deg", "max steer [°]", "{:.1f}"),
    ("max_steer_rate_rad_per_m", "max steer rate [rad/m]", "{:.2f}"),
    ("final_turn_radius_m", "final turn radius [m]", "{:.1f}"),
)
MODE_COLUMNS = (
    ("total_heading_change_rad", "heading change [rad]", "{:.2f}"),
    ("gear_shifts", "gear shifts", "{:.2f}"),
    ("bump", "bump", "{:.2f}"),
    ("mean_hazard_dist_m", "mean hazard dist [m]", "{:.2f}"),
    ("min_hazard_dist_m", "min hazard dist [m]", "{:.2f}"),
    ("min_lethal_margin_m", "min lethal margin [m]", "{:.2f}"),
    ("mean_obstacle_dist_m", "mean obst. dist [m]", "{:.2f}"),
    ("pass_rate", "pass rate", "{:.3f}"),
    ("length_m", "length [m]", "{:.1f}"),
    ("time_s", "time [s]", "{:.3f}"),
)


@dataclass
class ExperimentConfig:
    """Settings of a run (all recorded in ``summary.json``).

    Attributes:
        runs: start/goal pairs per scene (the paper: 20).
        quick: a few pairs and small sampling budgets (CI); ``runs`` is capped at 2.
        seed: seed of the pairs and of OMPL.
        min_pair_dist_m: the straight distance of a pair is at least this.
        fmt_samples, rrt_iterations, sampling_time_limit_s: the OMPL budgets.
        adp_time_limit_s: the ADP planner's time budget per query.
        real_terrain: a point-cloud / DEM file for the real-terrain block; ``"default"``
            (the default): the Autzen tile shipped in ``adp_ti/data`` (:func:`default_real_terrain`)
            on the paper-sized scenes, none on ``small`` ones; None: skipped (said in one line).
        real_resolution_m: its grid resolution.
        real_runs: pairs on the real terrain (None: ``runs``).
        modes, ablations: run those blocks.
        scene_size: ``paper`` (the 100 m x 150 m scenes) or ``small`` (30 m x 30 m
            variants of :func:`adp_ti.scenes.small_scene`, for notebooks and tests).
    """

    runs: int = 20
    quick: bool = False
    seed: int = 1
    min_pair_dist_m: float = 60.0
    fmt_samples: int = 4000
    rrt_iterations: int = 5000
    sampling_time_limit_s: float = 10.0
    adp_time_limit_s: float = 30.0
    real_terrain: str | None = DEFAULT_REAL
    real_resolution_m: float = 0.5
    real_runs: int | None = None
    modes: bool = True
    ablations: bool = True
    scene_size: str = "paper"

    def __post_init__(self):
        need(self.scene_size in ("paper", "small"),
             f"scene_size must be 'paper' or 'small', got {self.scene_size!r}")
        need(is_integer(self.runs) and self.runs >= 1, f"runs must be an integer >= 1, got {self.runs!r}")
        need(is_integer(self.seed) and self.seed >= 1, f"seed must be an integer >= 1, got {self.seed!r}")
        self.runs, self.seed = int(self.runs), int(self.seed)
        if self.quick:
            self.runs = min(self.runs, 2)
            self.fmt_samples = min(self.fmt_samples, 1500)
            self.rrt_iterations = min(self.rrt_iterations, 1500)
            self.sampling_time_limit_s = min(self.sampling_time_limit_s, 3.0)
            self.adp_time_limit_s = min(self.adp_time_limit_s, 15.0)
            self.real_resolution_m = max(self.real_resolution_m, 1.0)
            self.real_runs = 1


def plane_fit_vehicle(v: Vehicle | None = None, stiffness_n_per_m: float = 1000.0) -> Vehicle:
    """The vehicle of the plane-fit ablation: z_m = 0 and springs too soft to lift a wheel,
    the same ground clearance and underbody offset (see the module docstring)."""
    v = v or Vehicle()
    l0 = v.weight_n / (4.0 * stiffness_n_per_m) + v.ground_clearance_m + v.underbody_offset_m
    return v.replace(com_height_m=0.0, spring_stiffness_n_per_m=stiffness_n_per_m,
                     spring_free_length_m=l0)


def no_uf_weights() -> np.ndarray:
    w = DEFAULT_WEIGHTS.copy()
    w[I_U] = 0.0
    w[I_F] = 0.0
    return w


def adp_planner(terrain, variant: str, time_limit_s: float):
    """The ADP planner of a named variant (``ADP``, ``ADP (fuzzy)``, an ablation, or
    ``mode:<name>``)."""
    from .planner import Planner

    # the paper's eight costs exactly: no reverse penalty (the experiments reproduce the
    # paper; the planner's default penalises reverse motion)
    opts = {"max_time_s": time_limit_s, "driving": "paper"}
    if variant == "ADP":
        return Planner(terrain, **opts)
    if variant == "ADP (fuzzy)":
        return Planner(terrain, mode="conveying", **opts)
    if variant == "ADP (smoothed)":  # the paper's costs and the smoother (docs/design.md, smoothing)
        return Planner(terrain, smooth=True, **opts)
    if variant == "ADP plane fit":
        return Planner(terrain, vehicle=plane_fit_vehicle(), **opts)
    if variant == "ADP no clearance":
        return Planner(terrain, cost_params=CostParams(clearance_margin_m=-1000.0), **opts)
    if variant == "ADP no u/f terms":
        return Planner(terrain, weights=no_uf_weights(), **opts)
    if variant.startswith("mode:"):
        return Planner(terrain, mode=variant[5:], **opts)
    raise ConfigError(f"unknown ADP variant {variant!r}")


def make_pairs(terrain, n: int, seed: int, min_dist_m: float, hazard_pairs: bool = False):
    """n seeded (start, goal) poses valid for the vehicle model and free on the point-mass
    map (so that every planner can start); ``hazard_pairs``: lines passing a hazard."""
    from .baselines import point_mass_grid
    from .bench.plan import random_queries

    from scipy import ndimage

    free = point_mass_grid(terrain)
    # the same connected region of the point-mass map and of the cells with room for the
    # vehicle's half width (a cheap screen against pairs no planner can join)
    lab_pm, _ = ndimage.label(free, structure=np.ones((3, 3)))
    roomy = free & (terrain.obstacle_distance_m > Vehicle().collision_half_width_m)
    lab_v, _ = ndimage.label(roomy, structure=np.ones((3, 3)))
    x0, x1, y0, y1 = terrain.extent_m
    span = math.hypot(x1 - x0, y1 - y0)
    d = min(min_dist_m, 0.5 * span)

    def cell(p):
        i, j = terrain.world_to_cell(p[0], p[1])
        return int(np.clip(i, 0, terrain.height - 1)), int(np.clip(j, 0, terrain.width - 1))

    def ok(s, g):
        (si, sj), (gi, gj) = cell(s), cell(g)
        return bool(free[si, sj] and free[gi, gj] and lab_pm[si, sj] == lab_pm[gi, gj]
                    and lab_v[si, sj] > 0 and lab_v[si, sj] == lab_v[gi, gj])

    def passes_hazard(s, g):
        ts = np.linspace(0.0, 1.0, 50)
        pts = s[None, :2] + ts[:, None] * (g[None, :2] - s[None, :2])
        return any(np.min(np.hypot(pts[:, 0] - h.x_m, pts[:, 1] - h.y_m)) < h.general_radius_m
                   for h in terrain.hazards)

    if hazard_pairs and not terrain.hazards:
        raise ConfigError(f"{terrain.name} has no hazards: pairs passing a hazard cannot be drawn")
    out, k = [], 0
    while len(out) < n and k < 20:
        for s, g in random_queries(terrain, 4 * n if hazard_pairs else 2 * n, seed + 101 * k, min_dist_m=d):
            if ok(s, g) and (not hazard_pairs or passes_hazard(s, g)) and len(out) < n:
                out.append((np.asarray(s, dtype=np.float64), np.asarray(g, dtype=np.float64)))
        k += 1
    if len(out) < n:
        raise TerrainError(f"could draw only {len(out)} of {n} valid start/goal pairs at least "
                           f"{d:.0f} m apart on {terrain.name!r}: the map has too little free, "
                           "connected space; use a larger map or a smaller min_pair_dist_m")
    return out


@dataclass
class Run:
    """One planner on one pair."""

    block: str
    scene: str
    pair: int
    planner: str
    ok: bool
    status: str
    message: str
    metrics: dict = field(default_factory=dict)


class _Collector:
    def __init__(self):
        self.runs: list[Run] = []
        self.paths: dict = {}       # (block, scene, planner, pair) -> scored Path (pairs 0, 1)
        self.obst: dict = {}        # (block, scene, planner) -> list of per-point obstacle distances
        self.steer: dict = {}       # (block, scene, planner) -> steering of pair 0

    def add(self, block, scene, pair, planner, ok, status, message, metrics=None, path=None, steer=None):
        self.runs.append(Run(block, scene, pair, planner, ok, status, message, metrics or {}))
        if path is not None:
            if pair < 2:
                self.paths[(block, scene, planner, pair)] = path
            d = np.asarray(path.obstacle_dist_m, dtype=np.float64)
            self.obst.setdefault((block, scene, planner), []).append(d[np.isfinite(d) & (d < 1e5)])
            if pair == 0 and steer is not None:
                self.steer[(block, scene, planner)] = steer


def make_planner(name: str, terrain, cfg: "ExperimentConfig"):
    """Any planner of the experiments by name, as a :class:`~adp_ti.planning.PlannerProtocol`:
    a registered baseline (:data:`adp_ti.baselines.BASELINES`, with the run's sampling
    budgets and seed) or an ADP variant (:func:`adp_planner`, prepared)."""
    if name in BASELINES:
        return make_baseline(name, terrain, seed=cfg.seed, fmt_samples=cfg.fmt_samples,
                             rrt_iterations=cfg.rrt_iterations, time_limit_s=cfg.sampling_time_limit_s)
    return adp_planner(terrain, name, cfg.adp_time_limit_s).prepare()


def _run(col, blocks, scene, k, label, planner, s, g, ev):
    """One query of any planner through the planner protocol, scored by ``ev`` and
    recorded in ``blocks[0]`` (its path kept for the figures) and as the same run in the
    other ``blocks``.  The time is the planner's own when it reports one (a baseline's
    ``time_s`` leaves out its map's graph, built once per map), else the wall clock of
    ``plan``; the steering is the path's (ADP) or implied by the polyline."""
    t0 = time.perf_counter()
    r = planner.plan(s, g)
    wall = time.perf_counter() - t0
    if not r.ok:
        col.add(blocks[0], scene, k, label, False, str(r.status), r.message)
    else:
        m, path = score_path(ev, r.path, getattr(r, "time_s", wall))
        steer = getattr(r.path, "steer_rad", None)
        if steer is None:
            from .model.metrics import implied_steer

            steer = implied_steer(path.poses, ev.vehicle.wheelbase_m)
        col.add(blocks[0], scene, k, label, True, str(r.status), "", m, path, np.asarray(steer))
    first = col.runs[-1]
    col.runs += [replace(first, block=block) for block in blocks[1:]]


def _table_rows(col, block, scene, planners, columns):
    """Rows of a table over the pairs every listed planner solved."""
    runs = [r for r in col.runs if r.block == block and r.scene == scene]
    pairs = sorted({r.pair for r in runs})
    solved = {p: {r.pair for r in runs if r.planner == p and r.ok} for p in planners}
    common = set(pairs)
    for p in planners:
        common &= solved[p]
    rows = []
    for p in planners:
        sel = [r for r in runs if r.planner == p and r.ok and r.pair in common]
        row = {"planner": p, "solved": len(solved[p]), "pairs": len(pairs), "common": len(common)}
        for key, _, _ in columns:
            row[key] = summarise([r.metrics.get(key, math.nan) for r in sel])
        rows.append(row)
    return rows


#: Seconds between two progress lines of a run whose output is not a terminal.
PROGRESS_EVERY_S = 5.0
#: The 95 % CI half-width is shown from this many values on (at n = 2 the t quantile
#: makes it ~9 std: "399.6 ± 545.3 (CI ± 4899.0)" said nothing).
CI_MIN_N = 5


def _fmt_cell(s: dict, fmt: str) -> str:
    if s["n"] == 0:
        return "–"
    if s["n"] == 1:
        return fmt.format(s["mean"])
    txt = f"{fmt.format(s['mean'])} ± {fmt.format(s['std'])}"
    if np.isfinite(s["ci95"]) and s["n"] >= CI_MIN_N:
        txt += f" (CI ± {fmt.format(s['ci95'])})"
    return txt


#: A markdown table shows at most this many metric columns; wider ones are split.
TABLE_COLUMNS = 8


def write_table(rows, columns, stem: FsPath, title: str) -> list[FsPath]:
    """``stem``.md and ``stem``.csv of the rows (the markdown in tables of at most
    :data:`TABLE_COLUMNS` metrics, so that each stays readable)."""
    md = [f"### {title}", ""]
    for c0 in range(0, len(columns), TABLE_COLUMNS):
        part = columns[c0:c0 + TABLE_COLUMNS]
        md += ["| planner | solved | " + " | ".join(lab for _, lab, _ in part) + " |",
               "|---|---|" + "---|" * len(part)]
        for r in rows:
            cells = []
            for key, _, fmt in part:
                s = r[key]
                cell = _fmt_cell(s, fmt)
                if 0 < s["n"] < r["common"]:
                    cell += f" [n={s['n']}]"
                cells.append(cell)
            md.append(f"| {r['planner']} | {r['solved']}/{r['pairs']} | " + " | ".join(cells) + " |")
        md.append("")
    common = rows[0]["common"] if rows else 0
    md += [f"Mean ± std (95 % CI half-width, from {CI_MIN_N} values on) over the {common} pairs every planner in the "
           "table solved; [n=k]: only k of them have a finite value (a straight final segment "
           "has an infinite turning radius; a path that never enters a hazard's general "
           "radius has no hazard distance).", ""]
    stem.parent.mkdir(parents=True, exist_ok=True)
    md_path, csv_path = stem.with_suffix(".md"), stem.with_suffix(".csv")
    md_path.write_text("\n".join(md))
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["planner", "solved", "pairs", "common"] +
                   [f"{key}_{stat}" for key, _, _ in columns for stat in ("mean", "std", "ci95", "n")])
        for r in rows:
            w.writerow([r["planner"], r["solved"], r["pairs"], r["common"]] +
                       [r[key][stat] for key, _, _ in columns for stat in ("mean", "std", "ci95", "n")])
    return [md_path, csv_path]


def _write_runs(col, path: FsPath):
    keys = sorted({k for r in col.runs for k in r.metrics})
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["block", "scene", "pair", "planner", "ok", "status", "message"] + keys)
        for r in col.runs:
            w.writerow([r.block, r.scene, r.pair, r.planner, int(r.ok), r.status, r.message] +
                       [r.metrics.get(k, "") for k in keys])


def default_real_terrain() -> str | None:
    """Path of the real LiDAR tile shipped with the package, ``adp_ti/data/autzen_trim.las``
    (PDAL's Autzen test tile, BSD licence: ``adp_ti/data/LICENSE-autzen.txt``; 110,000 points
    in international feet, ingested in metres), or None when the installation lacks it."""
    from importlib import resources

    p = resources.files("adp_ti").joinpath("data", SAMPLE_TILE)
    return str(p) if p.is_file() else None


def _resolve_real_terrain(cfg: "ExperimentConfig", echo) -> str | None:
    """The real terrain of a run, saying in one line why the real-terrain block is skipped."""
    real = cfg.real_terrain
    if real == DEFAULT_REAL:
        if cfg.scene_size != "paper":
            echo(f"real-terrain block skipped: scene_size={cfg.scene_size!r} runs only the small "
                 "scenes (give real_terrain=default_real_terrain() to add the shipped Autzen tile)")
            return None
        real = default_real_terrain()
        if real is None:
            echo(f"real-terrain block skipped: {SAMPLE_TILE} is missing from this installation "
                 "of adp_ti (reinstall it, or give a point cloud / DEM as the real terrain)")
        return real
    if not real:
        echo("real-terrain block skipped: none asked for (real_terrain=None, or --no-real)")
    return real or None


def run_experiments(out, config: ExperimentConfig | None = None, progress: bool = True,
                    echo=print) -> dict:
    """Run every block of the experiments, write tables and figures into ``out`` and return
    {"files": [...], "tables": {...}, "config": {...}}."""
    from tqdm import tqdm

    from .evaluation.taichi_evaluator import Evaluator
    from .scenes import paper_scene, small_scene

    cfg = config or ExperimentConfig()
    out = FsPath(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    make = paper_scene if cfg.scene_size == "paper" else small_scene
    scenes = [("low", make("low")), ("high", make("high"))]
    cfg = replace(cfg, real_terrain=_resolve_real_terrain(cfg, echo))
    if cfg.real_terrain:
        from .io import load_terrain_any

        scenes.append(("real", load_terrain_any(cfg.real_terrain, resolution_m=cfg.real_resolution_m)))
    pairs = {}
    for name, t in scenes:
        n = cfg.runs if name != "real" else (cfg.real_runs or cfg.runs)
        pairs[name] = make_pairs(t, n, cfg.seed, cfg.min_pair_dist_m)
    mode_pairs = make_pairs(scenes[1][1], cfg.runs, cfg.seed, cfg.min_pair_dist_m, hazard_pairs=True) \
        if cfg.modes else []
    compared = comparison()  # the registered baselines now, then ADP
    # every run, in order: (blocks, scene, label, planner name, pairs); ADP's comparison
    # runs are the ablation tables' full-model row too
    jobs = []
    for name, _ in scenes:
        ablate = cfg.ablations and name != "real"
        for p in compared:
            blocks = ("comparison", "ablation") if ablate and p == ABLATIONS[0] else ("comparison",)
            jobs.append((blocks, name, p, p, pairs[name]))
        if ablate:
            jobs += [(("ablation",), name, p, p, pairs[name]) for p in ABLATIONS[1:]]
    if cfg.modes:
        jobs += [(("modes",), "high", mode, f"mode:{mode}", mode_pairs) for mode in MODES]
    n_tasks = sum(len(job[4]) for job in jobs)
    col = _Collector()
    # disable=None: no bar where stderr is not a terminal (a log gets no \r updates)
    bar = tqdm(total=n_tasks, desc="experiments", disable=None if progress else True, unit="plan")
    files: list[FsPath] = []
    terrains = dict(scenes)
    evaluators = {}
    # off a terminal (a log) a line every PROGRESS_EVERY_S instead of the bar
    lines = progress and not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
    t_last, done = time.perf_counter(), 0
    try:
        for blocks, name, label, planner_name, job_pairs in jobs:
            if name not in evaluators:  # one scoring evaluator per scene, for every planner
                evaluators[name] = Evaluator(terrains[name])
            bar.set_postfix_str(f"mode {label}" if blocks == ("modes",) else f"{name}: {label}")
            planner = make_planner(planner_name, terrains[name], cfg)
            for k, (s, g) in enumerate(job_pairs):
                _run(col, blocks, name, k, label, planner, s, g, evaluators[name])
                bar.update()
                done += 1
                if lines and time.perf_counter() - t_last >= PROGRESS_EVERY_S:
                    t_last = time.perf_counter()
                    echo(f"experiments: {done} of {n_tasks} plans ({name}: {label}), "
                         f"{t_last - t_start:.0f} s")
            del planner
    finally:
        bar.close()
    if progress:
        echo(f"experiments: all {n_tasks} plans done; writing the tables and figures")

    tables = {}
    titles = {"low": "Table 2 analogue: low-density paper scene",
              "high": "Table 3 analogue: high-density paper scene",
              "real": f"Real terrain: {terrains['real'].name}" if "real" in terrains else ""}
    stems = {"low": "table2_low_density", "high": "table3_high_density", "real": "table_real_terrain"}
    for name, _ in scenes:
        rows = tables[stems[name]] = _table_rows(col, "comparison", name, compared, COLUMNS)
        files += write_table(rows, COLUMNS, out / stems[name], titles[name])
    if cfg.ablations:
        for name in ("low", "high"):
            rows = tables[f"table_ablation_{name}"] = _table_rows(col, "ablation", name, ABLATIONS, COLUMNS)
            files += write_table(rows, COLUMNS, out / f"table_ablation_{name}",
                                 f"Ablations of the vehicle model: {name}-density scene "
                                 "(planned with the reduced model, scored with the full one)")
    if cfg.modes:
        rows = tables["table_modes"] = _table_rows(col, "modes", "high", MODES, MODE_COLUMNS)
        files += write_table(rows, MODE_COLUMNS, out / "table_modes",
                             "Task modes on the high-density scene (pairs passing a hazard)")
    _write_runs(col, out / "runs.csv")
    files.append(out / "runs.csv")

    from .plotting import experiments as figs

    files += figs.all_figures(out, col, terrains, evaluators, cfg, comparison())
    report = ["# adp-ti experiments", "",
              f"Settings: {json.dumps(_cfg_dict(cfg))}", ""]
    for f in files:
        if f.suffix == ".md":
            report.append(f.read_text())
    report.append("## Figures\n")
    report += [f"![{f.stem}]({f.name})" for f in files if f.suffix == ".png"]
    (out / "report.md").write_text("\n".join(report) + "\n")
    files.append(out / "report.md")
    summary = {"config": _cfg_dict(cfg), "elapsed_s": time.perf_counter() - t_start,
               "pairs": {k: [[s.tolist(), g.tolist()] for s, g in v] for k, v in pairs.items()},
               "mode_pairs": [[s.tolist(), g.tolist()] for s, g in mode_pairs],
               "files": [f.name for f in files]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    files.append(out / "summary.json")
    echo(f"experiments: {len(col.runs)} runs in {summary['elapsed_s']:.0f} s; "
         f"{len(files)} files in {out}")
    return {"files": files, "tables": tables, "config": _cfg_dict(cfg), "runs": col.runs}


def _cfg_dict(cfg: ExperimentConfig) -> dict:
    d = asdict(cfg)
    if d.get("real_terrain"):
        d["real_terrain"] = FsPath(d["real_terrain"]).name
    return d
