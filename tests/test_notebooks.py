"""Each committed notebook runs top to bottom in test mode and is committed without outputs."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
STATION_NOTEBOOKS = ["01_bilateral_teleop.ipynb", "02_demonstrations.ipynb"]


@pytest.mark.parametrize("name", STATION_NOTEBOOKS)
def test_notebook_runs_in_test_mode(name, tmp_path, monkeypatch, request):
    monkeypatch.setenv("BIACT_TEST_MODE", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    if name == "02_demonstrations.ipynb":  # its softball demonstration is the shared one (collect keeps it)
        directory, _, _ = request.getfixturevalue("pick_place_collection")
        before = {path: path.stat().st_mtime_ns for path in directory.iterdir()}
        monkeypatch.setenv("BIACT_EPISODES", str(directory))
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code"), "commit it clean"
    NotebookClient(
        notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    errors = [out for cell in notebook.cells for out in cell.get("outputs", []) if out.output_type == "error"]
    assert not errors, errors
    if name == "02_demonstrations.ipynb":
        assert {path: path.stat().st_mtime_ns for path in directory.iterdir()} == before  # nothing recorded again


@pytest.mark.slow
def test_autonomous_notebook_runs(pick_place_collection, tmp_path, monkeypatch):
    """04 trains a tiny policy on the shared recorded demonstrations and drives the follower with it."""
    directory, _, _ = pick_place_collection
    monkeypatch.setenv("BIACT_TEST_MODE", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("BIACT_EPISODES", str(directory))
    monkeypatch.setenv("BIACT_WORK_DIR", str(tmp_path))
    monkeypatch.delenv("BIACT_POLICY", raising=False)
    notebook = nbformat.read(NOTEBOOKS / "04_autonomous.ipynb", as_version=4)
    assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code"), "commit it clean"
    NotebookClient(
        notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    assert len(list((tmp_path / "trials").glob("*.hdf5"))) == 1
