"""`notebooks/quickstart.ipynb` runs top to bottom (small settings), as a user would run it."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "quickstart.ipynb"


def test_notebook_is_generated_from_its_source():
    """`notebooks/make_quickstart.py` is the source of truth: the committed cells match it."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_quickstart", NOTEBOOK.with_name("make_quickstart.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    committed = nbformat.read(NOTEBOOK, as_version=4)
    assert [c.source for c in committed.cells] == [c.source for c in module.CELLS]


@pytest.mark.slow
def test_quickstart_notebook_executes(tmp_path, monkeypatch):
    monkeypatch.setenv("UAO_NB_EPISODES", "2")
    monkeypatch.setenv("UAO_NB_ITERATIONS", "1")
    monkeypatch.setenv("UAO_NB_POOL", "2")  # seeds 3000, 3001: clean successes of the shipped victim
    monkeypatch.setenv("UAO_NB_OUTPUT", str(tmp_path / "out"))
    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 4, "expected the training curve, the scene, the loss curve and the eval plots"
    html = [o for o in outputs if "text/html" in o.get("data", {}) and "<video" in o["data"]["text/html"]]
    assert html, "the side-by-side video is not shown"
    assert (tmp_path / "out" / "eval" / "metrics.json").is_file()
