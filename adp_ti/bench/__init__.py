"""Benchmarks that print figures (run through ``adp-ti bench ...``); never timed tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from ..errors import AdpError


class BenchmarkError(AdpError, RuntimeError):
    code = "BENCHMARK_FAILED"


def run_with_threads(threads: int, call: str) -> dict:
    """Evaluate ``call`` (a Python expression returning a JSON-able value, with
    ``from adp_ti.bench... import ...`` done in it) in a fresh interpreter whose Taichi
    uses ``threads`` CPU threads: Taichi fixes its pool at initialisation, and a fresh
    process (not a fork) is the safe way to get another."""
    env = dict(os.environ, ADP_TI_THREADS=str(threads))
    env.setdefault("ADP_TI_ARCH", "cpu")
    code = f"import json\n{call[0]}\nprint('RESULT' + json.dumps({call[1]}))"
    # on a terminal the worker's progress bars (stderr) show through
    live = sys.stderr.isatty()
    proc = subprocess.run([sys.executable, "-c", code], env=env, text=True, stdout=subprocess.PIPE,
                          stderr=None if live else subprocess.PIPE)
    line = [l for l in proc.stdout.splitlines() if l.startswith("RESULT")]
    if proc.returncode != 0 or not line:
        last = (proc.stderr or "").strip().splitlines() or ["see the output above" if live else "no output"]
        raise BenchmarkError(f"benchmark worker failed (threads={threads}): {last[-1]}")
    return json.loads(line[0][len("RESULT"):])
