"""The notebooks are executed, so the walk-throughs cannot drift from the API, and use the library's public API only."""
import ast
from pathlib import Path

import jupytext
import pytest
from nbclient import NotebookClient

pytestmark = pytest.mark.slow  # end-to-end runs (diagnoses, tunings): `python -m pytest -q -m slow`

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"
#: Underscore names that are public API (the NamedTuple methods).
PUBLIC_UNDERSCORE = {"_replace", "_asdict", "_fields", "_make"}


def private(name: str) -> bool:
    """A ``_``-prefixed name that is neither a dunder nor a NamedTuple method."""
    return name.startswith("_") and not name.startswith("__") and name not in PUBLIC_UNDERSCORE


def api_violations(source: str) -> list:
    """Imports from ``tuning``, relative imports, and private names imported or reached through an import."""
    tree = ast.parse(source)
    bound, found = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules = [a.name for a in node.names]
            names = []
            bound.update((a.asname or a.name).split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                found.append(f"line {node.lineno}: relative import")
            modules, names = [node.module or ""], [a.name for a in node.names]
            bound.update(a.asname or a.name for a in node.names)
        else:
            continue
        for module in modules:
            parts = module.split(".")
            if parts[0] == "tuning":
                found.append(f"line {node.lineno}: imports {module} (the application, not the library)")
            if module != "__future__" and any(private(p) for p in parts):
                found.append(f"line {node.lineno}: private module {module}")
        found += [f"line {node.lineno}: private name {n}" for n in names if private(n)]
    for node in ast.walk(tree):  # attribute chains rooted at an imported name: np.x._y, obj._z
        if isinstance(node, ast.Attribute) and private(node.attr):
            root = node.value
            while isinstance(root, ast.Attribute):
                root = root.value
            if isinstance(root, ast.Name) and root.id in bound:
                found.append(f"line {node.lineno}: private attribute {root.id}...{node.attr}")
    return found


def test_the_api_check_refuses_tuning_and_private_names():
    bad = ("from tuning.optim import objectives as obj\nimport tuning.cli\nfrom lae_jax.x import _hidden\n"
           "from lae_jax._core import a\nimport lae_jax\nlae_jax.control._run()\nfrom . import sibling\n")
    assert len(api_violations(bad)) == 6
    good = "import numpy as np\nfrom lae_jax.plant.rig import paper_rig\nr = paper_rig()._replace(mass=1.0)\nx._y = 1\n"
    assert api_violations(good) == []


@pytest.mark.parametrize("name", sorted(p.name for p in NOTEBOOKS.glob("*.py")))
def test_notebook_uses_the_public_library_api_only(name):
    assert api_violations((NOTEBOOKS / name).read_text()) == []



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
