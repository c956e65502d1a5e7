"""Embedded scenes: the paper's experiment map, generated (no download).

``paper_scene(density, seed)`` is a 100 m x 150 m map at 0.5 m (200 x 300 cells,
paper section 4) with:

* undulating ground: a sum of smooth hills (2-5 m over tens of metres);
* features for the vehicle model: **rocks** (0.35-0.7 m bumps, ~0.5 m wide) that scrape
  the chassis when straddled and tilt it under a wheel; **ridges** (0.4-0.6 m high,
  ~1 m wide, 6-14 m long) that scrape when crossed square-on; **ditches** (0.6-1 m
  deep, ~2 m wide) that exceed the pitch limit; two **steep mounds** whose flanks
  exceed the pitch/roll limits;
* rectangular obstacles: few and large (``low``: 8 blocks of 6-16 m) or many and
  small (``high``: 45 blocks of 1.5-5 m);
* hazard points with lethal and general radii;
* an uncertainty raster made of soft patches (0-1).

Deterministic for a seed.  ``small_scene`` is a 30 m x 30 m variant for tests.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ConfigError
from .model.terrain import Hazard, Terrain


def _grid(width_m, height_m, res):
    W, H = int(round(width_m / res)), int(round(height_m / res))
    xs = (np.arange(W) + 0.5) * res
    ys = (np.arange(H) + 0.5) * res
    X, Y = np.meshgrid(xs, ys)
    return X, Y


def _gauss(X, Y, x0, y0, sx, sy, theta=0.0):
    c, s = math.cos(theta), math.sin(theta)
    u = c * (X - x0) + s * (Y - y0)
    v = -s * (X - x0) + c * (Y - y0)
    return np.exp(-0.5 * ((u / sx) ** 2 + (v / sy) ** 2))


def _free_of(keepout, x, y, r):
    return all(math.hypot(x - kx, y - ky) > r + kr for kx, ky, kr in keepout)


def generate_scene(width_m=100.0, height_m=150.0, res=0.5, density="low", seed=0,
                   n_rocks=60, n_ridges=10, n_ditches=5, n_mounds=2, n_hazards=4,
                   name=None) -> Terrain:
    if density not in ("low", "high"):
        raise ConfigError(f"density must be 'low' or 'high', got {density!r}")
    rng = np.random.default_rng(seed)
    X, Y = _grid(width_m, height_m, res)
    z = np.zeros_like(X)
    # undulating ground
    for _ in range(14):
        x0, y0 = rng.uniform(0, width_m), rng.uniform(0, height_m)
        s = rng.uniform(10, 30)
        z += rng.uniform(-2.5, 3.5) * _gauss(X, Y, x0, y0, s, s * rng.uniform(0.6, 1.6),
                                             rng.uniform(0, math.pi))
    z += 0.3 * np.sin(X / 7.0 + rng.uniform(0, 6)) * np.cos(Y / 9.0 + rng.uniform(0, 6))
    # keep the corners (typical start/goal areas) gentle
    keepout = [(5, 5, 6), (width_m - 5, height_m - 5, 6), (5, height_m - 5, 6),
               (width_m - 5, 5, 6)]

    def place(r):
        for _ in range(100):
            x, y = rng.uniform(r, width_m - r), rng.uniform(r, height_m - r)
            if _free_of(keepout, x, y, r):
                return x, y
        return rng.uniform(r, width_m - r), rng.uniform(r, height_m - r)

    for _ in range(n_mounds):  # steep mounds: flanks beyond the pitch limit
        x, y = place(10)
        h, s = rng.uniform(5, 7), rng.uniform(3.5, 4.5)
        z += h * _gauss(X, Y, x, y, s, s)
    for _ in range(n_ditches):  # ditches: sharp dips the vehicle cannot pitch through
        x, y = place(8)
        z -= rng.uniform(0.6, 1.0) * _gauss(X, Y, x, y, rng.uniform(4, 8), 0.7,
                                            rng.uniform(0, math.pi))
    for _ in range(n_ridges):  # ridges: scrape the underbody when crossed
        x, y = place(7)
        z += rng.uniform(0.4, 0.6) * _gauss(X, Y, x, y, rng.uniform(3, 7), 0.35,
                                            rng.uniform(0, math.pi))
    for _ in range(n_rocks):  # rocks
        x, y = place(1)
        s = rng.uniform(0.2, 0.3)
        z += rng.uniform(0.35, 0.7) * _gauss(X, Y, x, y, s, s)

    obst = np.zeros(X.shape, dtype=bool)
    if density == "low":
        n_blocks, lo, hi = 8, 6.0, 16.0
    else:
        n_blocks, lo, hi = 45, 1.5, 5.0
    n_blocks = max(1, int(round(n_blocks * width_m * height_m / 15000.0)))
    for _ in range(n_blocks):
        w, h = rng.uniform(lo, hi), rng.uniform(lo, hi)
        x, y = place(max(w, h) / 2 + 2)
        obst |= (np.abs(X - x) < w / 2) & (np.abs(Y - y) < h / 2)

    hazards = []
    for _ in range(n_hazards):
        lethal = rng.uniform(3.0, 6.0)
        general = lethal + rng.uniform(8.0, 14.0)
        x, y = place(lethal + 3)
        hazards.append(Hazard(float(x), float(y), float(lethal), float(general)))
        keepout.append((x, y, lethal))

    unc = np.zeros_like(X)
    for _ in range(6):
        x0, y0 = rng.uniform(0, width_m), rng.uniform(0, height_m)
        s = rng.uniform(4, 10)
        unc += rng.uniform(0.4, 1.0) * _gauss(X, Y, x0, y0, s, s)
    unc = np.clip(unc, 0.0, 1.0)
    z -= z.min()
    return Terrain(
        elevation=z.astype(np.float32),
        resolution_m=res,
        origin_m=(0.0, 0.0),
        obstacles=obst,
        uncertainty=unc.astype(np.float32),
        hazards=tuple(hazards),
        name=name or f"paper-{density}-seed{seed}",
        metadata={"generator": "adp_ti.scenes.generate_scene", "density": density, "seed": seed},
    )


def paper_scene(density: str = "low", seed: int = 0) -> Terrain:
    """The paper's 100 m x 150 m experiment map at 0.5 m (see the module docstring)."""
    return generate_scene(100.0, 150.0, 0.5, density=density, seed=seed,
                          name=f"paper-{density}" + (f"-seed{seed}" if seed else ""))


def small_scene(density: str = "low", seed: int = 0) -> Terrain:
    """A 30 m x 30 m scene with the same kinds of features, for fast tests."""
    return generate_scene(30.0, 30.0, 0.5, density=density, seed=seed, n_rocks=8, n_ridges=2,
                          n_ditches=1, n_mounds=0, n_hazards=1,
                          name=f"small-{density}-seed{seed}")


def relief_scene(size_m: float = 2000.0, res: float = 0.5, seed: int = 0,
                 obstacle_share: float = 0.01) -> Terrain:
    """A square ``size_m`` map of rolling relief for scale benchmarks, generated in
    O(cells) work and float32 memory: three octaves of smooth waves (about 6 m of relief
    over hundreds of metres, slopes mostly under 8 degrees, ripples of 0.2 m), a ridge
    line with passes, and rectangular obstacles covering about ``obstacle_share`` of the
    map.  Deterministic for a seed."""
    if not (size_m > 0 and res > 0):
        raise ConfigError(f"size_m and res must be > 0, got {size_m!r}, {res!r}")
    n = int(round(size_m / res))
    rng = np.random.default_rng(seed)
    c = ((np.arange(n, dtype=np.float32) + 0.5) * res)
    z = np.zeros((n, n), dtype=np.float32)
    for amp, wl in ((3.0, 420.0), (1.2, 150.0), (0.1, 9.0)):
        kx, ky, px, py = (rng.uniform(0.7, 1.3) * 2 * math.pi / wl, rng.uniform(0.7, 1.3) * 2 * math.pi / wl,
                          rng.uniform(0, 6.3), rng.uniform(0, 6.3))
        z += amp * np.sin(kx * c + px)[None, :] * np.cos(ky * c + py)[:, None]
    # a ridge across the map (too steep to cross) with a pass every ~300 m
    y_r = 0.45 * size_m + 0.1 * size_m * np.sin(c * (2 * math.pi / size_m))
    dist = np.abs(c[:, None] - y_r[None, :]).astype(np.float32)
    ridge = np.float32(2.5) * np.exp(-(dist / np.float32(2.0)) ** 2)
    passes = (np.sin(c * (2 * math.pi / 300.0)) > 0.8)[None, :]
    z += np.where(passes, np.float32(0.0), ridge)
    del dist, ridge
    obst = np.zeros((n, n), dtype=bool)
    n_blocks = int(obstacle_share * size_m * size_m / 36.0)
    for _ in range(n_blocks):
        i, j = rng.integers(0, n, 2)
        h, w = rng.integers(max(1, int(2 / res)), max(2, int(10 / res)), 2)
        obst[i:i + h, j:j + w] = True
    return Terrain(elevation=z, resolution_m=res, obstacles=obst, name=f"relief-{size_m:g}m-seed{seed}")


def pit_scene(gap: bool = False, size_m: float = 60.0, res: float = 0.5, radius_m: float = 8.0,
              rim_height_m: float = 1.5) -> Terrain:
    """A flat ``size_m`` square map with a ring berm of radius ``radius_m`` around its
    centre: a walled pit with **no obstacle cells**, whose rim (``rim_height_m`` high,
    ~2 m wide, flanks over 45 degrees) the vehicle model rejects at every heading (pitch,
    roll, clearance).  With ``gap`` the rim opens over a 60-degree sector facing east
    (+x), wide enough to drive through.  The guidance benchmarks' and tests' enclosure
    scene: a query into the closed pit is infeasible, into the open one it is not."""
    if not (size_m > 4 * radius_m > 0 and res > 0 and rim_height_m > 0):
        raise ConfigError(f"pit_scene needs size_m > 4 radius_m > 0, res > 0, rim_height_m > 0; got "
                          f"{size_m!r}, {radius_m!r}, {res!r}, {rim_height_m!r}")
    X, Y = _grid(size_m, size_m, res)
    c = 0.5 * size_m
    r = np.hypot(X - c, Y - c)
    rim = rim_height_m * np.exp(-((r - radius_m) / 1.0) ** 2)
    if gap:
        ang = np.abs(np.arctan2(Y - c, X - c))  # 0 = east
        opening = np.clip((ang - math.radians(30.0)) / math.radians(15.0), 0.0, 1.0)
        rim = rim * opening ** 2
    z = rim.astype(np.float32)
    name = f"pit-{'gap' if gap else 'closed'}-{size_m:g}m"
    return Terrain(elevation=z, resolution_m=res, name=name)


def hills_scene(size_m: float = 2000.0, res: float = 0.5, seed: int = 0, n_hills: int | None = None,
                flank_deg: float = 28.0) -> Terrain:
    """A square ``size_m`` map of rolling hills whose flanks the default vehicle can
    climb only at some headings, for the guidance benchmarks: ``n_hills`` (default one
    per hectare) elongated mounds 6-14 m high whose flanks rise at ``flank_deg`` (28: over
    the 25-degree pitch limit straight up, under the 20-degree roll limit across only
    when the heading is about 29-43 degrees off the fall line), gentle waves between
    them, a ridge across the map too steep to cross except at two passes, and fields of
    rocks (0.35-0.6 m) that scrape the chassis.  O(cells) work, float32; deterministic
    for a seed."""
    if not (size_m > 50 and res > 0 and 0 < flank_deg < 60):
        raise ConfigError(f"hills_scene needs size_m > 50, res > 0, 0 < flank_deg < 60; got "
                          f"{size_m!r}, {res!r}, {flank_deg!r}")
    n = int(round(size_m / res))
    rng = np.random.default_rng(seed)
    c = ((np.arange(n, dtype=np.float32) + 0.5) * res)
    z = np.zeros((n, n), dtype=np.float32)
    for amp, wl in ((2.0, 500.0), (0.8, 170.0)):
        kx, ky, px, py = (rng.uniform(0.7, 1.3) * 2 * math.pi / wl, rng.uniform(0.7, 1.3) * 2 * math.pi / wl,
                          rng.uniform(0, 6.3), rng.uniform(0, 6.3))
        z += np.float32(amp) * np.sin(kx * c + px)[None, :] * np.cos(ky * c + py)[:, None]
    slope = math.tan(math.radians(flank_deg))
    n_hills = int(size_m * size_m / 10_000.0) if n_hills is None else int(n_hills)
    for _ in range(n_hills):
        H = rng.uniform(6.0, 14.0)
        w = H / slope  # flank width
        half, rad = rng.uniform(0.0, 30.0), rng.uniform(3.0, 12.0)  # plateau: a capsule
        th = rng.uniform(0, math.pi)
        x0, y0 = rng.uniform(0, size_m), rng.uniform(0, size_m)
        R = half + rad + w + 2.0
        j0, j1 = max(int((x0 - R) / res), 0), min(int((x0 + R) / res) + 1, n)
        i0, i1 = max(int((y0 - R) / res), 0), min(int((y0 + R) / res) + 1, n)
        if j0 >= j1 or i0 >= i1:
            continue
        X, Y = np.meshgrid(c[j0:j1] - x0, c[i0:i1] - y0)
        u = math.cos(th) * X + math.sin(th) * Y
        v = -math.sin(th) * X + math.cos(th) * Y
        # distance outside the plateau (a capsule: a segment of half-length ``half``
        # thickened by ``rad``), so that the flank's slope is the same all round
        r = np.hypot(np.maximum(np.abs(u) - half, 0.0), v) - rad
        t = np.clip(1.0 - r / w, 0.0, 1.0)
        prof = np.where(t < 0.1, 5.0 * t * t, np.where(t > 0.9, 1.0 - 5.0 * (1.0 - t) ** 2, t - 0.05)) / 0.9
        np.maximum(z[i0:i1, j0:j1], z[i0:i1, j0:j1] * 0 + (H * prof).astype(np.float32)
                   + np.minimum(z[i0:i1, j0:j1], 0), out=z[i0:i1, j0:j1])
    # the ridge (too steep for any heading) with two passes
    y_r = 0.5 * size_m + 0.08 * size_m * np.sin(c * (2 * math.pi / size_m))
    dist = np.abs(c[:, None] - y_r[None, :]).astype(np.float32)
    ridge = np.float32(3.0) * np.exp(-(dist / np.float32(2.0)) ** 2)
    passes = ((np.abs(c - 0.3 * size_m) < 6.0) | (np.abs(c - 0.72 * size_m) < 6.0))[None, :]
    z += np.where(passes, np.float32(0.0), ridge)
    del dist, ridge
    # rock fields
    for _ in range(int(size_m * size_m / 200_000.0)):
        fx, fy, fr = rng.uniform(0, size_m), rng.uniform(0, size_m), rng.uniform(15.0, 40.0)
        for _ in range(int(fr * fr * 0.06)):
            rr, ang = fr * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            x, y = fx + rr * math.cos(ang), fy + rr * math.sin(ang)
            h, s = rng.uniform(0.35, 0.6), rng.uniform(0.3, 0.5)
            j0, j1 = max(int((x - 3 * s) / res), 0), min(int((x + 3 * s) / res) + 1, n)
            i0, i1 = max(int((y - 3 * s) / res), 0), min(int((y + 3 * s) / res) + 1, n)
            if j0 >= j1 or i0 >= i1:
                continue
            X, Y = np.meshgrid(c[j0:j1] - x, c[i0:i1] - y)
            z[i0:i1, j0:j1] += (h * np.exp(-0.5 * (X * X + Y * Y) / (s * s))).astype(np.float32)
    return Terrain(elevation=z, resolution_m=res, name=f"hills-{size_m:g}m-seed{seed}")
