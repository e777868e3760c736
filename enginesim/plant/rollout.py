"""Time loops over the plant step: a compiled chunk (outer scan of records, inner scan of
steps) and a Python loop of equal chunks, so memory and compile time do not grow with the
horizon. `vmap` over the leading batch axis of state and inputs for many scenarios."""
from __future__ import annotations

from functools import partial

import jax
import numpy as np
from jax import lax

from .inputs import PlantInputs
from .params import PlantParams
from .state import PlantState
from .step import step


def _chunk(params, state, inputs, n_records, every):
    def inner(s, _):
        return step(params, s, inputs), None

    def outer(s, _):
        s, _ = lax.scan(inner, s, None, length=every)
        return s, s

    return lax.scan(outer, state, None, length=n_records)


run_chunk = jax.jit(_chunk, static_argnames=("n_records", "every"))
"""(params, state, inputs, n_records, every) -> (state, records): n_records x every steps;
records is the state after every `every` steps, stacked on a new leading axis."""


@partial(jax.jit, static_argnames=("n_records", "every"))
def run_chunk_batch(params, states, inputs, n_records, every):
    """`run_chunk` for a batch: states and inputs carry a leading axis B; records come back
    as (B, n_records, ...)."""
    return jax.vmap(lambda s, i: _chunk(params, s, i, n_records, every))(states, inputs)


def rollout(params: PlantParams, state: PlantState, inputs: PlantInputs, n_steps: int, *,
            every: int = 1, chunk_records: int = 1000):
    """Run n_steps (a multiple of `every`), recording the state every `every` steps.

    Batched when state.step has a leading axis. Returns (final state, records) with the
    records as NumPy arrays, time along axis 0 (single) or 1 (batch).
    """
    if n_steps % every:
        raise ValueError(f"n_steps={n_steps} is not a multiple of every={every}")
    batched = np.ndim(state.step) == 1
    fn = run_chunk_batch if batched else run_chunk
    total = n_steps // every
    pieces = []
    while total > 0:
        n = min(chunk_records, total)
        state, rec = fn(params, state, inputs, n_records=n, every=every)
        pieces.append(jax.tree.map(np.asarray, rec))
        total -= n
    axis = 1 if batched else 0
    records = jax.tree.map(lambda *xs: np.concatenate(xs, axis=axis), *pieces) if pieces else None
    return state, records


def stack(trees):
    """Stack a list of pytrees (states or inputs of single scenarios) into one batch."""
    return jax.tree.map(lambda *xs: np.stack(xs), *trees)
