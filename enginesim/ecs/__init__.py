"""The engine control system side: the Controller protocol (DESIGN.md "The controller")
and the reference ECS, the stand-in for the engine control software under test."""
from typing import Any, Protocol

from .reference import ECSSettings, ReferenceECS


class Controller(Protocol):
    """init(engine, batch_size) -> state; step(state, sensors, t_s) -> (state, commands).
    `sensors` and `commands` are pytrees of arrays with a leading batch axis; commands are
    `plant.PlantInputs`. Fused mode traces `step` into the plant scan (pure JAX); on several
    devices each runs `step` on its own block of rows (per-scenario data goes in the state).
    Optional, for host mode: `step_packed(state, sensors, t_s, io) -> (state, commands)`
    with the sensors as one (B, N) NumPy array laid out by `io.sensors` and the commands as
    one (B, M) array laid out by `io.commands` (`packing.PackedIO`: a full `PlantInputs`
    frame; the driver sets its load columns), the way a wrapper of compiled ECS code takes
    flat value vectors; host mode then calls it instead of `step`."""

    def init(self, engine, batch_size: int) -> Any: ...

    def step(self, state, sensors, t_s): ...


__all__ = ["Controller", "ECSSettings", "ReferenceECS"]
