"""The engine control system side: the Controller protocol (`docs/controllers.md`) and the
reference ECS, the stand-in for the engine control software under test."""
from typing import Any, Protocol

from .reference import ECSSettings, ReferenceECS


class Controller(Protocol):
    """The ECS under test, as the driver calls it. Every array has a leading batch axis.

    - `init(engine, batch_size) -> state`: the controller's state for a batch (any pytree
      in fused mode; anything in host mode).
    - `step(state, sensors, t_s) -> (state, commands)`, once per ECS period: `sensors` is
      the dict of what the controller reads (`enginesim interface ENGINE`), `t_s` the
      period's end; `commands` a `plant.PlantInputs`, or a dict of its fields or of flat
      interface names (`inj_dur_3_1`), the rest from the engine file's nominal frame.

    Optional:
    - `fusable = True`: `step` is pure JAX, so campaigns fuse it into the plant scan
      (mode auto); without it campaigns run it in host mode, on NumPy arrays.
    - `status(state) -> dict` with `mode` (B,) int codes and `alarms` (B, A) bools, named by
      `mode_names` {code: name}, `alarm_names` (A names) and `fuel_mode_names`; its other
      entries (B,) are recorded as timeseries signals. The events come from these.
    - `errors(state) -> {row: message}` (host mode): scenarios the controller cannot go on
      with (an FMU instance that returned Error); each stops there as an `error`.
    - `close(state)`: called once the run is over (free instances, end processes).
    """

    def init(self, engine, batch_size: int) -> Any: ...

    def step(self, state, sensors, t_s): ...


__all__ = ["Controller", "ECSSettings", "ReferenceECS"]
