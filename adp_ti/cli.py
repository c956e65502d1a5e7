"""The ``adp-ti`` command line.

Every command turns an :class:`adp_ti.errors.AdpError` into one clear line on stderr
and a non-zero exit code (2 for bad input, 1 for a planning failure); tracebacks are
shown only with ``ADP_TI_DEBUG=1``.
"""

from __future__ import annotations

import functools
import os
import sys
from typing import Optional

import typer

from ._version import __version__
from .errors import AdpError, PlannerError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="adp_ti: terrain-aware hybrid A* path planning for UGVs (ADP, Zhang et al. 2025).",
)
bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks that print figures.")
app.add_typer(bench_app, name="bench")


def fail(message: str, code: int = 2):
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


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
        None, "--arch", help="Taichi arch: cpu (default) or gpu.", envvar="ADP_TI_ARCH"
    ),
    threads: Optional[int] = typer.Option(
        None, "--threads", help="CPU threads for Taichi (default: all cores).",
        envvar="ADP_TI_THREADS",
    ),
):
    from . import runtime

    try:
        runtime.configure(arch=arch, threads=threads)
    except AdpError as exc:
        fail(str(exc))


@app.command()
def doctor():
    """Report the Taichi arch, CPU threads, and whether torch and open3d import."""
    from . import runtime

    lines = [f"adp-ti {__version__}", f"python {sys.version.split()[0]}"]
    ok = True
    try:
        ti = runtime.ensure_initialised()
        info = runtime.info()
        lines.append(f"taichi {'.'.join(map(str, ti.__version__))}: arch={info['arch']}, "
                     f"cpu threads={info['cpu_threads']}")
    except Exception as exc:  # pragma: no cover - depends on the machine
        ok = False
        lines.append(f"taichi: FAILED ({exc})")
    try:
        import torch

        lines.append(f"torch {torch.__version__}: ok (fuzzy cost weights)")
    except Exception as exc:
        lines.append(f"torch: not available ({exc}); install with `pip install torch==2.13.0` "
                     "(needed only for task-mode weights)")
    lines.append(_open3d_status())
    typer.echo("\n".join(lines))
    if not ok:
        raise typer.Exit(1)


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
from . import cli_experiments  # noqa: E402,F401  (experiments)


def main():
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
