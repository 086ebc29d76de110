"""Test configuration: float64 on, and JAX's strict dtype promotion where a test asks for it."""
import gc

import jax
import pytest

jax.config.update("jax_enable_x64", True)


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
