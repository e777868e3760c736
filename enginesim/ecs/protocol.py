"""What every controller must offer, checked before a run (`Controller` in this package
documents the protocol)."""
from __future__ import annotations

from ..sim.scenario import ScenarioError


class ControllerError(ScenarioError):
    """A controller that breaks the protocol, or cannot be built: one line naming the
    method, the field or the file (bad input: exit 2)."""


class ControllerCrash(RuntimeError):
    """A controller that died during a run (an FMU's process that crashed): its batch's
    scenarios are errors, the run goes on."""


def is_fusable(controller) -> bool:
    """Whether a controller declares itself pure JAX (`fusable = True`); missing: no."""
    return getattr(controller, "fusable", False) is True


def check_protocol(controller) -> None:
    """ControllerError (one line) unless `controller` has callable init and step, and its
    optional names are what the recorder can use."""
    what = type(controller).__name__
    for name, sig in (("init", "init(engine, batch_size)"), ("step", "step(state, sensors, t_s)")):
        if not callable(getattr(controller, name, None)):
            raise ControllerError(f"controller: {what} has no {sig} method (see enginesim.ecs.Controller)")
    for name in ("status", "errors", "close"):
        if hasattr(controller, name) and not callable(getattr(controller, name)):
            raise ControllerError(f"controller: {what}.{name} is not a method")
    names = getattr(controller, "alarm_names", ())
    if isinstance(names, str) or not all(isinstance(n, str) for n in names):
        raise ControllerError(f"controller: {what}.alarm_names must be a sequence of names")
    for attr in ("mode_names", "fuel_mode_names"):
        m = getattr(controller, attr, {})
        if not isinstance(m, dict) or not all(isinstance(k, int) and isinstance(v, str) for k, v in m.items()):
            raise ControllerError(f"controller: {what}.{attr} must be a dict of int code -> name")
