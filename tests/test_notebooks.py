"""Every notebook runs top to bottom in a Jupyter kernel (nbclient), with small settings.

Each notebook has a code line ``SMALL = False``; the test sets it to True (small scenes,
few queries, a short training run).  A failing cell fails the test.  Notebooks must run
offline and write at least one figure into their working directory.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
NEEDS = {"02_fuzzy_weights": ("torch",), "03_experiments": ("ompl", "torch"),
         "04_point_cloud_ingestion": ("laspy",)}


def test_there_are_the_five_notebooks_and_the_quick_start():
    stems = [p.stem for p in NOTEBOOKS]
    for prefix in ("01_", "02_", "03_", "04_", "05_"):
        assert any(s.startswith(prefix) for s in stems), prefix
    assert "quickstart" in stems


@pytest.mark.parametrize("nb", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(nb, tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    for mod in NEEDS.get(nb.stem, ()):
        pytest.importorskip(mod)
    book = nbformat.read(nb, as_version=4)
    code = [c for c in book.cells if c.cell_type == "code"]
    assert code and any("SMALL = False" in c.source for c in code), "a notebook needs a SMALL switch"
    for c in code:
        c.source = c.source.replace("SMALL = False", "SMALL = True")
        # no logic of their own: notebooks call adp_ti, they define no functions or classes
        assert "\ndef " not in "\n" + c.source and "\nclass " not in "\n" + c.source
    client = nbclient.NotebookClient(book, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    assert any(p.suffix == ".png" for p in tmp_path.rglob("*.png")), "the notebook wrote no figure"


def test_notebooks_are_stored_without_outputs():
    for nb in NOTEBOOKS:
        for c in json.loads(nb.read_text())["cells"]:
            if c["cell_type"] == "code":
                assert not c.get("outputs"), f"{nb.name}: clear the outputs before committing"
