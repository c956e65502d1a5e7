"""``adp-ti doctor``: the Taichi arch, threads and kernel cache, the fast launch, the
GPU backends (probed in child processes) and the optional packages, each with its fix."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

from .._version import __version__
from .common import app


@app.command()
def doctor(
    gpu: bool = typer.Option(True, "--gpu/--no-gpu", help="Probe the GPU backends (a few "
                             "seconds, in child processes)."),
):
    """Report the Taichi arch, CPU threads, the kernel cache and its state, the fast
    launch, which GPU backends are usable (probed safely in child processes, whatever
    --arch is), and whether torch, open3d and ray import (with the fix when not)."""
    from ..evaluation import runtime
    from ..errors import GpuUnavailable

    lines = [f"adp-ti {__version__}", f"python {sys.version.split()[0]}"]
    code = 0
    try:
        ti = runtime.ensure_initialised()
        info = runtime.info()
        lines.append(f"taichi {'.'.join(map(str, ti.__version__))}: arch={info['arch']}, "
                     f"cpu threads={info['cpu_threads']} (set with --threads or ADP_TI_THREADS)")
        lines.append(f"kernel cache      {info['cache_dir']} (set with ADP_TI_CACHE_DIR): "
                     f"{_cache_state(info['cache_dir'])}")
        if info.get("cache_note"):
            lines.append(f"cache environment {info['cache_note']}")
        lines.append(f"fast launch       {_fast_launch_status()}")
    except GpuUnavailable as exc:
        code = 2
        lines.append(f"taichi: {exc}")
    except Exception as exc:  # pragma: no cover - depends on the machine
        code = 1
        lines.append(f"taichi: FAILED ({exc})")
    if gpu:
        lines.append(f"gpu               {_gpu_status()}")
    try:
        import torch

        lines.append(f"torch {torch.__version__}: ok (fuzzy cost weights)")
    except Exception as exc:
        lines.append(f"torch: not available ({exc}); install with `pip install torch==2.13.0` "
                     "(needed only for task-mode weights)")
    lines.append(_open3d_status())
    lines.append(_ray_status())
    lines.append(_tile_cache_status())
    typer.echo("\n".join(lines))
    if code:
        raise typer.Exit(code)


def gpu_archs() -> tuple:
    """The GPU backends ``doctor`` probes on this platform."""
    return ("cuda", "vulkan", "metal") if sys.platform == "darwin" else ("cuda", "vulkan")


def _gpu_status() -> str:
    """Which GPU backends run a test kernel, probed in parallel child processes
    (:func:`adp_ti.evaluation.runtime.probe_gpu`), with the option that uses one."""
    from concurrent.futures import ThreadPoolExecutor

    from ..evaluation import runtime

    archs = gpu_archs()
    with ThreadPoolExecutor(len(archs)) as pool:
        verdicts = dict(zip(archs, pool.map(runtime.probe_gpu, archs)))
    usable = [a for a, (ok, _) in verdicts.items() if ok]
    if usable:
        return (", ".join(f"{a} usable ({verdicts[a][1]})" for a in usable)
                + f"; run the kernels on it with --arch {usable[0]} (or ADP_TI_ARCH={usable[0]})")
    why = "; ".join(f"{a}: {what}" for a, (_, what) in verdicts.items())
    return f"none usable ({why}); the kernels run on the CPU (nothing to fix for that)"


def _cache_state(path) -> str:
    """How many compiled kernels the offline cache holds, and their size."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        return ("NOT a directory: kernels are compiled in every process (set ADP_TI_CACHE_DIR "
                "to a writable folder)")
    if not p.is_dir():
        return "empty (the first command compiles the kernels, then they are reused)"
    files = [f for f in p.rglob("*") if f.is_file()]
    n = sum(f.suffix == ".tic" for f in files)
    size = sum(f.stat().st_size for f in files)
    writable = os.access(p, os.W_OK)
    if not n:
        state = "empty (the first command compiles the kernels, then they are reused)"
    else:
        state = f"{n} compiled kernel file(s), {size / 1024**2:.1f} MiB"
    return state + ("" if writable else "; NOT writable: kernels are compiled in every "
                    "process (set ADP_TI_CACHE_DIR to a writable folder)")


def _ray_status() -> str:
    import importlib.metadata
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        return ('ray: not installed (needed only for --engine ray); install with '
                '`pip install "adp-ti[ray]"`, or use --engine processes')
    try:
        version = importlib.metadata.version("ray")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover
        version = "?"
    return f"ray {version}: installed (the ray batch engine)"


def _fast_launch_status() -> str:
    """Build an evaluator on a small flat map and say which kernels the fast launch
    serves (it skips Taichi's per-call Python argument handling on the CPU)."""
    import numpy as np

    from ..evaluation.taichi_evaluator import Evaluator
    from ..model.terrain import Terrain

    ev = Evaluator(Terrain(elevation=np.zeros((40, 40)), resolution_m=0.5))
    ev.warm_up()
    st = ev.fast_launch_stats()
    if not st["eligible"]:
        return "off (only on the CPU backend)"
    if st["failed"]:
        return (f"PARTLY OFF: {st['active']} of {st['active'] + st['failed']} kernels passed "
                "the self-check (the others use Taichi's normal call: slower, same answers)")
    return f"active ({st['active']} kernels passed the self-check)"


def _open3d_status() -> str:
    try:
        import open3d  # noqa: F401

        return f"open3d {open3d.__version__}: ok (point-cloud ingestion)"
    except ImportError as exc:
        msg = str(exc)
        if "libusb" in msg:
            return ("open3d: FAILS to import: the system library libusb-1.0 is missing; fix: "
                    "`apt-get install -y libusb-1.0-0` (Debian/Ubuntu)")
        return f"open3d: not available ({msg}); install with `pip install open3d`"
    except Exception as exc:  # pragma: no cover
        return f"open3d: FAILS to import ({exc})"


def _tile_cache_status() -> str:
    """The memory budget of a terrain read by tiles (docs/design.md, terrain at scale)."""
    from ..errors import ConfigError
    from ..model.tiled import tile_cache_bytes

    try:
        b = tile_cache_bytes()
    except ConfigError as exc:
        return f"tile cache        {exc}"
    return (f"tile cache        {b / 1024**2:,.0f} MiB for the tiles of a terrain read by window, a "
            f"quarter of it for the kernels' atlas (set with ADP_TI_TILE_CACHE_MB)")
