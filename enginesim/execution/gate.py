"""The batched gate (`plant.gate`): the step's marks answered for the whole batch, so a
branch skips work none of the batch's scenarios needs, and a stage's results are
materialised once.

The step runs under `jax.vmap(..., axis_name=...)` (or `lastwise`, which honours the same
collectives) and the gate answers with the batch's collectives over that axis. On CPU a
skipped branch costs microseconds; on a GPU XLA's conditional copies its predicate to the
host and waits for it, a stall in every step, so there `batch_gate` gives no gate (the
plant's `EVERY`: all computed).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import lax

from .packing import Bundle


@dataclass(frozen=True)
class BatchGate:
    """Answers over the batch axis `axis_name` of the vmap (or `lastwise`) the step runs in."""
    axis_name: str
    batched = True

    def any(self, pred):
        """Whether pred holds in any scenario of the batch: unbatched, so a `lax.cond` on it
        stays a branch (a batched predicate is a select of both)."""
        return lax.pmax(jnp.any(pred).astype(jnp.int32), self.axis_name) > 0

    def bounds(self, x):
        """(min, max) of x over the batch."""
        return lax.pmin(x, self.axis_name), lax.pmax(x, self.axis_name)

    def settler(self, step):
        """settle(tree) -> tree, its values computed once. XLA's CPU fusion recomputes a cheap
        producer inside every fusion that consumes it, and a stage's results have many
        consumers each: without this the step's flops doubled (docs/performance.md). A
        conditional's results are buffers no fusion reaches into, so the tree goes through
        one whose predicate always holds but is not known to the compiler, packed into one
        vector per dtype (one copy each, not one per leaf: every buffer is a task of XLA's
        CPU runtime, and their dispatch cost more than the flops saved)."""
        live = self.any(step >= 0)

        def settle(tree):
            tree = jax.tree.map(jnp.asarray, tree)
            bundle = Bundle.of(tree, batched=False)
            packed = lax.cond(live, lambda p: p, lambda p: jax.tree.map(jnp.zeros_like, p), bundle.pack(tree, jnp))
            return bundle.unpack(packed, jnp)
        return settle

    def shortcut(self, flag, fast, full):
        """fast() where the unbatched `flag` (an answer of this gate) holds, else full(): one
        `lax.cond`, each branch's results packed into one vector per dtype (as `settler`'s,
        so they are materialised once). The caller's contract: where flag holds, fast()
        gives full()'s bits."""
        shapes = jax.eval_shape(full)
        bundle = Bundle.of(shapes, batched=False)
        packed = lambda fn: lambda: bundle.pack(jax.tree.map(jnp.asarray, fn()), jnp)
        return bundle.unpack(lax.cond(flag, packed(fast), packed(full)), jnp)


def batch_gate(axis_name: str) -> BatchGate | None:
    """The gate for a step under `jax.vmap(..., axis_name=axis_name)`: batched on CPU;
    None elsewhere (the step's default, every term computed)."""
    return BatchGate(axis_name) if jax.default_backend() == "cpu" else None


def axis_of(gate) -> str | None:
    """The batch axis name a gate's collectives use (for `lastwise`), or None."""
    return gate.axis_name if isinstance(gate, BatchGate) else None
