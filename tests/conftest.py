import os

import jax.numpy as jnp
import pytest
from hypothesis import settings

import enginesim as es
from enginesim import plant

settings.register_profile("ci", max_examples=40, deadline=None)
settings.register_profile("nightly", max_examples=400, deadline=None)
settings.load_profile(os.environ.get("ENGINESIM_HYPOTHESIS_PROFILE", "ci"))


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
