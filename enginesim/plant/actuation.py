"""Stage 1, actuation: angle-referenced commands become valve states for this step.

An event that falls between two steps acts for the matching fraction of the step, so a
command's effect follows its angles exactly instead of jumping with the time grid.
"""
from __future__ import annotations

import jax.numpy as jnp

from .._pytree import pytree_dataclass
from . import fault_table as flt
from .fastmath import TWO_PI, take, wrap
from .fault_table import FaultRow
from .inputs import PlantInputs
from .params import PlantParams


def window_overlap(start, end, a0, a1):
    """Measure (rad) of the swept interval [a0, a1] (0 <= a1 - a0 < 2 pi: a step turns the
    crank far less) that lies inside the periodic window [start, end) modulo 2 pi.
    Broadcasts."""
    width = wrap(end - start)
    u0 = wrap(a0 - start)                  # the swept interval from the window's start: [u0, u1]
    u1 = u0 + (a1 - a0)                    # in [0, 4 pi)
    # measure of the window in [0, u]: once around at most
    wrapped = width + jnp.minimum(u1 - TWO_PI, width)
    return jnp.where(u1 >= TWO_PI, wrapped, jnp.minimum(u1, width)) - jnp.minimum(u0, width)


def in_window(start, end, a):
    return wrap(a - start) < wrap(end - start)


def active_fraction(start, end, a0, dphi):
    """Fraction of this step a window command is active; at standstill, whether a0 is inside."""
    moving = dphi > 1e-9
    frac = window_overlap(start, end, a0, a0 + dphi) / jnp.where(moving, dphi, 1.0)
    return jnp.where(moving, frac, in_window(start, end, a0).astype(a0.dtype))


def rate_limited_valve(pos0, f_open, up, down, top, opening_edge):
    """A valve that travels at `up` while commanded open and `down` while closed, each for
    its part of the step, in the order the command edges come (closed part first in a step
    where the command opens). Positions in [0, top]."""
    clip = lambda x: jnp.clip(x, 0.0, top)
    up, down = f_open * up, (1.0 - f_open) * down
    return jnp.where(opening_edge, clip(clip(pos0 - down) + up), clip(clip(pos0 + up) - down))


def window_command(start, end, local0, dphi, enable):
    """(fraction of the step commanded open, whether the command opens during the step)."""
    f = enable * active_fraction(start, end, local0, dphi)
    return f, (f > 0.0) & ~(in_window(start, end, local0) & (enable > 0.0))


def _group(params: PlantParams, name: str, x):
    """Slice actuator-channel array x (N_act,) to one group's channels."""
    for g, off, n in params.act_layout:
        if g == name:
            return x[off:off + n]
    raise KeyError(name)


@pytree_dataclass
class Actuation:
    """Valve and solenoid states for one step. C cylinders, I/Q main/pilot injectors,
    P pumps, N_act actuator channels, K CCMs."""
    ccm_alive: jnp.ndarray     # (K,) bool
    inj_ok: jnp.ndarray        # (C, I) bool, output powered and intact
    inj_stuck: jnp.ndarray     # (C, I) bool
    inj_stuck_value: jnp.ndarray
    pil_ok: jnp.ndarray        # (C, Q)
    pil_stuck: jnp.ndarray
    pil_stuck_value: jnp.ndarray
    lift0: jnp.ndarray         # (C,) exhaust valve lift at the start and end of the step (m)
    lift1: jnp.ndarray
    gav0: jnp.ndarray          # (C,) gas admission valve position 0..1, start and end
    gav1: jnp.ndarray
    sa_open: jnp.ndarray       # (C,) fraction of the step the start-air valve is open
    lube: jnp.ndarray          # (C,) fraction of the step the lubrication valve is open
    fcv_pct: jnp.ndarray       # (P,) effective FCV position; 0 for a failed pump
    pilot_fcv_pct: jnp.ndarray
    diag: jnp.ndarray          # (N_act,) 0 ok, 1 open circuit, 2 short circuit
    gas_tripped: jnp.ndarray   # bool
    load_mult: jnp.ndarray


def actuate(params: PlantParams, inputs: PlantInputs, faults: FaultRow, local0, dphi,
            lift0, gav0) -> Actuation:
    """The HIL I/O boundary: commands and the step's faults become actuator states. local0
    (C,) local crank angle at the start of the step, dphi its advance (rad)."""
    dead_ccm, _ = faults.active(flt.CCM_DROPOUT)
    alive_ccm = ~dead_ccm
    stuck, stuck_v = faults.active(flt.ACT_STUCK)
    open_c, _ = faults.active(flt.ACT_OPEN_CIRCUIT)
    short_c, _ = faults.active(flt.ACT_SHORT_CIRCUIT)
    intact = ~(open_c | short_c)
    diag = jnp.where(open_c, 1.0, jnp.where(short_c, 2.0, 0.0)).astype(stuck_v.dtype)
    cyl_alive = take(alive_ccm, params.cylinder_ccm)                                  # (C,)
    c = params.n_cyl

    def per_cyl(name, n_per):
        shape = (c, n_per)
        ok = cyl_alive[:, None] & _group(params, name, intact).reshape(shape)
        return ok, _group(params, name, stuck).reshape(shape), _group(params, name, stuck_v).reshape(shape)

    inj_ok, inj_st, inj_sv = per_cyl("injector", params.n_inj)
    pil_ok, pil_st, pil_sv = per_cyl("pilot", params.n_pilot)

    def valve(name, start, end, enable, pos0, up, down, top):
        ok = cyl_alive & _group(params, name, intact)
        f, opening = window_command(start, end, local0, dphi, enable * ok)
        pos1 = rate_limited_valve(pos0, f, params.dt_s * up, params.dt_s * down, top, opening)
        st, sv = _group(params, name, stuck), _group(params, name, stuck_v)
        return jnp.where(st, sv * top, pos1), jnp.where(st, sv * top, pos0)

    lift1, lift0 = valve("exhaust_valve", inputs.evo, inputs.evc, 1.0, lift0,
                         params.ev_open_rate, params.ev_close_rate, params.ev_max_lift)
    if params.gas is not None:
        gav1, gav0 = valve("gas_valve", inputs.gav_open, inputs.gav_close, inputs.gav_enable, gav0,
                           params.gas.open_rate, params.gas.close_rate, 1.0)
    else:
        gav1 = gav0

    def window(name, start, end, enable):
        ok = cyl_alive & _group(params, name, intact)
        f, _ = window_command(start, end, local0, dphi, enable * ok)
        return jnp.where(_group(params, name, stuck), _group(params, name, stuck_v), f)

    sa_f = window("start_air", inputs.sa_open, inputs.sa_close, inputs.sa_enable)
    lube_f = window("lube", inputs.lube_open, inputs.lube_close, inputs.lube_enable)
    # FCV: a dead CCM or a broken wire leaves the valve closed (no delivery); stuck holds it.
    fcv_ok = take(alive_ccm, params.pump_ccm) & _group(params, "fcv", intact)
    failed, _ = faults.active(flt.PUMP_FAILURE)
    fcv = jnp.where(fcv_ok, inputs.fcv_pct, 0.0)
    fcv = jnp.where(_group(params, "fcv", stuck), 100.0 * _group(params, "fcv", stuck_v), fcv)
    fcv = jnp.where(failed, 0.0, fcv)
    if params.pilot_rail is not None:
        pfcv = jnp.where(_group(params, "pilot_fcv", intact)[0], inputs.pilot_fcv_pct, 0.0)
        pfcv = jnp.where(_group(params, "pilot_fcv", stuck)[0],
                         100.0 * _group(params, "pilot_fcv", stuck_v)[0], pfcv)
    else:
        pfcv = inputs.pilot_fcv_pct
    tripped, _ = faults.active(flt.GAS_TRIP)
    scaled, mult = faults.active(flt.LOAD_SCALE)
    return Actuation(
        ccm_alive=alive_ccm, inj_ok=inj_ok, inj_stuck=inj_st, inj_stuck_value=inj_sv,
        pil_ok=pil_ok, pil_stuck=pil_st, pil_stuck_value=pil_sv, lift0=lift0, lift1=lift1,
        gav0=gav0, gav1=gav1, sa_open=sa_f, lube=lube_f, fcv_pct=fcv, pilot_fcv_pct=pfcv,
        diag=diag, gas_tripped=tripped[0], load_mult=jnp.where(scaled[0], mult[0], 1.0))
