"""Every notebook's code cells run top to bottom (small settings), without Jupyter."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("nb", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(nb, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cells = [c for c in json.loads(nb.read_text())["cells"] if c["cell_type"] == "code"]
    assert cells
    ns: dict = {}
    for k, cell in enumerate(cells):
        src = "".join(cell["source"]).replace("SMALL = False", "SMALL = True")
        exec(compile(src, f"{nb.name}[cell {k}]", "exec"), ns)
    assert any(p.suffix == ".png" for p in Path(os.getcwd()).iterdir())


def test_there_is_a_notebook():
    assert NOTEBOOKS
