"""The controller's calls, held to its protocol (docs/controllers.md): step returns
(state, commands), status is optional, close is optional; a fused controller that is not
pure JAX is named as such."""
from __future__ import annotations


import jax

from ..ecs.protocol import ControllerError
from .records import command_frame


def stepped(controller, ctrl, x, t):
    """controller.step, held to its (state, commands) contract."""
    out = controller.step(ctrl, x, t)
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ControllerError(f"controller: step must return (state, commands), got {type(out).__name__}")
    return out



def command_reason(columns, errors, code: int, row: int) -> str:
    """The failure detail of a scenario its controller stopped (`Health.cmd_bad` code):
    a command column that was not finite, or the controller's own message (-1)."""
    if code < 0:
        return f"the controller reported: {errors.get(row, 'an error')}"
    return f"command {columns[code - 1]} is not finite"



def status_of(controller, ctrl) -> dict:
    """The controller's status for the records (mode, alarms, fuel command, ...); a
    controller without `status` records none."""
    return dict(controller.status(ctrl)) if hasattr(controller, "status") else {}



def sample(frame, cmd, status, relief, failed):
    """One record of the batch (JAX or NumPy arrays): the plant frame, the commands just
    issued, the controller's status (its mode as `ecs_mode`), relief and failure flags."""
    return {**frame, **command_frame(cmd), **{f"ecs_{k}" if k == "mode" else k: v for k, v in status.items()},
            "relief_open": relief, "failed": failed}



TRACER_ERRORS = (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError,
                  jax.errors.TracerBoolConversionError, jax.errors.TracerIntegerConversionError)



def not_pure(controller, e) -> ControllerError:
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return ControllerError(f"controller: {type(controller).__name__}.step is not pure JAX, so it cannot be fused "
                           f"into the plant scan ({type(e).__name__}: {first[:160]}); run it in host mode")



def close(controller, ctrl):
    """The controller's optional `close(state)`, once its run is over (an FMU's instances)."""
    close = getattr(controller, "close", None)
    if callable(close):
        close(ctrl)
