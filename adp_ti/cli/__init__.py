"""The ``adp-ti`` command line, assembled here: the main command's global options
(``--version``, ``--arch``, ``--threads``), one module per command group registering its
commands on the apps of :mod:`adp_ti.cli.common`, and :func:`main` (the console script).

The command modules import :mod:`~adp_ti.cli.common` only, never this package's names,
so the imports run one way: ``adp_ti.cli`` -> command modules -> ``common`` -> the library.

Every command turns an :class:`adp_ti.errors.AdpError` into one clear line on stderr
and a non-zero exit code (2 for bad input, 1 for a planning failure); tracebacks are
shown only with ``ADP_TI_DEBUG=1``.
"""

from __future__ import annotations

import sys
from typing import Optional

import typer

from .._version import __version__
from ..errors import AdpError
from .common import app, bench_app, fail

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
    from ..evaluation import runtime

    try:
        runtime.configure(arch=arch, threads=threads)
    except AdpError as exc:
        fail(str(exc))


# --- command modules: each defines its commands on `app` / `bench_app` when imported;
# their order is the order of the help's command list ---
from . import doctor  # noqa: E402,F401  (doctor)
from . import plan  # noqa: E402,F401  (demo, plan, bench kernels, plan, modes, primitives)
from . import weights  # noqa: E402,F401  (train-weights, weights)
from . import ingest  # noqa: E402,F401  (ingest, bench ingest)
from . import batch  # noqa: E402,F401  (batch, batch make-queries, bench batch, guidance)
from . import export  # noqa: E402,F401  (export: a result file to a GIS line layer)
from . import experiments  # noqa: E402,F401  (experiments)
from . import bench  # noqa: E402,F401  (bench softwalls, bench scale)

__all__ = ["app", "bench_app", "hoist_global_options", "main"]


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

