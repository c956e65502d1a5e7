"""Taichi runtime: initialised once, lazily, never at import.

``configure(arch=..., threads=...)`` may be called before the first kernel runs;
afterwards a different request raises :class:`ConfigError` (Taichi cannot be
re-initialised without invalidating every field).  Environment variables
``ADP_TI_ARCH`` (cpu | gpu | cuda | vulkan | metal) and ``ADP_TI_THREADS`` set the
defaults.  Never fork a process after Taichi is initialised (use ``spawn``).
"""

from __future__ import annotations

import contextlib
import io
import os
import threading

from .errors import ConfigError

_lock = threading.Lock()
_state = {"initialised": False, "arch": None, "threads": None, "requested": None}

ARCHES = ("cpu", "gpu", "cuda", "vulkan", "metal")


def _default_threads() -> int:
    env = os.environ.get("ADP_TI_THREADS")
    if env:
        try:
            n = int(env)
        except ValueError:
            raise ConfigError(f"ADP_TI_THREADS must be an integer, got {env!r}") from None
        if n < 1:
            raise ConfigError(f"ADP_TI_THREADS must be >= 1, got {n}")
        return n
    return os.cpu_count() or 1


def configure(arch: str | None = None, threads: int | None = None) -> None:
    """Choose the arch and CPU thread count before the first kernel runs."""
    arch = (arch or os.environ.get("ADP_TI_ARCH") or "cpu").lower()
    if arch not in ARCHES:
        raise ConfigError(f"unknown Taichi arch {arch!r}; choose one of {ARCHES}")
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise ConfigError(f"threads must be a positive integer, got {threads!r}")
    with _lock:
        if _state["initialised"]:
            want = (arch, threads if threads is not None else _state["threads"])
            if want != _state["requested"]:
                raise ConfigError(
                    f"Taichi is already initialised with arch={_state['requested'][0]}, "
                    f"threads={_state['requested'][1]}; configure() must run before the first "
                    "kernel (or start a new process)"
                )
            return
        _state["requested"] = (arch, threads if threads is not None else _default_threads())


def _import_taichi():
    """Import Taichi without its side effects: Taichi imports torch (and paddle) when
    installed unless told not to (adp_ti keeps torch out of planning), and prints a
    banner (shown with ADP_TI_DEBUG=1)."""
    os.environ.setdefault("TI_ENABLE_TORCH", "0")
    os.environ.setdefault("TI_ENABLE_PADDLE", "0")
    os.environ.setdefault("TI_ENABLE_PYBUF", "0")  # no stdout wrapping (no kernel prints)
    if os.environ.get("ADP_TI_DEBUG"):
        import taichi as ti
    else:
        with contextlib.redirect_stdout(io.StringIO()):
            import taichi as ti
    return ti


def ensure_initialised():
    """Initialise Taichi on first use; return the ``taichi`` module."""
    ti = _import_taichi()

    with _lock:
        if _state["initialised"]:
            return ti
        if _state["requested"] is None:
            _state["requested"] = (
                (os.environ.get("ADP_TI_ARCH") or "cpu").lower(),
                _default_threads(),
            )
        arch_name, threads = _state["requested"]
        arch = {"cpu": ti.cpu, "gpu": ti.gpu, "cuda": ti.cuda, "vulkan": ti.vulkan,
                "metal": ti.metal}[arch_name]
        kwargs = dict(arch=arch, default_fp=ti.f32, log_level=ti.WARN, offline_cache=True)
        if arch_name == "cpu":
            kwargs["cpu_max_num_threads"] = threads
        if os.environ.get("ADP_TI_DEBUG"):
            ti.init(**kwargs)
        else:
            with contextlib.redirect_stdout(io.StringIO()):
                ti.init(**kwargs)
        _state["initialised"] = True
        _state["arch"] = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
        _state["threads"] = threads
        return ti


def info() -> dict:
    """What the runtime is (or would be) using, without initialising it."""
    req = _state["requested"] or (
        (os.environ.get("ADP_TI_ARCH") or "cpu").lower(),
        _default_threads(),
    )
    return {
        "initialised": _state["initialised"],
        "arch_requested": req[0],
        "arch": _state["arch"],
        "cpu_threads": req[1],
    }
