"""Frozen dataclasses registered as JAX pytrees; fields named in `static` are structure."""
from __future__ import annotations

import dataclasses

import jax


def pytree_dataclass(cls=None, *, static: tuple[str, ...] = ()):
    def wrap(c):
        c = dataclasses.dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        jax.tree_util.register_dataclass(
            c, data_fields=[n for n in names if n not in static], meta_fields=list(static))
        return c
    return wrap if cls is None else wrap(cls)
