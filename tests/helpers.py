"""Small shared helpers for the plant tests."""
import dataclasses

import numpy as np

from enginesim import plant


def replace(tree, **kw):
    return dataclasses.replace(tree, **kw)


def run(params, state, inputs, n_steps, every=1, scen=None, spec=None, control=None, ctrl=None):
    """(final state, records); default scenario params from `spec` (noise-free if None given)."""
    if scen is None:
        scen = plant.scenario_params(spec, params, noise_scale=0.0)
        if np.ndim(state.step) == 1:
            scen = plant.stack([scen] * state.step.shape[0])
    r = plant.rollout(params, scen, state, inputs, n_steps, every=every, control=control, ctrl=ctrl)
    return r.state, r.records


def frozen_receivers(params):
    """Params whose receiver state does not follow the load (boundary fixed at its start)."""
    return replace(params, rec_alpha=params.rec_alpha * 0)


def internal_energy(params, records):
    return np.asarray(records.mass) * float(params.cv) * np.asarray(records.temp)
