"""Taichi runtime: initialised once, lazily, never at import.

``configure(arch=..., threads=...)`` may be called before the first kernel runs;
afterwards a different request raises :class:`ConfigError` (Taichi cannot be
re-initialised without invalidating every field).  Environment variables
``ADP_TI_ARCH`` (cpu | gpu | cuda | vulkan | metal) and ``ADP_TI_THREADS`` set the
defaults.  Never fork a process after Taichi is initialised (use ``spawn``).

A GPU arch is probed first in a child process (Taichi can crash the process that
initialises a GPU backend on a machine without one); without a usable GPU the
request fails with :class:`GpuUnavailable` instead of a segfault.

Compiled kernels are kept in Taichi's offline cache under a per-user directory
(:func:`cache_dir`: ``$ADP_TI_CACHE_DIR``, else ``$XDG_CACHE_HOME/adp_ti/taichi``,
else ``~/.cache/adp_ti/taichi``), so a second process compiles nothing.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

from ..errors import ConfigError, GpuUnavailable
from ..validation import is_integer

_lock = threading.Lock()
_state = {"initialised": False, "arch": None, "threads": None, "requested": None}

ARCHES = ("cpu", "gpu", "cuda", "vulkan", "metal")
#: Taichi's names of the CPU backends (anything else is a GPU).
CPU_ARCH_NAMES = ("x64", "arm64")
#: Seconds the GPU probe may take (importing Taichi and initialising a backend).
GPU_PROBE_TIMEOUT_S = 120.0
_gpu_verdicts: dict = {}  # requested arch -> (usable, arch name or reason); per process


def cache_dir() -> Path:
    """The per-user directory of Taichi's offline cache (see the module docstring)."""
    env = os.environ.get("ADP_TI_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "adp_ti" / "taichi"


#: The probe, run from a file: Taichi reads a kernel's source code, which code given
#: with ``python -c`` has not (that raised a garbled ``OSError: Cannot find source
#: code`` for every GPU arch).  A fall-back to the CPU is reported before any kernel.
_PROBE = """
import contextlib, io, os, sys
os.environ.setdefault("TI_ENABLE_TORCH", "0"); os.environ.setdefault("TI_ENABLE_PADDLE", "0")
with contextlib.redirect_stdout(io.StringIO()):
    import taichi as ti
    ti.init(arch=getattr(ti, sys.argv[1]), log_level=ti.ERROR, offline_cache=False)
name = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
if name in ("x64", "arm64"):
    print(name, "fallback")
    sys.exit(0)
with contextlib.redirect_stdout(io.StringIO()):
    x = ti.field(ti.f32, shape=4)
    @ti.kernel
    def fill():
        for i in x:
            x[i] = i * 2.0
    fill()
    ok = float(x.to_numpy().sum()) == 12.0
print(str(ti.lang.impl.current_cfg().arch).split(".")[-1], "ok" if ok else "wrong")
"""


def probe_gpu(arch: str = "gpu") -> tuple[bool, str]:
    """Whether Taichi's ``arch`` (gpu, cuda, vulkan, metal) runs a kernel on a GPU here.

    Tried in a child process, once per process and arch: ``(True, backend name)`` or
    ``(False, why)``.  A fall-back to the CPU counts as no GPU."""
    arch = arch.lower()
    if arch in _gpu_verdicts:
        return _gpu_verdicts[arch]
    if arch not in ARCHES or arch == "cpu":
        raise ConfigError(f"probe_gpu takes a GPU arch ({', '.join(ARCHES[1:])}), got {arch!r}")
    env = dict(os.environ, TI_ENABLE_PYBUF="0")
    import tempfile

    try:
        with tempfile.TemporaryDirectory(prefix="adp_ti-gpu-probe-") as tmp:
            script = Path(tmp) / "adp_ti_gpu_probe.py"
            script.write_text(_PROBE)
            proc = subprocess.run([sys.executable, str(script), arch], capture_output=True,
                                  text=True, timeout=GPU_PROBE_TIMEOUT_S, env=env)
    except subprocess.TimeoutExpired:
        verdict = (False, f"the probe did not finish in {GPU_PROBE_TIMEOUT_S:.0f} s")
    except OSError as exc:
        verdict = (False, f"the probe could not start ({exc})")
    else:
        words = proc.stdout.split()
        if proc.returncode != 0:
            how = (f"crashed (signal {-proc.returncode})" if proc.returncode < 0
                   else f"failed (exit {proc.returncode})")
            hint = [ln for ln in proc.stderr.splitlines()
                    if ln.strip() and not ln.startswith("[I ")]  # not Taichi's info lines
            verdict = (False, f"initialising Taichi's {arch} backend {how}"
                       + (f": {hint[-1].strip()[:160]}" if hint else ""))
        elif len(words) >= 2 and words[-2] in CPU_ARCH_NAMES:
            verdict = (False, f"Taichi found no GPU for arch={arch} (it fell back to the CPU)")
        elif len(words) < 2 or words[-1] != "ok":
            verdict = (False, f"a test kernel on Taichi's {arch} backend gave a wrong answer")
        else:
            verdict = (True, words[-2])
    _gpu_verdicts[arch] = verdict
    return verdict


def check_gpu(arch: str) -> str:
    """Raise :class:`GpuUnavailable` (one line, with the CPU fix) unless ``arch`` works."""
    ok, what = probe_gpu(arch)
    if not ok:
        raise GpuUnavailable(
            f"no GPU is usable for arch={arch}: {what}; run on the CPU instead "
            "(--arch cpu, or unset ADP_TI_ARCH)")
    return what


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
    if threads is not None and (not is_integer(threads) or threads < 1):
        raise ConfigError(f"threads must be a positive integer, got {threads!r}")
    if threads is not None:
        threads = int(threads)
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


class OneLineWrapper(textwrap.TextWrapper):
    """``textwrap.TextWrapper`` that answers a text fitting on one line without its
    chunking: the same list, ``[text]`` less its trailing spaces (``[]`` for blanks).

    Taichi builds a kernel by walking its Python AST, and for every node it formats a
    debug message of the source line with a caret marker under the node, each through
    ``TextWrapper(width=80).wrap``.  That wrapping was half of materialising a kernel
    here (the fused child kernel: ~9,400 messages, 0.6 of 1.0 s in a profile); nearly
    all of those lines fit in 80 columns.  The short cut applies only where the result
    is certain (printable text, so no tabs or other whitespace to munge; no indents,
    line cap or sentence fixing); everything else goes through TextWrapper itself.
    """

    def wrap(self, text):
        if (len(text) <= self.width and text.isprintable() and not self.initial_indent
                and self.max_lines is None and self.drop_whitespace and not self.fix_sentence_endings):
            return [text.rstrip(" ")] if text.strip(" ") else []
        return super().wrap(text)


def _quicker_debug_info() -> bool:
    """Let Taichi's AST builder wrap its debug lines with :class:`OneLineWrapper`
    (the same messages, quicker); False where this Taichi has no such hook (a later
    release), which then builds as it always did."""
    try:
        from taichi.lang.ast import ast_transformer_utils as atu
    except ImportError:
        return False
    if getattr(atu, "TextWrapper", None) is textwrap.TextWrapper:
        atu.TextWrapper = OneLineWrapper
    return getattr(atu, "TextWrapper", None) is OneLineWrapper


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
    _quicker_debug_info()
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
        if arch_name != "cpu":
            check_gpu(arch_name)  # before Taichi touches the GPU in this process
        arch = {"cpu": ti.cpu, "gpu": ti.gpu, "cuda": ti.cuda, "vulkan": ti.vulkan,
                "metal": ti.metal}[arch_name]
        kwargs = dict(arch=arch, default_fp=ti.f32, log_level=ti.WARN, offline_cache=True)
        cdir = cache_dir()
        try:
            cdir.mkdir(parents=True, exist_ok=True)
            kwargs["offline_cache_file_path"] = str(cdir)
        except OSError:  # unwritable: Taichi's own default location
            pass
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
        _state["cache_dir"] = kwargs.get("offline_cache_file_path")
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
        "cache_dir": _state.get("cache_dir") or str(cache_dir()),
    }
