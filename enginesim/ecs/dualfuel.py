"""Diesel/gas transfer on dual-fuel engines: a ramped share of the fuel energy moved to gas,
pilot injection on while any gas is admitted, and the gas valve window from the gas energy.

Energies are in kg of diesel per cylinder and cycle (diesel equivalent), so the governor's
fuel command means the same on either fuel.
"""
from __future__ import annotations

import jax.numpy as jnp

DIESEL, GAS, TO_GAS, TO_DIESEL = 0, 1, 2, 3
FUEL_MODE_NAMES = {DIESEL: "diesel", GAS: "gas", TO_GAS: "transfer_to_gas", TO_DIESEL: "transfer_to_diesel"}


def gas_wanted(ordered, blocked, running, fuel_cmd, min_load):
    """(supply, want): the gas valve unit is on while gas is ordered, not blocked by a
    trip and the engine runs (it pressurises ahead of the transfer); gas is wanted only
    above the minimum load, below which the pilot would be too large a share and
    combustion unstable (estimate)."""
    supply = ordered & ~blocked & running
    return supply, supply & (fuel_cmd >= min_load)


def transfer(share, want, ready, trip, rate, period):
    """The transfer ramp (0 diesel .. 1 gas): up at `rate` (1 / transfer time) while gas is
    wanted and ready (gas at pressure, pilot rail up), and once begun also through a short
    pressure sag above the trip level; down at the same rate when gas is no longer wanted;
    to 0 at once on a trip, which the ramp down would take far too long for."""
    up = want & (ready | (share > 0.0))
    share = jnp.clip(share + jnp.where(up, rate, -rate) * period, 0.0, 1.0)
    return jnp.where(trip, 0.0, share)


def gas_fault(share, gas_p_bar, gas_valid, trip_bar, pilot_ok):
    """While gas is admitted: the supply pressure below the trip level or its sensor lost,
    or the pilot rail down (nothing would ignite the gas)."""
    return (share > 0.0) & ((gas_p_bar < trip_bar) | ~gas_valid | ~pilot_ok)


def fuel_split(total, share, pilot):
    """(main, pilot, gas) diesel-equivalent kg from the governor's total: the pilot takes
    its fixed amount while any gas is admitted, the ramp splits the rest."""
    pilot = jnp.where(share > 0.0, jnp.minimum(pilot, total), 0.0)
    rest = total - pilot
    return (1.0 - share) * rest, pilot, share * rest


def gav_window_deg(gas, rated, nominal_deg, nominal_bar, gas_p_bar, speed_rel, max_deg):
    """Gas valve open angle for `gas` (diesel-equivalent kg per cycle): the admitted mass
    goes with open time and supply pressure (choked against the cylinder's compression
    pressure), scaled from the engine file's nominal window, which carries the rated
    energy at the nominal pressure and rated speed; open time is angle over speed."""
    p = jnp.maximum(gas_p_bar, 1.0)
    return jnp.clip(nominal_deg * gas / rated * nominal_bar / p * speed_rel, 0.0, max_deg)


def fuel_mode(share, want):
    """The fuel mode reported: diesel, gas, or transferring either way."""
    return jnp.where(want, jnp.where(share >= 1.0, GAS, TO_GAS),
                     jnp.where(share > 0.0, TO_DIESEL, DIESEL)).astype(jnp.int32)
