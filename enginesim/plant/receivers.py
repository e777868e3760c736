"""Scavenge and exhaust receiver boundary conditions as functions of the lagged load."""
from __future__ import annotations

import jax.numpy as jnp

from .params import PlantParams


def boundary(params: PlantParams, load):
    """(p_scav, T_scav, p_exh, T_exh) in Pa and K, interpolated in the engine file's tables."""
    x = params.rec_load
    return (jnp.interp(load, x, params.rec_p_scav), jnp.interp(load, x, params.rec_t_scav),
            jnp.interp(load, x, params.rec_p_exh), jnp.interp(load, x, params.rec_t_exh))


def lag_load(params: PlantParams, load, indicated_power):
    """First-order lag of indicated power / rated power: the turbocharger's response."""
    return load + params.rec_alpha * (indicated_power / params.rated_power - load)
