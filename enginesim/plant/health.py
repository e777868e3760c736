"""Numerical health of a scenario: a scenario whose state goes non-finite, or whose gas
mass, temperature or rail pressure goes negative, is stopped by the driver; `diagnose`
replays its last period step by step to name the step and the pipeline stage where it
went wrong."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .envelope import explain
from .inputs import PlantInputs
from .params import PlantParams
from .scenario_arrays import ScenarioParams
from .state import PlantState
from .step import prime, step

# state fields by the pipeline stage that writes them (docs/design.md "The plant step")
STAGES = (
    ("actuation", ("ev_lift", "gav_pos")),
    ("fuel", ("rail_p", "pilot_p", "inj_elapsed", "pil_elapsed", "gas_p", "gas_quality", "heat_rate", "wiebe")),
    ("cylinders", ("mass", "temp", "burned", "diesel", "fuel_gas", "exh_comp", "heat_w")),
    ("mechanics", ("omega", "crank", "load")),
    ("feedback", ("fb_out",)),
    ("sensors", ("sensed",)),
    ("evaluation", ("cycle",)),
)
POSITIVE = ("mass", "temp")
NON_NEGATIVE = ("rail_p", "pilot_p")


def _field_ok(name, value):
    ok = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(value)
                              if jnp.issubdtype(x.dtype, jnp.floating)]))
    if name in POSITIVE:
        ok &= jnp.all(value > 0.0)
    if name in NON_NEGATIVE:
        ok &= jnp.all(value >= 0.0)
    return ok


def healthy(state: PlantState):
    """One scenario: True while every integrated quantity is finite and physical, and the
    scenario has stayed inside the physical envelope (`envelope.ratio`, the worst so far
    kept in the state). The sums propagate any NaN/inf, so a few reductions cover every
    field."""
    total = sum(jnp.sum(x) for _, fields in STAGES[:4] for f in fields for x in jax.tree.leaves(getattr(state, f)))
    return (jnp.isfinite(total) & jnp.all(jnp.isfinite(state.sensed)) & jnp.all(state.mass > 0.0)
            & jnp.all(state.temp > 0.0) & (state.rail_p >= 0.0) & (state.pilot_p >= 0.0)
            & jnp.all(state.envelope <= 1.0))


def first_bad_stage(state: PlantState) -> tuple[str, list[str]] | None:
    """The earliest pipeline stage whose outputs are not healthy, and those outputs; a
    state outside the envelope is the cylinders' ("envelope")."""
    if not bool(jnp.all(state.envelope <= 1.0)) and bool(jnp.all(jnp.isfinite(state.envelope))):
        return "cylinders", ["envelope"]
    for stage, fields in STAGES:
        bad = [f for f in fields if not bool(_field_ok(f, getattr(state, f)))]
        if bad:
            return stage, bad
    return None


_step = jax.jit(step)


def diagnose(params: PlantParams, scen: ScenarioParams, state: PlantState, inputs: PlantInputs,
             n_steps: int) -> tuple[int | None, str, str]:
    """Replay up to n_steps from a healthy state (one scenario) with the held commands;
    returns (the step number of the first unhealthy state, its stage, a detail naming the
    bad outputs and any non-finite command fields)."""
    names = [f.name for f in dataclasses.fields(inputs)]
    bad_cmd = [n for n in names if not np.all(np.isfinite(np.asarray(getattr(inputs, n))))]
    note = f"; non-finite commands: {', '.join(bad_cmd)}" if bad_cmd else ""
    state = prime(params, scen, state)
    for _ in range(n_steps):
        nxt = _step(params, scen, state, inputs)
        if not bool(healthy(nxt)):
            stage, fields = first_bad_stage(nxt) or ("unknown", [])
            if fields == ["envelope"]:
                from .kinematics import piston
                from .thermo import cylinder_pressure
                _, vol, _ = piston(params, nxt.crank - params.tdc_angle)
                what = explain(params, nxt.temp, cylinder_pressure(params.thermo, nxt, vol), nxt.envelope)
                return int(nxt.step), stage, f"outside the physical envelope: {what}{note}"
            return int(nxt.step), stage, f"bad {', '.join(fields) or 'state'}{note}"
        state = nxt
    return None, "unknown", f"not reproduced in the replay{note}"
