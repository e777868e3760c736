"""The JAX settings enginesim runs under, scoped to its own calls: importing the package
changes nothing in the process (a user's own JAX code keeps its float32 and int32
defaults and its devices).

float64 runs (the accuracy reference) need JAX's 64-bit mode; every array the package
makes carries an explicit dtype, so float32 runs stay float32 with it on. `entry` turns it
on for one call of a public function (`jax.enable_x64`, which is thread-local), after
setting the CPU device count if JAX has not started yet (`devices.configure_cpu_devices`).
The plant's own functions (`plant.step` and the stages) run under whatever mode their
caller set: jit them inside `with jax.enable_x64(True):` for float64."""
from __future__ import annotations

import functools

import jax

from .execution.devices import configure_cpu_devices


def entry(fn):
    """fn, called with the CPU devices configured and JAX's 64-bit mode on."""
    @functools.wraps(fn)
    def call(*args, **kwargs):
        if jax.enable_x64.value:            # already on: the caller's own scope or a trace
            return fn(*args, **kwargs)
        configure_cpu_devices()
        with jax.enable_x64(True):
            return fn(*args, **kwargs)
    return call
