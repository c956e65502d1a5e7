"""The ``adp-ti`` command line.

Every command turns an :class:`adp_ti.errors.AdpError` into one clear line on stderr
and a non-zero exit code (2 for bad input, 1 for a planning failure); tracebacks are
shown only with ``ADP_TI_DEBUG=1``.
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path
from typing import Optional

import typer

from ._version import __version__
from .errors import AdpError, PlannerError

# Click's plain help: typer's rich panels show ``<bool>`` on plain flags (with Click >= 8.2)
# and keep the docstrings' line breaks in the command list.
app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
    help="adp_ti: terrain-aware hybrid A* path planning for UGVs (ADP, Zhang et al. 2025). "
         "--arch and --threads are global options: write them before or after the command.",
)
bench_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None,
                        help="Benchmarks that print figures.")
app.add_typer(bench_app, name="bench")


def fail(message: str, code: int = 2):
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


LIST_HELP = " Repeat the option or give a comma list."


def list_option(default: list, *names: str, help: str):
    """A list option that takes ``-t 1 -t 2`` or ``-t 1,2`` (parse it with
    :func:`number_list`); its default shows as the comma list it accepts."""
    shown = ",".join(map(str, default))
    return typer.Option(default, *names, help=f"{help}{LIST_HELP}  [default: {shown}]",
                        metavar="V[,V...]", show_default=False)


def number_list(values, option: str, kind=int) -> list:
    """The values of a list option written repeated (``-t 1 -t 2``) or as a comma list
    (``-t 1,2``, as the help shows defaults), converted by ``kind`` (int, float or
    str); one line naming the option otherwise."""
    from .errors import ConfigError

    out = []
    for v in values:
        for part in str(v).split(","):
            part = part.strip()
            if not part:
                continue
            try:
                out.append(kind(part))
            except ValueError:
                what = {int: "whole numbers", float: "numbers"}.get(kind, "values")
                raise ConfigError(f"{option} takes {what}, repeated or comma-separated (e.g. "
                                  f"{option} 1,2), got {str(v)[:40]!r}") from None
    if not out:
        raise ConfigError(f"{option} needs at least one value")
    return out


def friendly(fn):
    """Decorator: AdpError -> one line and exit code; KeyboardInterrupt -> exit 130."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except AdpError as exc:
            if os.environ.get("ADP_TI_DEBUG"):
                raise
            fail(f"[{exc.code}] {exc}", 1 if isinstance(exc, PlannerError) else 2)
        except KeyboardInterrupt:
            fail("interrupted", 130)

    return wrapper


def _version(value: bool):
    if value:
        typer.echo(f"adp-ti {__version__}")
        raise typer.Exit()


@app.callback()
def main_callback(
    version: Optional[bool] = typer.Option(
        None, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    arch: Optional[str] = typer.Option(
        None, "--arch", help="Taichi arch: cpu (default), gpu (any), cuda, vulkan or metal; a "
        "GPU arch is first tried in a child process and refused in one line where none is "
        "usable. A global option: before or after the subcommand.", envvar="ADP_TI_ARCH"
    ),
    threads: Optional[int] = typer.Option(
        None, "--threads", help="CPU threads for Taichi (default: all cores). A global "
        "option: before or after the subcommand (bench commands use their own --threads).",
        envvar="ADP_TI_THREADS",
    ),
):
    from . import runtime

    try:
        runtime.configure(arch=arch, threads=threads)
    except AdpError as exc:
        fail(str(exc))


@app.command()
def doctor(
    gpu: bool = typer.Option(True, "--gpu/--no-gpu", help="Probe the GPU backends (a few "
                             "seconds, in child processes)."),
):
    """Report the Taichi arch, CPU threads, the kernel cache and its state, the fast
    launch, which GPU backends are usable (probed safely in child processes, whatever
    --arch is), and whether torch, open3d and ray import (with the fix when not)."""
    from . import runtime
    from .errors import GpuUnavailable

    lines = [f"adp-ti {__version__}", f"python {sys.version.split()[0]}"]
    code = 0
    try:
        ti = runtime.ensure_initialised()
        info = runtime.info()
        lines.append(f"taichi {'.'.join(map(str, ti.__version__))}: arch={info['arch']}, "
                     f"cpu threads={info['cpu_threads']} (set with --threads or ADP_TI_THREADS)")
        lines.append(f"kernel cache      {info['cache_dir']} (set with ADP_TI_CACHE_DIR): "
                     f"{_cache_state(info['cache_dir'])}")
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
    typer.echo("\n".join(lines))
    if code:
        raise typer.Exit(code)


def gpu_archs() -> tuple:
    """The GPU backends ``doctor`` probes on this platform."""
    return ("cuda", "vulkan", "metal") if sys.platform == "darwin" else ("cuda", "vulkan")


def _gpu_status() -> str:
    """Which GPU backends run a test kernel, probed in parallel child processes
    (:func:`adp_ti.runtime.probe_gpu`), with the option that uses one."""
    from concurrent.futures import ThreadPoolExecutor

    from . import runtime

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

    from .evaluator import Evaluator
    from .terrain import Terrain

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


# --- command modules: each defines its commands on `app` / `bench_app` when imported ---
from . import cli_plan  # noqa: E402,F401  (demo, plan, bench kernels, bench plan)
from . import cli_weights  # noqa: E402,F401  (train-weights, weights)
from . import cli_ingest  # noqa: E402,F401  (ingest, bench ingest)
from . import cli_batch  # noqa: E402,F401  (batch, batch make-queries, bench batch)
from . import cli_experiments  # noqa: E402,F401  (experiments)


@bench_app.command("softwalls")
@friendly
def bench_softwalls(
    threads: list[str] = list_option([1, 2], "--threads", "-t",
                                      help="Thread counts to compare."),
    maps: list[str] = list_option(["paper", "640k"], "--map", "-m",
                                   help="paper (200 x 300 cells) and/or 640k (800 x 800 cells)."),
    headings: int = typer.Option(24, help="Headings sampled per cell."),
    tile: int = typer.Option(64, help="Tile side (cells) of the lazy per-tile figure."),
    old_cells: int = typer.Option(60_000, help="Cells the old evaluate_path loop is timed on."),
):
    """Soft-wall cells per second: the kernel against the old evaluate_path loop."""
    from .bench.softwalls import run

    threads, maps = number_list(threads, "--threads"), number_list(maps, "--map", str)
    bad = [m for m in maps if m not in ("paper", "640k")]
    if bad:
        fail(f"--map must be 'paper' or '640k', got {bad[0]!r}")
    if tile < 1 or old_cells < 1:
        fail("--tile and --old-cells must be >= 1")
    run(threads=tuple(threads), maps=tuple(maps), n_headings=headings, tile=tile,
        old_cells=old_cells, echo=typer.echo)


@bench_app.command("scale")
@friendly
def bench_scale(
    sizes: list[str] = list_option([100, 250, 500, 1000, 2000], "--size",
                                    help="Map sides [m] (0.5 m cells)."),
    lengths: list[str] = list_option([50, 150, 500, 1500], "--length",
                                      help="Query lengths [m] on the largest map."),
    query: float = typer.Option(50.0, help="Query length [m] of the map-size sweep."),
    threads: int = typer.Option(2, "--threads", "-t", help="CPU threads of the workers."),
    plot: Optional[Path] = typer.Option(None, help="Write the log-log figure here (.png)."),
):
    """Set-up, first and warm plan time and peak memory against map size and path length."""
    from .bench.scale import run

    sizes, lengths = number_list(sizes, "--size", float), number_list(lengths, "--length", float)
    if any(s < 20 for s in sizes) or any(v <= 0 for v in lengths) or query <= 0:
        fail("--size must be >= 20 m and --length, --query > 0")
    if plot is not None and plot.suffix.lower() not in (".png", ".pdf", ".svg"):
        fail(f"--plot must end in .png, .pdf or .svg, got {plot.name!r}")
    run(sizes=tuple(sizes), lengths=tuple(lengths), query_m=query, threads=threads, echo=typer.echo,
        plot=str(plot) if plot else None)


#: Options of the main command that may also be written after the subcommand.
GLOBAL_OPTIONS = ("--arch", "--threads")


def hoist_global_options(argv: list[str]) -> list[str]:
    """Move ``--arch V`` / ``--threads N`` (or ``--opt=V``) written after the subcommand
    to before it, where Click parses them.  ``bench`` commands keep ``--threads`` (their
    own list of thread counts to compare)."""
    argv = list(argv)
    sub, i = None, 0
    while i < len(argv):  # the subcommand: the first word that is no option's value
        if argv[i] in GLOBAL_OPTIONS:
            i += 2
        elif argv[i].startswith("-"):
            i += 1
        else:
            sub = i
            break
    if sub is None:
        return argv
    names = ("--arch",) if argv[sub] == "bench" else GLOBAL_OPTIONS
    moved, rest, k = [], [], sub + 1
    while k < len(argv):
        a = argv[k]
        if a == "--":
            rest += argv[k:]
            break
        if a in names and k + 1 < len(argv):
            moved += argv[k:k + 2]
            k += 2
        elif any(a.startswith(n + "=") for n in names):
            moved.append(a)
            k += 1
        else:
            rest.append(a)
            k += 1
    return argv[:sub] + moved + [argv[sub]] + rest


def main():
    app(args=hoist_global_options(sys.argv[1:]), prog_name="adp-ti")


if __name__ == "__main__":  # pragma: no cover
    main()
