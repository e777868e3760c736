"""Small shared helpers for the plant tests."""
import dataclasses

import numpy as np

from enginesim import plant


def replace(tree, **kw):
    return dataclasses.replace(tree, **kw)


def run(params, state, inputs, n_steps, every=1):
    return plant.rollout(params, state, inputs, n_steps, every=every)


def frozen_receivers(params):
    """Params whose receiver state does not follow the load (boundary fixed at its start)."""
    return replace(params, rec_tau=params.rec_tau * 0 + 1e12)


def internal_energy(params, records):
    return np.asarray(records.mass) * float(params.cv) * np.asarray(records.temp)
