"""A controller's commands checked against the interface and made into the plant's full
command frame, once for both modes: fused mode on traced JAX arrays, host mode on NumPy.

A controller returns a `PlantInputs`, or a dict whose keys are PlantInputs fields
(`fcv_pct`, shape (B, P)) or flat interface names (`fcv_pct_2`, shape (B,)); what it does
not write comes from the engine file's nominal frame. Every value must be a float array
of the field's shape with the batch axis first; a float of another width is cast to the
run's dtype. Anything else is a `ControllerError` naming the field, raised at the first
call (in fused mode while tracing). A command that is not finite later in a run is a
per-scenario matter: `first_bad` finds the first such column of each row, so that the
driver stops that scenario as an error naming the field and the batch goes on."""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..ecs.interface import DRIVER_FIELDS, flat_names
from ..ecs.protocol import ControllerError
from ..plant.inputs import PlantInputs

_FIELDS = tuple(f.name for f in dataclasses.fields(PlantInputs))


def _flat_index(shapes: dict) -> dict:
    """interface name -> (field, element index) for every array field's element."""
    out = {}
    for field, shape in shapes.items():
        if shape:
            for name, idx in zip(flat_names(field, shape), np.ndindex(*shape)):
                out[name] = (field, idx)
    return out


@dataclasses.dataclass(frozen=True)
class CommandFrame:
    """The static shapes of a run's command frame: field -> shape without the batch axis
    (hashable, so it can be a static argument of a jitted function)."""
    shapes: tuple

    @classmethod
    def of(cls, template: PlantInputs) -> "CommandFrame":
        """From a batch-first template frame (B, ...)."""
        return cls(tuple((f, tuple(np.shape(getattr(template, f))[1:])) for f in _FIELDS))

    @property
    def controlled(self) -> dict:
        return {f: s for f, s in self.shapes if f not in DRIVER_FIELDS}

    def column_names(self) -> list[str]:
        """The interface name of every column of the flattened frame, in PlantInputs order
        (the driver's fields included): how `first_bad` and the packed frame count."""
        return [n for f, s in self.shapes for n in flat_names(f, s)]

    def merge(self, template: PlantInputs, cmd, load_scale, xp=jnp) -> PlantInputs:
        """The controller's commands as a full frame in the template's dtype, the load the
        scenario's. Raises ControllerError on a command of the wrong name, shape or kind."""
        dtype = template.fcv_pct.dtype
        b = template.fcv_pct.shape[0]
        shapes = dict(self.shapes)
        out = {}
        for field, value in _fields_of(cmd, self).items():
            if not isinstance(value, dict):
                out[field] = _checked(field, value, (b, *shapes[field]), dtype)
                continue
            # written element by element (flat names): the rest from the template
            elems = {idx: _checked(name, v, (b,), dtype) for idx, (name, v) in value.items()}
            base = getattr(template, field)
            if xp is jnp:
                for idx, v in elems.items():
                    base = base.at[(slice(None), *idx)].set(v)
            else:
                base = np.array(base, copy=True)
                for idx, v in elems.items():
                    base[(slice(None), *idx)] = v
            out[field] = base
        return dataclasses.replace(template, **out, load_scale=load_scale, hold_speed=xp.zeros_like(load_scale))


def _fields_of(cmd, frame: CommandFrame) -> dict:
    """{field: array} from a PlantInputs or a dict of fields and flat names."""
    if isinstance(cmd, PlantInputs):
        return {f: getattr(cmd, f) for f in frame.controlled}
    if not isinstance(cmd, dict):
        raise ControllerError(f"controller: step must return (state, commands) with commands a PlantInputs or a "
                              f"dict of command names, got {type(cmd).__name__}")
    shapes = frame.controlled
    flat = _flat_index(shapes)
    fields, parts = {}, {}
    for key, value in cmd.items():
        if key in shapes:
            fields[key] = value
        elif key in flat:
            field, idx = flat[key]
            parts.setdefault(field, {})[idx] = (key, value)
        elif key in DRIVER_FIELDS:
            raise ControllerError(f"controller: command {key!r}: set by the driver (the scenario's load), "
                                  f"not the controller")
        else:
            raise ControllerError(f"controller: unknown command {key!r} (see `enginesim interface ENGINE` "
                                  f"for the names)")
    for field, elems in parts.items():
        if field in fields:
            raise ControllerError(f"controller: command {field!r} given both whole and as "
                                  f"{next(iter(elems.values()))[0]!r}")
        fields[field] = elems          # assembled by _checked against the template
    return fields


def _checked(field, value, shape, dtype):
    """value as a (B, ...) array of dtype, or a ControllerError naming the field."""
    if not hasattr(value, "dtype"):
        value = np.asarray(value)
    kind = np.dtype(value.dtype).kind
    if kind != "f":
        what = {"b": "bool", "i": "integer", "u": "unsigned integer", "c": "complex", "O": "object",
                "U": "string"}.get(kind, kind)
        raise ControllerError(f"controller: command {field!r}: expected floats, got {what} values "
                              f"(dtype {value.dtype})")
    got = tuple(np.shape(value))
    if got != tuple(shape):
        raise ControllerError(f"controller: command {field!r}: shape {got}, expected {tuple(shape)} "
                              f"(batch first)")
    return value.astype(dtype) if value.dtype != dtype else value


def first_bad(frame: PlantInputs, xp=jnp):
    """(B,) int32: 1 + the flattened column (CommandFrame.column_names) of each row's first
    non-finite command, 0 where all are finite."""
    b = frame.fcv_pct.shape[0]
    flat = xp.concatenate([xp.reshape(getattr(frame, f), (b, -1)) for f in _FIELDS], axis=1)
    bad = ~xp.isfinite(flat)
    return xp.where(xp.any(bad, axis=1), xp.argmax(bad, axis=1) + 1, 0).astype(xp.int32)
