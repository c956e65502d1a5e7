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
else ``~/.cache/adp_ti/taichi``), so a second process compiles nothing.  Taichi's C++
core needs a cache directory of its own (``$XDG_CACHE_HOME``, else ``$HOME/.cache``): with
``HOME`` unset it aborts, with ``XDG_CACHE_HOME`` a file or ``/dev/null`` it crashes at
exit.  Before Taichi starts (:func:`prepare_environment`) such an environment is detected
and this process is given a private temporary cache instead, with a
:class:`CacheWarning`; ``doctor`` reports it (``info()["cache_note"]``).

The CPU thread count is at most :func:`max_threads` (a few times the CPUs), and the
threads are tried before Taichi starts its pool (:func:`check_threads_start`): a failed
thread start is a :class:`ConfigError`, not a hang.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import tempfile
import textwrap
import threading
import warnings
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


class CacheWarning(RuntimeWarning):
    """The environment gives Taichi no usable cache directory; this process uses a
    private temporary one (the message names the variable and the fix)."""


#: At most this many CPU threads per CPU (:func:`max_threads`).
THREADS_PER_CPU = 4
#: ... and at least this many allowed on any machine.
MIN_MAX_THREADS = 16


def max_threads() -> int:
    """The most CPU threads Taichi may be given here: ``THREADS_PER_CPU`` x the CPUs
    (at least ``MIN_MAX_THREADS``); more only oversubscribes the cores, and tens of
    thousands never start."""
    return max(MIN_MAX_THREADS, THREADS_PER_CPU * (os.cpu_count() or 1))


def check_threads(n, what: str = "threads") -> int:
    """``n`` as an int in 1..:func:`max_threads`, else a one-line :class:`ConfigError`."""
    if not is_integer(n) or int(n) < 1:
        raise ConfigError(f"{what} must be a positive integer, got {n!r}")
    cap = max_threads()
    if int(n) > cap:
        raise ConfigError(
            f"{what} must be at most {cap} ({THREADS_PER_CPU} x the {os.cpu_count() or 1} "
            f"CPU(s) here), got {int(n)}; use {os.cpu_count() or 1} (one per CPU) or leave it unset")
    return int(n)


def check_threads_start(n: int) -> None:
    """Start ``n`` idle threads and join them, before Taichi's pool of ``n`` threads: a
    thread that cannot start (an address-space or process limit) is a one-line
    :class:`ConfigError` here, where inside Taichi it hangs."""
    stop = threading.Event()
    started = []
    try:
        for _ in range(int(n)):
            t = threading.Thread(target=stop.wait, daemon=True)
            t.start()
            started.append(t)
    except (RuntimeError, MemoryError, OSError) as exc:
        raise ConfigError(
            f"cannot start {n} CPU threads here (thread {len(started) + 1} failed: {exc}); "
            "use fewer (--threads / ADP_TI_THREADS) or raise the memory or process limit") from None
    finally:
        stop.set()
        for t in started:
            t.join()


def _home() -> Path | None:
    try:
        return Path.home()
    except (RuntimeError, KeyError):  # no HOME and no password entry
        return None


def cache_dir() -> Path:
    """The per-user directory of Taichi's offline cache (see the module docstring)."""
    env = os.environ.get("ADP_TI_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    home = _home()
    if not xdg and home is None:  # nowhere per-user: a private folder of this process
        return Path(_private_cache()) / "adp_ti" / "taichi"
    base = Path(xdg).expanduser() if xdg else home / ".cache"
    return base / "adp_ti" / "taichi"


_private: dict = {}  # the private temporary cache, found or made once a process


def _private_cache() -> str:
    """A temporary folder of this user's alone: ``adp_ti-cache-<uid>`` in the temporary
    directory (made with mode 0700; reused only where it is a real directory this user
    owns that nobody else may write), else a fresh one of this process."""
    if "dir" not in _private:
        path = None
        getuid = getattr(os, "getuid", None)
        if getuid is not None:
            cand = Path(tempfile.gettempdir()) / f"adp_ti-cache-{getuid()}"
            try:
                cand.mkdir(mode=0o700, exist_ok=True)
                st = os.lstat(cand)
                import stat

                if (stat.S_ISDIR(st.st_mode) and st.st_uid == getuid()
                        and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)):
                    path = str(cand)
            except OSError:
                pass
        _private["dir"] = path or tempfile.mkdtemp(prefix="adp_ti-cache-")
    return _private["dir"]


def _usable_dir(path: Path) -> bool:
    """Whether ``path`` is (or can be made) a writable directory."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError):
        return False
    return path.is_dir() and os.access(path, os.W_OK | os.X_OK)


def prepare_environment() -> str | None:
    """Before Taichi starts in this process (or a probe's child): where ``HOME`` is unset
    or ``XDG_CACHE_HOME`` (or ``$HOME/.cache``) is no usable directory, point
    ``XDG_CACHE_HOME`` at a private temporary folder, so that Taichi's C++ core neither
    aborts nor crashes at exit; warn (:class:`CacheWarning`) once.  Returns the note
    (None where the environment is fine); ``info()["cache_note"]`` keeps it."""
    if "note" in _state:
        return _state["note"]
    xdg = os.environ.get("XDG_CACHE_HOME")
    home = os.environ.get("HOME")
    note = None
    if xdg is not None:
        if not xdg or not _usable_dir(Path(xdg) / "taichi"):
            note = f"XDG_CACHE_HOME={xdg!r} is not a writable directory"
    elif not home:
        note = "HOME is not set (Taichi needs it for its cache)"
    elif not _usable_dir(Path(home) / ".cache" / "taichi"):
        note = f"HOME={home!r} has no writable .cache directory"
    if note is not None:
        tmp = _private_cache()
        os.environ["XDG_CACHE_HOME"] = tmp
        note = (f"{note}: Taichi's cache goes to a private temporary folder ({tmp}); set "
                "XDG_CACHE_HOME (or HOME) to a writable directory, or ADP_TI_CACHE_DIR for "
                "adp_ti's kernels")
        warnings.warn(note, CacheWarning, stacklevel=3)
    _state["note"] = note
    return note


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
    prepare_environment()  # the child inherits a usable cache folder
    env = dict(os.environ, TI_ENABLE_PYBUF="0")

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
        return check_threads(n, "ADP_TI_THREADS")
    return os.cpu_count() or 1


def configure(arch: str | None = None, threads: int | None = None) -> None:
    """Choose the arch and CPU thread count before the first kernel runs."""
    arch = (arch or os.environ.get("ADP_TI_ARCH") or "cpu").lower()
    if arch not in ARCHES:
        raise ConfigError(f"unknown Taichi arch {arch!r}; choose one of {ARCHES}")
    if threads is not None:
        threads = check_threads(threads)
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
    ``TextWrapper(width=80).wrap``.  That wrapping is a large share of materialising a
    kernel (a big kernel formats thousands of messages), and nearly all of those lines
    fit in 80 columns.  The short cut applies only where the result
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
    prepare_environment()  # Taichi's core reads HOME / XDG_CACHE_HOME from the start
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
        # fast_math off: LLVM may then not reassociate or contract float arithmetic, so a
        # kernel's results depend on its source alone, not on the code around it (the
        # dense and paged terrain forms, adp_ti.evaluation.atlas, agree bit for bit; with
        # fast math they differed by float32 roundings); no slower (docs/benchmarks.md,
        # "Terrain at scale").
        kwargs = dict(arch=arch, default_fp=ti.f32, log_level=ti.WARN, offline_cache=True,
                      fast_math=False)
        cdir = cache_dir()
        if not _usable_dir(cdir):  # unwritable: a private folder of this process
            bad = cdir
            cdir = Path(_private_cache()) / "adp_ti"
            cdir.mkdir(parents=True, exist_ok=True)
            note = (f"the kernel cache {str(bad)!r} is not a writable directory: compiled kernels "
                    f"go to a private temporary folder ({cdir}); set ADP_TI_CACHE_DIR to a "
                    "writable directory")
            _state["note"] = "; ".join(n for n in (_state.get("note"), note) if n)
            warnings.warn(note, CacheWarning, stacklevel=2)
        kwargs["offline_cache_file_path"] = str(cdir)
        if arch_name == "cpu":
            kwargs["cpu_max_num_threads"] = threads
            check_threads_start(threads)
        try:
            if os.environ.get("ADP_TI_DEBUG"):
                ti.init(**kwargs)
            else:
                with contextlib.redirect_stdout(io.StringIO()):
                    ti.init(**kwargs)
        except (RuntimeError, MemoryError) as exc:  # e.g. its 1 GiB pool under `ulimit -v`
            why = " ".join(str(exc).split())[:200] or type(exc).__name__
            raise ConfigError(f"Taichi could not start ({why}); raise the memory limit (`ulimit -v`) "
                              "or use fewer threads (--threads / ADP_TI_THREADS)") from None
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
        "cache_note": _state.get("note"),
    }
