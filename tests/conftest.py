"""Test configuration: float64 on, and JAX's strict dtype promotion where a test asks for it."""
import gc
import os
import re

import jax
import pytest

jax.config.update("jax_enable_x64", True)
# the commands the tests run keep no compilation cache on disk (a test run leaves nothing behind);
# a test of the cache sets its own folder
os.environ["LAE_JAX_CACHE_DIR"] = ""


#: XLA's flag for the quick run: programs compiled without the backend's optimisation passes.
QUICK_XLA_FLAG = "--xla_backend_optimization_level=0"


def pytest_configure(config):
    """The quick run (``-m 'not slow'``, the default) compiles without XLA's backend optimisation.

    Its tests are mostly compilation (small kernels run once against an oracle): unoptimised they
    compile in two thirds of the time and compute the same programs, checked against the same
    references and tolerances.  The slow run (``-m slow``, which CI also runs) and every command a
    user runs keep the default optimisation.  Set before JAX starts its backend (no test module
    is imported yet); a flag already in ``XLA_FLAGS`` is kept.
    """
    if config.getoption("markexpr", "") == "not slow":
        flags = os.environ.get("XLA_FLAGS", "")
        if "xla_backend_optimization_level" not in flags:
            os.environ["XLA_FLAGS"] = f"{flags} {QUICK_XLA_FLAG}".strip()


@pytest.fixture
def strict_promotion():
    """Run a test under ``jax_numpy_dtype_promotion='strict'`` (no silent up-casts)."""
    with jax.numpy_dtype_promotion("strict"):
        yield


@pytest.fixture
def spec():
    """The paper's encoder: 0.5 um per count, Ts = 400 us, 1 us clock, 10 sub-steps."""
    from lae_jax.params import encoder_spec

    return encoder_spec()


@pytest.fixture(autouse=True, scope="module")
def release_compiled_programs():
    """Drop JAX's compiled programs after each test module.

    Every executable XLA compiles on the CPU keeps its own memory mappings; the whole suite compiles
    thousands, and past the kernel's limit on mappings per process (``vm.max_map_count``, 65530 by
    default) the next compilation crashes the interpreter.  Within a module the caches stay, so the
    no-recompilation tests see what they test.
    """
    yield
    jax.clear_caches()
    gc.collect()


#: Names of the figures checked in this run (listed at the end of the run).
CHECKED_FIGURES = set()
#: Legibility problems found since the last test ended (a module fixture's figures included).
FIGURE_PROBLEMS = []


def pytest_sessionfinish(session):
    """A pytest-xdist worker hands its figure names to the controller, which lists them."""
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:
        workeroutput["checked_figures"] = sorted(CHECKED_FIGURES)


@pytest.hookimpl(optionalhook=True)  # a pytest-xdist hook
def pytest_testnodedown(node, error):
    CHECKED_FIGURES.update(getattr(node, "workeroutput", {}).get("checked_figures", ()))


def pytest_terminal_summary(terminalreporter):
    if CHECKED_FIGURES:
        terminalreporter.write_line(f"legibility checked on {len(CHECKED_FIGURES)} figures: "
                                    + ", ".join(sorted(CHECKED_FIGURES)))


@pytest.fixture(autouse=True, scope="session")
def check_every_saved_figure():
    """Every figure saved during the run is checked for legibility (``tests/figure_check.py``).

    Set up before any other fixture, so figures saved by module fixtures are checked too; the
    check runs after the save, on the figure as drawn.
    """
    from matplotlib.figure import Figure

    from figure_check import legibility_problems

    save = Figure.savefig

    def checked_savefig(fig, fname, *args, **kwargs):
        out = save(fig, fname, *args, **kwargs)
        name = str(getattr(fname, "name", fname)).rsplit("/", 1)[-1]
        name = re.sub(r"^\.(.+?\.\w+)\..*\.tmp$", r"\1", name)
        CHECKED_FIGURES.add(name)
        FIGURE_PROBLEMS.extend(legibility_problems(fig, name))
        return out

    Figure.savefig = checked_savefig
    yield
    Figure.savefig = save


@pytest.fixture(autouse=True)
def legible_figures():
    """A test fails when a figure saved during it (or by its module's fixtures) is hard to read."""
    yield
    found = list(FIGURE_PROBLEMS)
    FIGURE_PROBLEMS.clear()
    assert not found, "illegible figures:\n" + "\n".join(found)
