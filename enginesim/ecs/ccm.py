"""CCM dropout handling: a module the ECS stops hearing from is declared lost after the
detection delay; its cylinders are cut out on purpose (no fuel, start air or gas
commanded there, rather than trusting dead outputs) and a slowdown is requested."""
from __future__ import annotations

import jax.numpy as jnp


def ccm_watch(dead_s, alive, period, detect_s):
    """dead_s, alive: (K,). Returns (dead_s, lost (K,) bool); a module that answers again
    is back at once (its cylinders fire again, the slowdown lifts)."""
    dead_s = jnp.where(alive, 0.0, dead_s + period)
    return dead_s, dead_s >= detect_s - 0.5 * period


def cut_out(lost, cylinder_ccm):
    """(C,) bool: cylinders whose CCM is lost. cylinder_ccm: (C,) 0-based module index."""
    return lost[cylinder_ccm]
