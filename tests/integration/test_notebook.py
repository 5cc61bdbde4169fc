"""The tutorial notebook runs end to end (short duration)."""
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NB = Path(__file__).resolve().parents[2] / "notebooks" / "tutorial.ipynb"


def test_tutorial_notebook_executes(tmp_path, monkeypatch):
    monkeypatch.setenv("DRAKE_ETNMPC_NB_DURATION", "2.0")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NB, as_version=4)
    client = NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "etnmpc" in text and "RMSE" in text
    # the comparison table was rendered
    md = [o for o in outputs if o.get("output_type") == "display_data" and "text/markdown" in o.get("data", {})]
    assert md and "periodic-nmpc" in md[0]["data"]["text/markdown"]
