"""Stage 5, feedback: signals generated from configurable characteristics (paper sec.
"Modular approach"): a dead time, a first-order lag and a rate limit per signal group,
from the per-scenario ScenarioParams so they change without recompiling."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax

from ..spec import FEEDBACK_GROUPS
from .gate import EVERY

# Channel layout: (group, channels per engine: "C" = one per cylinder, else a count).
LAYOUT = (("ev_pos", "C"), ("gav_pos", "C"), ("lube", "C"), ("servo_oil", 1), ("scav", 1),
          ("exh_rec", 1), ("tc_speed", 1), ("exh_temp", "C"))
assert tuple(name for name, _ in LAYOUT) == FEEDBACK_GROUPS


def channel_slices(n_cyl: int) -> dict[str, slice]:
    """Where each group's channels sit in the feedback vector."""
    out, start = {}, 0
    for name, n in LAYOUT:
        n = n_cyl if n == "C" else n
        out[name] = slice(start, start + n)
        start += n
    return out


def channel_groups(n_cyl: int) -> np.ndarray:
    """Group index (FEEDBACK_GROUPS order) of each feedback channel."""
    return np.concatenate([np.full(sl.stop - sl.start, k, np.int32)
                           for k, sl in enumerate(channel_slices(n_cyl).values())])


def _delayed(params, ring, slot, gate):
    """ring[slot[c], c] per channel c. Under a batched gate (`plant.gate`), where every scenario
    reads the same slots and each group's channels one slot (one step counter and the
    engine file's dead times: a sweep), each group is one slice of the ring; otherwise a
    gather per scenario and channel (slower: docs/performance.md). The same values either
    way."""
    gather = lambda: ring[slot, jnp.arange(slot.shape[0])]
    if not gate.batched:
        return gather()
    lo, hi = gate.bounds(slot)
    groups = list(channel_slices(params.n_cyl).values())
    firsts = np.concatenate([np.full(sl.stop - sl.start, sl.start) for sl in groups])
    common = jnp.all(lo == hi) & jnp.all(lo == lo[firsts])
    sliced = lambda: jnp.concatenate([lax.dynamic_slice(ring, (lo[sl.start], jnp.asarray(sl.start, lo.dtype)),
                                                        (1, sl.stop - sl.start))[0]
                                      for sl in groups])
    return lax.cond(common, sliced, gather)


def feedback_step(params, scen, ring, out, step, raw, gate=None):
    """ring (D, N), out (N,), raw (N,) this step's undelayed values. Returns (ring, out).
    gate: as `step.step`'s.

    Before a channel has `delay` steps of history it reads the first raw value, and the
    first step starts every output at its raw value (a warm start, not a ramp from zero)."""
    d = params.ring
    ring = ring.at[jnp.mod(step, d)].set(raw)
    delayed = _delayed(params, ring, jnp.mod(jnp.maximum(step - scen.fb_delay, 0), d), EVERY if gate is None else gate)
    a = jnp.where(delayed < out, scen.fb_fall, scen.fb_rise)
    lagged = out + a * (delayed - out)
    limited = jnp.where(scen.fb_step > 0.0, out + jnp.clip(lagged - out, -scen.fb_step, scen.fb_step), lagged)
    return ring, jnp.where(step == 0, raw, limited)
