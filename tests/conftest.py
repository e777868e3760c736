import os
import shutil
import tempfile

import jax
import jax.numpy as jnp
import pytest
from hypothesis import settings
from hypothesis.database import DirectoryBasedExampleDatabase

import enginesim as es
from enginesim import plant
from enginesim.execution.devices import configure_cpu_devices, enable_compilation_cache

# the tests call the plant's stages and steps directly, outside the package's public
# functions (which switch JAX's 64-bit mode on for their own calls, `enginesim.jaxmode`),
# in float64 too: on for the whole test process (test_jaxmode checks a fresh process)
jax.config.update("jax_enable_x64", True)
configure_cpu_devices()          # one CPU device per core, as the package's first call sets

# ENGINESIM_HYPOTHESIS_PROFILE: ci (default; a few dozen examples) or nightly (hundreds);
# ENGINESIM_HYPOTHESIS_DB: where failing examples are kept between runs (CI can cache it).
# deadline off: the first example of a shape compiles (seconds).
_db = os.environ.get("ENGINESIM_HYPOTHESIS_DB")
_db = {"database": DirectoryBasedExampleDatabase(_db)} if _db else {}
# ci is derandomized: the same examples on every run, so a red CI is the code's doing;
# nightly explores new ones each night (and keeps what fails in the database)
settings.register_profile("ci", max_examples=40, deadline=None, derandomize=True, **_db)
settings.register_profile("nightly", max_examples=400, deadline=None, **_db)
PROFILE = os.environ.get("ENGINESIM_HYPOTHESIS_PROFILE", "ci")
settings.load_profile(PROFILE)


def pytest_configure(config):
    """One persistent compilation cache for the whole session, not the user's ~/.cache: made
    by the first process (xdist's controller, before it starts the workers, which inherit
    ENGINESIM_CACHE_DIR) and used from the start by every test process and every CLI
    subprocess the tests start. Half of the suite's time was XLA compiling, much of it the
    same programs again in the other worker and after each module's cache clear (below)."""
    if "ENGINESIM_TEST_CACHE_OWNER" not in os.environ:
        os.environ["ENGINESIM_TEST_CACHE_OWNER"] = str(os.getpid())
        os.environ["ENGINESIM_CACHE_DIR"] = tempfile.mkdtemp(prefix="enginesim-test-xla-")
    enable_compilation_cache()


def pytest_unconfigure(config):
    if os.environ.get("ENGINESIM_TEST_CACHE_OWNER") == str(os.getpid()):
        shutil.rmtree(os.environ["ENGINESIM_CACHE_DIR"], ignore_errors=True)


@pytest.fixture(scope="module", autouse=True)
def release_compiled_programs():
    """After each test module, JAX's in-memory caches are cleared. Every compiled program
    keeps about three memory mappings (its code); the whole suite in one process compiled
    enough of them to reach vm.max_map_count (65530), and XLA then segfaulted in the next
    compile (CI exit 139 in test_simulate, 20k+ mappings at a quarter of the suite).
    Recompiles after a clear load from the session's persistent cache (pytest_configure)."""
    yield
    jax.clear_caches()


@pytest.fixture(scope="session")
def x62():
    return es.load_engine("x62df")


@pytest.fixture(scope="session")
def x92():
    return es.load_engine("x92")


@pytest.fixture(scope="session")
def params32(x62):
    return plant.make_params(x62, dtype=jnp.float32)


@pytest.fixture(scope="session")
def params64(x62):
    return plant.make_params(x62, dtype=jnp.float64)


_STEADY = {}


@pytest.fixture(scope="session")
def steady():
    """steady(engine_name, mode) -> demo.SteadyState, computed once per session."""
    from enginesim.sim.demo import steady_state

    def get(name, mode="diesel"):
        if (name, mode) not in _STEADY:
            _STEADY[name, mode] = steady_state(es.load_engine(name), seconds=40.0, mode=mode)
        return _STEADY[name, mode]
    return get
