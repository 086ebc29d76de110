"""Meta-tests: every public function and class is documented, and the documentation's citations and links resolve."""
import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest

import lae_jax
import tuning


def _public_objects():
    for package in (lae_jax, tuning):
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            module = importlib.import_module(info.name)
            for name, obj in vars(module).items():
                if name.startswith("_") or not (inspect.isfunction(obj) or inspect.isclass(obj)):
                    continue
                if getattr(obj, "__module__", None) != module.__name__:
                    continue  # imported from elsewhere
                yield f"{module.__name__}.{name}", obj


@pytest.mark.parametrize("qualname, obj", list(_public_objects()), ids=lambda x: x if isinstance(x, str) else "")
def test_public_object_has_numpydoc_docstring(qualname, obj):
    doc = inspect.getdoc(obj)
    assert doc and len(doc) > 20, f"{qualname} has no docstring"
    if inspect.isfunction(obj):
        params = [p for p in inspect.signature(obj).parameters if p not in ("self", "args", "kwargs")]
        if params:
            assert "Parameters" in doc, f"{qualname} does not document its parameters"


# --- The documentation inside the repository: citations, links, the README's size -----------------

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
README_MAX_BYTES = 15_000
_DOC_PATH = re.compile(r"\bdocs/[\w./-]+?\.md\b")
_SECTION = re.compile(r"design\.md\)?,?\s+sections?\s+(\d+)")
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)[^)]*\)")
_FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def _code_files():
    for folder in ("lae_jax", "tuning", "notebooks", "tests"):
        yield from sorted((ROOT / folder).rglob("*.py"))


def _joined(text: str) -> str:
    """The text with line breaks (and the comment marks that continue a comment) as single spaces."""
    return re.sub(r"\s*\n\s*#?\s*", " ", text)


def _design_sections() -> set:
    return set(re.findall(r"^##\s+(\d+)\.", (DOCS / "design.md").read_text(), re.M))


def _markdown_files():
    return [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]


def test_code_cites_only_docs_inside_the_repository():
    outside = "DESIGN" + ".md"  # the contract's old name, outside the repository
    for path in _code_files():
        text = path.read_text()
        assert outside not in text, f"{path.relative_to(ROOT)} cites {outside}; cite docs/design.md"
        for cited in _DOC_PATH.findall(_joined(text)):
            assert (ROOT / cited).is_file(), f"{path.relative_to(ROOT)} cites {cited}, which does not exist"


def test_cited_design_sections_exist():
    sections = _design_sections()
    assert {"4", "5", "8"} <= sections
    for path in [*_code_files(), *_markdown_files()]:
        for number in _SECTION.findall(_joined(path.read_text())):
            assert number in sections, f"{path.relative_to(ROOT)} cites docs/design.md section {number}, which has no heading"


def test_readme_is_short():
    size = len((ROOT / "README.md").read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes; at most {README_MAX_BYTES}"


@pytest.mark.parametrize("page", _markdown_files(), ids=lambda p: p.name)
def test_relative_links_resolve(page):
    text = _FENCE.sub("", page.read_text())
    for target in _LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a web address or an anchor on the same page
        path = (page.parent / target.split("#", 1)[0]).resolve()
        assert path.exists(), f"{page.relative_to(ROOT)} links to {target}, which does not exist"


def test_readme_test_command_is_what_ci_runs():
    blocks = re.findall(r"^```bash\n(.*?)\n```", (ROOT / "README.md").read_text(), re.S | re.M)
    assert len(blocks) >= 2, "README.md lost its two quickstart commands"
    ci = (ROOT / ".ci" / "run").read_text()
    for step in ('pip install -e ".[test]"', "python -m pytest -q"):
        assert step in blocks[1] and step in ci, step
    # the quick run leaves the slow marker out (pyproject's addopts); CI runs that part as well
    slow = "python -m pytest -q -m slow -n 0"  # one test at a time (the quick run is on every core)
    assert slow in ci.splitlines() and f"`{slow}`" in (ROOT / "README.md").read_text()


def test_top_level_exports_exist_and_are_public():
    missing = [name for name in lae_jax.__all__ if not hasattr(lae_jax, name)]
    assert not missing
    assert all(not name.startswith("_") for name in lae_jax.__all__)


def test_readme_python_example_runs():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README.md shows no Python example"
    namespace = {}
    exec(compile(blocks[0].replace("2500", "300"), "README.md", "exec"), namespace)  # a shorter motion
    assert "out" in namespace
