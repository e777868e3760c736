"""Time loops over the plant step: a compiled chunk (outer scan of records, inner scan of
steps) and a Python loop of equal chunks, so memory and compile time do not grow with the
horizon. `vmap` over the leading batch axis of scenario params, state and inputs.

An optional `control(params, ctrl, state, inputs) -> (ctrl, inputs)` runs before every
step inside the scan (a fused controller; `FixedFuel` is the plant-only one)."""
from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any, NamedTuple

import jax
import numpy as np
from jax import lax

from .inputs import PlantInputs
from .params import PlantParams
from .scenario_arrays import ScenarioParams
from .state import PlantState
from .step import prime, step
from ..execution.gate import batch_gate
from ..jaxmode import entry


class Rollout(NamedTuple):
    state: PlantState
    records: Any          # PlantState with a time axis (NumPy), or None
    ctrl: Any
    inputs: PlantInputs


def recordable(state: PlantState) -> PlantState:
    """The state as recorded: without the dead-time ring, which is most of its size and
    no signal of its own (records would otherwise grow by D x N_fb per sample)."""
    return dataclasses.replace(state, fb_ring=state.fb_ring[:0])


def _chunk(params, scen, state, inputs, ctrl, n_records, every, control, gate=None):
    state = prime(params, scen, state)

    def inner(carry, _):
        s, c, i = carry
        if control is not None:
            c, i = control(params, c, s, i)
        return (step(params, scen, s, i, gate), c, i), None

    def outer(carry, _):
        carry, _ = lax.scan(inner, carry, None, length=every)
        return carry, recordable(carry[0])

    return lax.scan(outer, (state, ctrl, inputs), None, length=n_records)


run_chunk = jax.jit(_chunk, static_argnames=("n_records", "every", "control"))
"""(params, scen, state, inputs, ctrl, n_records, every, control) -> ((state, ctrl, inputs),
records): n_records x every steps; records is the state after every `every` steps
(`recordable`: without the dead-time ring)."""


@partial(jax.jit, static_argnames=("n_records", "every", "control"))
def run_chunk_batch(params, scen, states, inputs, ctrl, n_records, every, control):
    """`run_chunk` over a leading batch axis B of scen, states, inputs and ctrl; records
    come back as (B, n_records, ...)."""
    gate = batch_gate("scenarios")
    return jax.vmap(lambda sc, s, i, c: _chunk(params, sc, s, i, c, n_records, every, control, gate),
                    axis_name="scenarios")(scen, states, inputs, ctrl)


@entry
def rollout(params: PlantParams, scen: ScenarioParams, state: PlantState, inputs: PlantInputs,
            n_steps: int, *, every: int = 1, chunk_records: int = 1000, control=None,
            ctrl=None) -> Rollout:
    """Run n_steps (a multiple of `every`), recording the state every `every` steps.
    Batched when state.step has a leading axis; records then have time on axis 1."""
    if n_steps % every:
        raise ValueError(f"n_steps={n_steps} is not a multiple of every={every}")
    batched = np.ndim(state.step) == 1
    fn = run_chunk_batch if batched else run_chunk
    total = n_steps // every
    pieces = []
    while total > 0:
        n = min(chunk_records, total)
        (state, ctrl, inputs), rec = fn(params, scen, state, inputs, ctrl, n_records=n, every=every,
                                        control=control)
        pieces.append(jax.tree.map(np.asarray, rec))
        total -= n
    axis = 1 if batched else 0
    records = jax.tree.map(lambda *xs: np.concatenate(xs, axis=axis), *pieces) if pieces else None
    return Rollout(state, records, ctrl, inputs)


@entry
def stack(trees):
    """Stack a list of pytrees (states, inputs, scenario params) into one batch. A tree
    that appears several times (one initial state for many scenarios) is stacked once and
    repeated by index: stacking leaf by leaf costs per tree, and states hold ~40 leaves."""
    trees = list(trees)
    first = {}
    index = np.asarray([first.setdefault(id(t), len(first)) for t in trees])
    distinct = list({id(t): t for t in trees}.values())
    if len(distinct) == len(trees):
        return jax.tree.map(lambda *xs: np.stack(xs), *trees)
    return jax.tree.map(lambda *xs: np.take(np.stack(xs), index, axis=0), *distinct)
