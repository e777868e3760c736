"""Scavenge and exhaust receiver boundary conditions as functions of the lagged load."""
from __future__ import annotations

import jax.numpy as jnp

from .fastmath import interp_weights
from .params import PlantParams


def boundary(params: PlantParams, load):
    """(p_scav, T_scav, p_exh, T_exh) in Pa and K and the turbocharger speed (rpm),
    interpolated in the engine file's tables (one set of weights for all five)."""
    w = interp_weights(load, params.rec_load)
    return tuple(jnp.sum(w * fp, -1) for fp in (params.rec_p_scav, params.rec_t_scav, params.rec_p_exh,
                                                 params.rec_t_exh, params.tc_table))


def lag_load(params: PlantParams, load, indicated_power):
    """First-order lag of indicated power / rated power: the turbocharger's response."""
    return load + params.rec_alpha * (indicated_power / params.rated_power - load)
