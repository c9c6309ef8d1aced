"""Both notebooks run top to bottom on the committed samples (datasets/sample-*)."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


# predicted_rewards on sample-slide-ca1: tables, nominations and rewards of 2 episodes, their
# trajectories, the key-contact and the key-decisive histograms; the decisive section's table
# must show (it is empty on a dataset annotated without --decisive)
@pytest.mark.parametrize(
    "name,min_images,shown", [("predicted_rewards.ipynb", 9, "key exactly on decisive"), ("goal_zones.ipynb", 2, None)]
)
def test_notebook_runs(name, min_images, shown):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    errors = [
        o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"
    ]
    assert not errors
    images = sum(
        1 for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if "image/png" in o.get("data", {})
    )
    assert images >= min_images
    if shown:
        html = [
            o["data"].get("text/html", "")
            for c in nb.cells
            if c.cell_type == "code"
            for o in c.get("outputs", [])
            if "data" in o
        ]
        assert any(shown in h for h in html)


def test_notebooks_are_committed_without_outputs():
    for path in NOTEBOOKS.glob("*.ipynb"):
        nb = nbformat.read(path, as_version=4)
        assert all(
            not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code"
        ), path
