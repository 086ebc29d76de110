"""The notebooks are executed, so the walk-throughs cannot drift from the API."""
from pathlib import Path

import jupytext
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"


@pytest.mark.parametrize("name, overrides", [
    ("paper.py", {"DURATION_S = 1.0": "DURATION_S = 0.3"}),
    ("tradeoffs.py", {"N_PROFILES = 16": "N_PROFILES = 2", "N_PERIODS = 2500": "N_PERIODS = 500",
                      "N_PLANTS = 8": "N_PLANTS = 2", "N_GRID = 9": "N_GRID = 3"}),
    ("discrepancy.py", {"EMPS_MAX_EFFECTS = 4": "EMPS_MAX_EFFECTS = 2", "HIDDEN_MAX_EFFECTS = 4": "HIDDEN_MAX_EFFECTS = 1"}),
])
def test_notebook_executes(name, overrides, tmp_path):
    text = (NOTEBOOKS / name).read_text()
    for old, new in overrides.items():
        assert old in text, f"{name} no longer has the line {old!r} the test shortens"
        text = text.replace(old, new)
    nb = jupytext.reads(text, fmt="py:percent")
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
