"""GPU checks (marker ``gpu``; skipped where Taichi finds no GPU).

Taichi runs on the CPU in the test process, so the GPU side runs in a subprocess with
ADP_TI_ARCH=gpu and its results are compared with the CPU kernels here."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.gpu

GPU_CODE = r"""
import json, sys
import numpy as np
from adp_ti.evaluation import runtime
from adp_ti.scenes import small_scene
from adp_ti.evaluation.taichi_evaluator import Evaluator
ti = runtime.ensure_initialised()
arch = runtime.info()["arch"]
if arch in ("x64", "arm64"):
    print("RESULT" + json.dumps({"arch": arch}))
    sys.exit(0)
t = small_scene("high", seed=2)
ev = Evaluator(t)
rng = np.random.default_rng(0)
p = np.stack([rng.uniform(3, 27, 300), rng.uniform(3, 27, 300), rng.uniform(-3.1, 3.1, 300)], 1)
a = ev.evaluate(p, 1.0)
pe = ev.evaluate_path(p)
from adp_ti.planner import Planner
r = Planner(t).plan((4.0, 4.0, 0.8), (24.0, 24.0, 0.8))
print("RESULT" + json.dumps({"arch": arch, "reason": a.reason.tolist(), "terms": a.terms.tolist(),
      "pitch": pe.pitch_rad.tolist(), "status": r.status.value}))
"""


@pytest.fixture(scope="module")
def gpu_result():
    env = dict(os.environ, ADP_TI_ARCH="gpu")
    p = subprocess.run([sys.executable, "-c", GPU_CODE], capture_output=True, text=True, env=env,
                       timeout=600)
    line = [l for l in p.stdout.splitlines() if l.startswith("RESULT")]
    if p.returncode != 0 or not line:
        pytest.skip(f"no usable GPU backend: {p.stderr.strip().splitlines()[-1:]}")
    res = json.loads(line[0][6:])
    if res["arch"] in ("x64", "arm64"):
        pytest.skip("Taichi found no GPU (it fell back to the CPU)")
    return res


def test_gpu_kernels_match_cpu(gpu_result):
    from adp_ti.evaluation.taichi_evaluator import Evaluator
    from adp_ti.scenes import small_scene

    t = small_scene("high", seed=2)
    ev = Evaluator(t)
    rng = np.random.default_rng(0)
    p = np.stack([rng.uniform(3, 27, 300), rng.uniform(3, 27, 300), rng.uniform(-3.1, 3.1, 300)], 1)
    a = ev.evaluate(p, 1.0)
    reason = np.array(gpu_result["reason"])
    assert (reason == a.reason).mean() > 0.995
    v = (reason == 0) & a.valid
    np.testing.assert_allclose(np.array(gpu_result["terms"])[v], a.terms[v], rtol=1e-3, atol=2e-3)
    np.testing.assert_allclose(np.array(gpu_result["pitch"]), ev.evaluate_path(p).pitch_rad, atol=1e-4)


def test_gpu_planner_runs(gpu_result):
    from adp_ti.planner import Planner
    from adp_ti.scenes import small_scene

    cpu = Planner(small_scene("high", seed=2)).plan((4.0, 4.0, 0.8), (24.0, 24.0, 0.8))
    assert gpu_result["status"] == cpu.status.value == "SUCCESS"
