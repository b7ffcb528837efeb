"""The notebook ``docs/notebooks/quickstart.ipynb`` runs from top to bottom in a real
Jupyter kernel (nbclient and ipykernel, the ``test`` extra), as a user's Jupyter would run
it, and is committed without outputs."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "docs" / "notebooks" / "quickstart.ipynb"


def test_the_notebook_is_committed_without_outputs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(not c.outputs and c.execution_count is None for c in code)


def test_the_notebook_runs_in_a_kernel(tmp_path):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    # a last cell, not saved: the kernel must be this interpreter with this checkout's
    # package (a kernel spec of another Python would test another installation)
    nb.cells.append(nbformat.v4.new_code_cell(
        "import sys, fem_granular\nprint(sys.executable)\nprint(fem_granular.__file__)"))
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()        # raises CellExecutionError, with the traceback, if a cell fails
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "completed: 21 frames" in text and "gamma_c = 1.8130" in text
    assert any("image/png" in o.get("data", {}) for o in outputs), "no figure shown"
    executable, package = text.strip().splitlines()[-2:]
    assert executable == sys.executable
    assert Path(package).resolve().is_relative_to(ROOT)
    assert not list(tmp_path.iterdir()), "the notebook wrote into its folder"
