"""The documentation's notebook (docs/notebooks/first-plan.md, jupytext MyST) runs in a Jupyter
kernel from start to end and shows what its text says it shows."""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parent.parent / "docs" / "notebooks" / "first-plan.md"
#: The notebook's figures: the plan, the cost history and the replay's distance from the plan.
FIGURES = 3


@pytest.mark.slow
def test_first_plan_notebook_runs_and_shows_its_report_and_figures(tmp_path):
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    notebook = jupytext.read(NOTEBOOK)
    client = nbclient.NotebookClient(notebook, kernel_name="python3", timeout=300,
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on the first cell that fails

    outputs = [output for cell in notebook.cells if cell.cell_type == "code"
               for output in cell.outputs]
    assert not [output for output in outputs if output.output_type == "error"]
    printed = "".join(output.get("text", "") for output in outputs
                      if output.output_type == "stream" and output.name == "stdout")
    assert "converged: True" in printed
    assert "agent pairs that touched: 0" in printed
    images = [output for output in outputs if "image/png" in output.get("data", {})]
    assert len(images) == FIGURES
    assert list(tmp_path.iterdir()) == []  # the notebook writes no files
