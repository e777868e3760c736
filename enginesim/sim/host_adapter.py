"""Host mode's side of the controller: each ECS period the sensors' columns of the period
dispatch's one result in, the command frame the next dispatch reads out, as one array each
way. The controller never sees this packing: it gets the sensors dict and returns its
commands as in fused mode.

- A fusable controller (pure JAX, `fusable = True`) runs as one jitted call on the packed
  sensors: its commands are merged into the frame, checked and packed on the device, and
  come back as one array.
- Any other controller is called with NumPy sensor arrays (read-only views of the
  dispatch's result) and its commands are merged, checked and packed here.

The frame the next dispatch reads is the packed `PlantInputs` (`Packer`) and one more
column, `bad`: 0, or why the controller stopped that scenario (`commands.first_bad`, or
-1 where its optional `errors(state)` names the scenario); the plant then holds the
nominal frame for it."""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .commands import CommandFrame, first_bad
from ..ecs.protocol import ControllerError, is_fusable
from ..execution.packing import Packer
from ..plant.inputs import PlantInputs


def _where_rows(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(jnp.reshape(mask, (-1,) + (1,) * (x.ndim - 1)), x, y), a, b)


@partial(jax.jit, static_argnames=("controller", "sensors", "commands"))
def _fusable_step(state, x, t, nominal, controller, sensors: Packer, commands: Packer):
    """A fusable controller's step on the packed sensors; the checked commands packed with
    their `bad` column. `nominal`: the packed nominal frame with the scenarios' load."""
    tpl = commands.unpack(nominal, jnp)
    state, new = controller.step(state, sensors.unpack(x, jnp), t)
    frame = CommandFrame.of(tpl)
    cmd = frame.merge(tpl, new, tpl.load_scale)
    bad = first_bad(cmd)
    cmd = _where_rows(bad != 0, tpl, cmd)
    packed = commands.pack(cmd, jnp, dtype=nominal.dtype)
    return state, jnp.concatenate([packed, bad[:, None].astype(packed.dtype)], axis=1)


class HostAdapter:
    """One host-mode run's controller calls. `template`: the batch's nominal frame (NumPy,
    (B, ...)), `load`: (B,) the scenarios' load scale, `sensors`: the Packer of the
    controller inputs (the sensors' columns of a dispatch's result)."""

    def __init__(self, controller, template: PlantInputs, load, sensors: Packer, dtype):
        self.controller, self.sensors, self.dtype = controller, sensors, np.dtype(dtype)
        self.frame = CommandFrame.of(template)
        self.nominal = self.frame.merge(template, template, np.asarray(load), xp=np)
        self.commands = Packer.of(self.nominal)
        self.columns = self.frame.column_names()
        self.fusable = is_fusable(controller)
        self.errors: dict[int, str] = {}          # row -> the controller's own message
        self._nominal_packed = self.commands.pack(self.nominal, np, dtype=self.dtype)
        self._nominal_dev = None
        self._errors = getattr(controller, "errors", None)

    @property
    def initial(self) -> np.ndarray:
        """The frame before the controller's first call: nominal, nothing bad."""
        return np.concatenate([self._nominal_packed, np.zeros((self._nominal_packed.shape[0], 1), self.dtype)], 1)

    def unpack(self, cmd_in: np.ndarray) -> PlantInputs:
        """The frame of `step`'s array (NumPy views where the dtype matches)."""
        return self.commands.unpack(cmd_in[:, :-1], np)

    def step(self, ctrl, x: np.ndarray, t: float):
        """The controller's step on the sensors' columns x (B, N); returns its state and
        the next dispatch's (B, M + 1) frame."""
        if self.fusable:
            if self._nominal_dev is None:
                self._nominal_dev = jnp.asarray(self._nominal_packed)
            ctrl, packed = _fusable_step(ctrl, x, t, self._nominal_dev, controller=self.controller,
                                         sensors=self.sensors, commands=self.commands)
            return ctrl, np.asarray(packed)
        out = self.controller.step(ctrl, self.sensors.unpack(x, np), t)
        if not (isinstance(out, tuple) and len(out) == 2):
            raise ControllerError(f"controller: step must return (state, commands), got {type(out).__name__}")
        ctrl, new = out
        if isinstance(new, dict):
            new = {k: np.asarray(v) for k, v in new.items()}
        elif isinstance(new, PlantInputs):
            new = jax.tree.map(np.asarray, new)
        cmd = self.frame.merge(self.nominal, new, self.nominal.load_scale, xp=np)
        bad = first_bad(cmd, np)
        # the controller's own report comes first (an FMU instance that failed also gives NaN)
        if self._errors is not None:
            for row, message in dict(self._errors(ctrl) or {}).items():
                if int(row) not in self.errors and 0 <= int(row) < len(bad):
                    self.errors[int(row)] = str(message)
                    bad[int(row)] = -1
        packed = self.commands.pack(cmd, np, dtype=self.dtype)
        rows = np.flatnonzero(bad)
        if len(rows):
            packed[rows] = self._nominal_packed[rows]
        return ctrl, np.concatenate([packed, bad[:, None].astype(self.dtype)], axis=1)
