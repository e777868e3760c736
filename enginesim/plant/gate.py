"""The batch gate: the one interface between the plant step and the way a batch of it is
executed (docs/design.md "Why the execution looks the way it does").

The step is written for one scenario. Some of its work is zero in most steps of most runs
(the start-air and safety valve flows while those valves are shut, a rail's injections
while nothing injects from it, the fault-row lookup before any fault starts), and some of
its results have many consumers. The step marks those places with the gate; the executor
decides what the marks do:

- `gate.any(pred)`: whether `pred` holds anywhere, over the whole batch for a batched gate.
  A `lax.cond` on it is a branch that skips the work for every scenario at once; on a
  per-scenario answer (`EVERY`) the same cond is computed as a select of both sides.
- `gate.bounds(x)`: (min, max) of the integer array `x` over the batch (x, x for `EVERY`),
  so the step can read one slice of a table where every scenario reads the same row.
- `gate.settler(step)`: a function tree -> tree that the step passes a stage's results
  through so that they are computed once, not inside each consumer (`step` is the step
  counter, a value the gate may turn into a predicate the compiler cannot fold).
- `gate.shortcut(flag, fast, full)`: fast() where the gate's answer `flag` holds, else
  full(), with fast() the cheaper way to full()'s bits in that case (a constant zero
  fault row where no fault has started); `EVERY` computes full().
- `gate.batched`: whether the answers are batch-wide (the step only builds the
  one-slice-for-all branches where they are).

The results are the same bits whatever the gate: every skipped term is an exact zero and
every shared slice holds the rows a per-scenario lookup would read. The batched gate is
`enginesim.execution.BatchGate`.
"""
from __future__ import annotations

from typing import Protocol

import jax.numpy as jnp


class Gate(Protocol):
    batched: bool

    def any(self, pred): ...

    def bounds(self, x): ...

    def settler(self, step): ...

    def shortcut(self, flag, fast, full): ...


class _Every:
    """The gate of a step evaluated on its own (or under a plain `jax.vmap`): per-scenario
    answers, so every term is computed and nothing is shared."""
    batched = False

    def any(self, pred):
        return jnp.any(pred)

    def bounds(self, x):
        return x, x

    def settler(self, step):
        return lambda tree: tree

    def shortcut(self, flag, fast, full):
        return full()

    def __repr__(self):
        return "EVERY"


EVERY = _Every()
