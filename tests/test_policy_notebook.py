"""notebooks/03_training.ipynb runs top to bottom in test mode, and is committed without outputs."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parent.parent / "notebooks" / "03_training.ipynb"


@pytest.mark.slow
def test_training_notebook_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("BIACT_TEST_MODE", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.delenv("BIACT_EPISODES", raising=False)
    monkeypatch.setenv("BIACT_WORK_DIR", str(tmp_path))
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code"), (
        "commit it without outputs"
    )
    NotebookClient(
        notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
