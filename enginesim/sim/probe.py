"""What a run will record and report, found without running it: the signal and event
names, and a controller tried once on engines at rest."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import plant
from ..catalog import load_engine
from .commands import CommandFrame
from ..ecs import ReferenceECS
from ..ecs.protocol import check_protocol, is_fusable
from .period import output_shapes
from .records import CYCLE_VALUES, command_frame, plant_frame
from .results import column_names, timeseries_columns
from .schema import RAILS
from .scenario import Scenario, make_batch
from ..spec import EngineSpec
from .calls import TRACER_ERRORS, close, not_pure, status_of, stepped


def signal_names(engine, *, dt_s: float = 1e-3, ecs_period_s: float = 0.01, controller=None,
                 status: dict | None = None) -> list[str]:
    """The columns a run of `engine` records: timeseries signals (as `Results.timeseries`)
    then the per-cycle ones (`Results.cycles`); found from shapes, nothing is run.
    `status`: {name: shape without the batch axis} of the controller's status (`Probe`);
    None: traced from `controller` (a fusable one; default the reference ECS)."""
    spec = engine if isinstance(engine, EngineSpec) else load_engine(engine)
    params = plant.make_params(spec, dt_s=dt_s)
    if status is None:
        controller = controller or ReferenceECS(spec, params, ecs_period_s)
        status = {k: v.shape[1:] for k, v in
                  jax.eval_shape(lambda: status_of(controller, controller.init(spec, 1))).items()}
    state = jax.eval_shape(lambda: plant.init_state(params))
    frame = jax.eval_shape(lambda s: plant_frame(params, s), state)
    cmd = command_frame(plant.nominal_inputs(spec))
    shapes = {k: v.shape for k, v in frame.items()} | {k: np.shape(v) for k, v in cmd.items()}
    shapes |= {(f"ecs_{k}" if k == "mode" else k): tuple(v) for k, v in status.items()}
    cycles = [c for k in CYCLE_VALUES for c in column_names(k, spec.n_cyl)]
    return timeseries_columns(shapes) + cycles



def event_codes(engine, *, dt_s: float = 1e-3, ecs_period_s: float = 0.01, controller=None,
                alarm_names=None) -> list[str]:
    """The event codes a run can have: fault kinds (source scenario), `command` (rcs), the
    controller's alarms (`alarm_names`, default the controller's, the reference ECS's
    without one) and `mode` (ecs), relief valves (plant), `scenario_failed` (driver)."""
    from .faults import FAULT_TYPES
    if alarm_names is None:
        spec = engine if isinstance(engine, EngineSpec) else load_engine(engine)
        if controller is None:
            controller = ReferenceECS(spec, plant.make_params(spec, dt_s=dt_s), ecs_period_s)
        alarm_names = getattr(controller, "alarm_names", ())
    return ([t.__name__ for t in FAULT_TYPES] + ["command", "mode", *alarm_names]
            + [f"relief_valve_{r}_rail" for r in RAILS] + ["scenario_failed"])



@dataclasses.dataclass(frozen=True)
class Probe:
    """What a controller declared when it was tried once (`probe_controller`): its status
    entries' shapes (without the batch axis) and its names."""
    status: dict
    alarm_names: tuple
    mode_names: dict
    fuel_mode_names: dict

    def names(self) -> dict:
        """For a manifest: what `judge` later checks requirements against."""
        return {"status": {k: list(v) for k, v in self.status.items()}, "alarm_names": list(self.alarm_names),
                "mode_names": {str(k): v for k, v in self.mode_names.items()},
                "fuel_mode_names": {str(k): v for k, v in self.fuel_mode_names.items()}}



def example_sensors(spec: EngineSpec, params, b: int = 2) -> dict:
    """A sensors dict as a controller gets it (NumPy, b rows): an engine at rest, every
    sensor valid, no remote command yet, the bus up and every control module alive."""
    batch = make_batch(spec, params, [Scenario(name="probe", duration_s=1.0)])
    table = batch.command_table(params.dt_s.dtype)
    x, _ = output_shapes(params, batch.scen, table, batch.state)
    out = {k: np.zeros((b, *v.shape[1:]), v.dtype) for k, v in x.items()}
    out["valid"][:] = 1
    for k in out:
        if k.startswith("rcs_"):
            out[k][:] = np.nan
    out["bus_ok"][:] = 1
    out["ccm_alive"][:] = True
    return out



def probe_controller(controller, spec: EngineSpec, *, dt_s: float = 1e-3, ecs_period_s: float = 0.01,
                     dtype: str = "float32", mode: str = "host") -> Probe:
    """Try a controller once, on a batch of two engines at rest, before a run: its protocol,
    its first commands' names, shapes and kinds (ControllerError, one line), and what its
    status declares. A fusable controller in fused mode is traced, not run; any other is
    called (init, step, status, close)."""
    check_protocol(controller)
    params = plant.make_params(spec, dt_s=dt_s, dtype=dtype)
    x = example_sensors(spec, params)
    tpl = jax.tree.map(np.asarray, plant.stack([plant.nominal_inputs(spec, fcv_pct=0.0, dtype=dtype)] * 2))
    frame, load = CommandFrame.of(tpl), np.ones((2,), np.dtype(dtype))

    def once(x):
        state = controller.init(spec, 2)
        state, new = stepped(controller, state, x, ecs_period_s)
        frame.merge(jax.tree.map(jnp.asarray, tpl) if traced else tpl, new, load, xp=jnp if traced else np)
        return status_of(controller, state), state

    traced = is_fusable(controller) or mode == "fused"
    if traced:
        try:
            status, _ = jax.eval_shape(once, jax.tree.map(jnp.asarray, x))
        except TRACER_ERRORS as e:
            raise not_pure(controller, e) from None
    else:
        status, state = once(x)
        close(controller, state)
    shapes = {k: tuple(np.shape(v))[1:] for k, v in status.items()}
    return Probe(status=shapes, alarm_names=tuple(getattr(controller, "alarm_names", ())),
                 mode_names=dict(getattr(controller, "mode_names", {})),
                 fuel_mode_names=dict(getattr(controller, "fuel_mode_names", {})))
