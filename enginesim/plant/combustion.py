"""Stage 2b, combustion: how much of the fuel the heat release law asks for burns in this
step (docs/physics.md "Combustion limited by physics"). The paper's law (sec. "Fuel
Injection": a rectangular rate through a PT1 per source) gives the demand; fuel burns
only where ignition is possible (the cylinder closed and above the fuel's ignition
temperature; gas stays pilot-ignited: its demand starts with the pilot), only as far as
the fuel is there and only with the air present. What cannot burn stays unburnt in the
cylinder and leaves with the exhaust. Shapes (C,) per cylinder."""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .._pytree import pytree_dataclass
from .params import PlantParams, WiebeParams

CLOSED_LIFT_M = 0.5e-3    # an exhaust valve lifted less than this counts as shut (leakage)


class Burn(NamedTuple):
    """kg burned in the step: main, pilot (diesel) and gas, each (C,); and the air they
    consumed (C,)."""
    main: jnp.ndarray
    pilot: jnp.ndarray
    gas: jnp.ndarray
    air: jnp.ndarray


@pytree_dataclass
class WiebeState:
    """The diesel's Wiebe burns in progress, (C, 2) each (main, pilot): kg injected since
    the burn's start, kg the law has released of it, rad turned since the start, and kg
    injected in the last step (a burn starts where an injection starts)."""
    fuel: jnp.ndarray
    released: jnp.ndarray
    angle: jnp.ndarray
    last: jnp.ndarray


def wiebe_fraction(wp: WiebeParams, angle, omega):
    """x = 1 - exp(-a u^(m+1)), u = (angle - omega delay) / duration, 0 before ignition."""
    u = jnp.maximum(angle - omega * wp.delay, 0.0) / wp.duration
    return 1.0 - jnp.exp(-wp.a * u ** wp.m1)


def wiebe_demand(wp: WiebeParams, ws: WiebeState, fuel_kg, omega, dphi):
    """The Wiebe law's demand in the step (C, 2) kg and the new WiebeState. A burn starts
    where an injection starts (fuel now, none in the last step), taking over what the last
    burn has not yet released; the fuel injected since burns along `wiebe_fraction` of the
    crank angle turned. Once the curve has run out (x = 1 in the dtype) the burn's account
    is cleared, so an injector stuck open releases its fuel as it comes, without ever
    growing sums."""
    start = (fuel_kg > 0.0) & (ws.last <= 0.0)
    fuel = jnp.where(start, ws.fuel - ws.released, ws.fuel) + fuel_kg
    released = jnp.where(start, 0.0, ws.released)
    angle = jnp.where(start, 0.0, ws.angle) + dphi
    x = wiebe_fraction(wp, angle, omega)
    demand = jnp.maximum(fuel * x - released, 0.0)
    spent = x >= 1.0
    return demand, WiebeState(fuel=jnp.where(spent, 0.0, fuel), released=jnp.where(spent, 0.0, released + demand),
                              angle=angle, last=fuel_kg)


def wiebe_resume(wp: WiebeParams, fuel, unburnt, omega):
    """(fuel, released, angle, last) of a running start's burn, numpy float64 like `fuel` (kg
    injected in the cycle) and `unburnt` (kg of it still to burn): the angle where the law
    has released fuel - unburnt. Where nothing is left to burn: all zero (no burn)."""
    fuel = np.asarray(fuel, np.float64)
    left = np.asarray(unburnt, np.float64) > 0.0
    x = np.clip(1.0 - np.asarray(unburnt, np.float64) / np.where(left, fuel, 1.0), 0.0, 1.0 - 1e-12)
    u = (-np.log1p(-x) / float(wp.a)) ** (1.0 / float(wp.m1))
    angle = u * float(wp.duration) + omega * float(wp.delay)
    return (np.where(left, fuel, 0.0), np.where(left, fuel * x, 0.0), np.where(left, angle, 0.0),
            np.zeros_like(fuel))


def closed(params: PlantParams, x, lift):
    """Cylinders sealed: scavenge ports covered (piston travel x short of the ports) and
    the exhaust valve on its seat (within CLOSED_LIFT_M)."""
    return (x <= params.port_x_open) & (lift < CLOSED_LIFT_M)


def burn(params: PlantParams, demand, air, diesel, fuel_gas, temp, sealed) -> Burn:
    """demand (C, 3) kg the heat release law would burn in the step (main, pilot, gas);
    air, diesel, fuel_gas: kg of each in the cylinder (C,); temp (C,) K; sealed (C,) bool.

    Diesel burns above its ignition temperature, gas above its own (the pilot flame's
    floor) and only while its premixed charge is leaner than its rich flammability limit
    (a flame does not propagate through a richer one); the burn of both is scaled down
    together where their stoichiometric air needs more than the air there, so no burn
    ever goes beyond lambda = 1."""
    cb = params.comb
    d_main, d_pil, d_gas = demand[:, 0], demand[:, 1], demand[:, 2]
    d_diesel = d_main + d_pil
    ok_d = sealed & (temp >= cb.ignition_t[0])
    ok_g = sealed & (temp >= cb.ignition_t[1]) & (air >= cb.gas_rich_lambda * cb.afr[1] * fuel_gas)
    b_d = jnp.where(ok_d, jnp.minimum(d_diesel, diesel), 0.0)
    b_g = jnp.where(ok_g, jnp.minimum(d_gas, fuel_gas), 0.0)
    need = cb.afr[0] * b_d + cb.afr[1] * b_g
    scale = jnp.where(need > air, air / jnp.where(need > 0.0, need, 1.0), 1.0)
    b_d, b_g = b_d * scale, b_g * scale
    share = jnp.where(d_diesel > 0.0, d_main / jnp.where(d_diesel > 0.0, d_diesel, 1.0), 1.0)
    return Burn(main=b_d * share, pilot=b_d * (1.0 - share), gas=b_g,
                air=cb.afr[0] * b_d + cb.afr[1] * b_g)


def converted(params: PlantParams, masses, injected, b: Burn):
    """The species masses (SPECIES order, each (C,)) after the step's injection (kg of
    diesel) and burn: fuel and its stoichiometric air become burned gas. The step takes
    its flows' and its heat capacity's composition from these (`cylinders.Charge`): an
    outflow then never takes air or fuel the burn has used."""
    cb = params.comb
    air, burned, diesel, fuel_gas = masses
    b_d = b.main + b.pilot
    return (jnp.maximum(air - b.air, 0.0), burned + (1.0 + cb.afr[0]) * b_d + (1.0 + cb.afr[1]) * b.gas,
            diesel + injected - b_d, fuel_gas - b.gas)
