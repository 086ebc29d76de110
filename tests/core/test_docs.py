"""Meta-test: every public function and class of the package is documented."""
import importlib
import inspect
import pkgutil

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
