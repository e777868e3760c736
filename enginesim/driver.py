"""`es.simulate`: scenarios against a controller, fused mode (the controller traced into
the plant scan). One compiled chunk of records; a Python loop of chunks, so memory and
compile time do not grow with the horizon.

Per ECS period: the sensors and the remote-control commands that arrive over the bus go
to `controller.step`, whose commands the plant holds for `ecs_period_s / dt_s` steps.
Not yet here (issue 4): host mode, device sharding, crank-angle resolved windows, events,
NaN isolation, writing results.
"""
from __future__ import annotations

import dataclasses
import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax import lax

from . import plant
from .catalog import load_engine
from .ecs import ReferenceECS
from .plant.kinematics import piston
from .plant.mechanics import induced_torque
from .plant.params import BAR, RPM
from .plant.receivers import boundary
from .scenario import COMMAND_FIELDS, ScenarioError, make_batch
from .spec import EngineSpec


def _rcs(table: dict, t):
    """The remote-control state at time t for one scenario: for each field the latest value
    commanded at or before t (NaN if none); bus_ok 0 inside a bus-loss window."""
    rows = table["t_s"] <= t
    out = {}
    for k in COMMAND_FIELDS:
        v = table[k]
        m = rows & ~jnp.isnan(v)
        i = jnp.max(jnp.where(m, jnp.arange(v.shape[0]), -1))
        out[f"rcs_{k}"] = jnp.where(i >= 0, v[jnp.clip(i, 0)], jnp.nan)
    soi = table["soi_offsets_deg"]
    m = rows & ~jnp.any(jnp.isnan(soi), axis=-1)
    i = jnp.max(jnp.where(m, jnp.arange(soi.shape[0]), -1))
    out["rcs_soi_offsets_deg"] = jnp.where(i >= 0, soi[jnp.clip(i, 0)], jnp.nan)
    w = table["bus_loss"]
    out["bus_ok"] = jnp.where(jnp.any((t >= w[:, 0]) & (t < w[:, 1])), 0.0, 1.0)
    return out


def _ccm_alive(params, scen, t):
    """(K,) the control modules the ECS still hears from (it is made of them)."""
    dead, _ = plant.faults.active(scen.faults, t, plant.faults.CCM_DROPOUT, params.n_ccm)
    return ~dead


def sensors_of(state: plant.PlantState) -> dict:
    """What the controller reads from the plant (one scenario)."""
    c = state.cycle
    return {"values": state.sensed, "valid": state.valid, "diag": state.diag,
            "pmax_bar": c.last_pmax / BAR, "pmax_deg": jnp.degrees(c.last_pmax_angle),
            "imep_bar": c.last_imep / BAR, "cycles": c.cycles}


def frame(params: plant.PlantParams, s: plant.PlantState, inputs: plant.PlantInputs, fuel_cmd) -> dict:
    """One recorded sample (one scenario): the DESIGN.md signals and the per-cycle values."""
    _, vol, g = piston(params, s.crank - params.tdc_angle)
    p = s.mass * params.gas_r * s.temp / vol
    p_scav, _, p_exh, _ = boundary(params, s.load)
    fb = s.fb_out
    sl = plant.feedback.channel_slices(params.n_cyl)
    return {
        "speed_rpm": s.omega / RPM, "crank_deg": jnp.degrees(s.crank), "rail_p_bar": s.rail_p / BAR,
        "pilot_rail_p_bar": s.pilot_p / BAR, "scav_p_bar": fb[sl["scav"]][0], "exh_rec_p_bar": fb[sl["exh_rec"]][0],
        "tc_speed_rpm": fb[sl["tc_speed"]][0], "servo_oil_p_bar": fb[sl["servo_oil"]][0],
        "torque_ind_knm": induced_torque(params, p, p_scav, g) / 1e3, "fuel_cmd_pct": 100.0 * fuel_cmd,
        "fcv_pct": inputs.fcv_pct, "p_cyl_bar": p / BAR, "ev_pos_pct": fb[sl["ev_pos"]],
        "inj_ms": inputs.inj_dur[:, 0] * 1e3,
        "cycle_count": s.cycle.cycles, "pmax_bar": s.cycle.last_pmax / BAR,
        "pmax_deg": jnp.degrees(s.cycle.last_pmax_angle), "imep_bar": s.cycle.last_imep / BAR,
    }


@partial(jax.jit, static_argnames=("controller", "n_records", "per_record", "n_ecs"))
def _fused_chunk(params, scen, table, load_scale, carry, controller, n_records, per_record, n_ecs):
    step_b = jax.vmap(lambda sc, s, i: plant.step(params, sc, s, i))

    def ecs_period(carry, _):
        # the plant runs the held commands for one ECS period, then the ECS reads the
        # sensors at the end of it and sets the commands for the next
        state, ctrl, cmd = carry
        state, _ = lax.scan(lambda s, _: (step_b(scen, s, cmd), None), state, None, length=n_ecs)
        t = state.step[0].astype(params.dt_s.dtype) * params.dt_s
        x = jax.vmap(lambda s, sc, tb: {**sensors_of(s), **_rcs(tb, t), "ccm_alive": _ccm_alive(params, sc, t)})(
            state, scen, table)
        ctrl, cmd = controller.step(ctrl, x, t)
        cmd = dataclasses.replace(cmd, load_scale=load_scale, hold_speed=jnp.zeros_like(load_scale))
        return (state, ctrl, cmd), None

    def record(carry, _):
        carry, _ = lax.scan(ecs_period, carry, None, length=per_record)
        state, ctrl, cmd = carry
        return carry, jax.vmap(lambda s, i, f: frame(params, s, i, f))(state, cmd, ctrl.fuel_cmd)

    return lax.scan(record, carry, None, length=n_records)


class Results:
    """Decimated records of a batch: `timeseries()`, `cycles()`, `scenarios()`."""

    def __init__(self, spec: EngineSpec, batch, t_s: np.ndarray, records: dict, dt_s: float):
        self.spec, self.batch, self.t_s, self.records, self.dt_s = spec, batch, t_s, records, dt_s

    @property
    def names(self):
        return self.batch.names

    def scenarios(self) -> pd.DataFrame:
        s = self.batch.scenarios
        return pd.DataFrame({"scenario": [x.name for x in s], "duration_s": [x.duration_s for x in s],
                             "crank_deg": [x.initial.crank_deg for x in s],
                             "speed_rpm": [x.initial.speed_rpm for x in s], "seed": [x.seed for x in s],
                             "n_faults": [len(x.faults) for x in s]})

    def _columns(self, keys):
        """(B, T) arrays by column name; per-cylinder/pump signals split to `<name>_<i>`."""
        cols = {}
        for k in keys:
            v = self.records[k]
            if v.ndim == 2:
                cols[k] = v
            else:
                cols.update({f"{k}_{j + 1}": v[:, :, j] for j in range(v.shape[2])})
        return cols

    def timeseries(self) -> pd.DataFrame:
        """scenario, t_s, one column per signal (per cylinder/pump: `<name>_<i>`), each
        scenario up to its own duration."""
        keys = [k for k in self.records if k not in ("cycle_count", "pmax_bar", "pmax_deg", "imep_bar")]
        cols = self._columns(keys)
        frames = []
        for b, name in enumerate(self.names):
            keep = self.t_s <= self.batch.duration_s[b] + 1e-9
            frames.append(pd.DataFrame({"scenario": name, "t_s": self.t_s[keep],
                                        **{k: v[b, keep] for k, v in cols.items()}}))
        return pd.concat(frames, ignore_index=True)

    def cycles(self) -> pd.DataFrame:
        """Per scenario and revolution (as the ECS's signal processor reports them, sampled
        at the record rate): pmax_bar_<i>, pmax_deg_<i>, imep_bar_<i>."""
        count = self.records["cycle_count"].min(axis=2)            # completed by every cylinder
        rows = []
        for b, name in enumerate(self.names):
            change = np.flatnonzero(np.diff(count[b]) > 0) + 1
            for r in change:
                if self.t_s[r] > self.batch.duration_s[b] + 1e-9 or count[b, r] < 1:
                    continue
                row = {"scenario": name, "cycle": int(count[b, r]), "t_s": float(self.t_s[r])}
                for k in ("pmax_bar", "pmax_deg", "imep_bar"):
                    for j, v in enumerate(self.records[k][b, r]):
                        row[f"{k}_{j + 1}"] = float(v)
                rows.append(row)
        return pd.DataFrame(rows)


def simulate(engine, scenarios, *, controller=None, dt_s: float = 1e-3, ecs_period_s: float = 0.01,
             record_hz: float = 100.0, mode: str = "fused", devices=None, progress=None,
             dtype="float32", chunk_s: float = 10.0) -> Results:
    """Run scenarios against a controller (default: the reference ECS). Fused mode only
    so far; see the module docstring for what is still missing."""
    spec = engine if isinstance(engine, EngineSpec) else load_engine(engine)
    if mode != "fused":
        raise ScenarioError(f"mode: only 'fused' is implemented so far, got {mode!r}")
    n_ecs = round(ecs_period_s / dt_s)
    if n_ecs < 1 or not math.isclose(n_ecs * dt_s, ecs_period_s, rel_tol=1e-9):
        raise ScenarioError(f"ecs_period_s: must be a whole number of plant steps ({dt_s} s), got {ecs_period_s}")
    per_record = max(1, round(1.0 / (record_hz * ecs_period_s)))
    params = plant.make_params(spec, dt_s=dt_s, dtype=dtype)
    batch = make_batch(spec, params, scenarios)
    controller = controller or ReferenceECS(spec, params, ecs_period_s)
    b = len(batch.names)
    rec_dt = per_record * n_ecs * dt_s
    n_total = int(math.ceil(float(batch.duration_s.max()) / rec_dt - 1e-9))
    n_chunk = max(1, min(n_total, int(round(chunk_s / rec_dt))))
    table = {"t_s": batch.commands.t_s, **batch.commands.values,
             "soi_offsets_deg": batch.commands.soi_offsets_deg, "bus_loss": batch.bus_loss}
    table = jax.tree.map(lambda a: jnp.asarray(a, params.dt_s.dtype), table)
    load = jnp.asarray(batch.load_scale)
    inputs = plant.stack([plant.nominal_inputs(spec, fcv_pct=0.0, dtype=dtype)] * b)
    inputs = dataclasses.replace(inputs, load_scale=load)
    carry = (batch.state, controller.init(spec, b), inputs)
    pieces, done = [], 0
    while done < n_total:
        carry, rec = _fused_chunk(params, batch.scen, table, load, carry, controller=controller,
                                  n_records=n_chunk, per_record=per_record, n_ecs=n_ecs)
        pieces.append(jax.tree.map(np.asarray, rec))
        done += n_chunk
        if progress is not None:
            progress(min(done, n_total) / n_total)
    # the scan stacks time first: (T, B, ...) -> (B, T, ...)
    records = {k: np.swapaxes(np.concatenate([p[k] for p in pieces], axis=0)[:n_total], 0, 1) for k in pieces[0]}
    t_s = (np.arange(n_total) + 1) * rec_dt
    return Results(spec, batch, t_s, records, dt_s)
