"""One array per direction between the host and the devices (host mode): a pytree with a
leading batch axis packs into one (B, N) array and back. The layout is static (treedef,
shapes, dtypes), so a `Packer` is hashable and can be a static argument of a jitted
function."""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import jax
import numpy as np


@functools.cache
def dtype_name(dtype) -> str:
    """np.dtype(dtype).name, looked up once per dtype (the property is slow Python: 1,410
    look-ups were most of a 470-leaf bundle's 7 ms)."""
    return np.dtype(dtype).name


@dataclass(frozen=True)
class Packer:
    treedef: object
    shapes: tuple            # per leaf, without the batch axis
    dtypes: tuple

    @classmethod
    def of(cls, tree) -> "Packer":
        """From an example (arrays or ShapeDtypeStructs) with a leading batch axis."""
        leaves, treedef = jax.tree.flatten(tree)
        return cls(treedef, tuple(tuple(x.shape[1:]) for x in leaves), tuple(dtype_name(x.dtype) for x in leaves))

    @property
    def sizes(self):
        return [math.prod(s) for s in self.shapes]

    @property
    def width(self) -> int:
        return sum(self.sizes)

    def _paths(self) -> list:
        """Each leaf's key path, in packing order."""
        return [p for p, _ in jax.tree_util.tree_flatten_with_path(
            jax.tree.unflatten(self.treedef, list(range(len(self.shapes)))))[0]]

    def columns(self, key) -> slice:
        """The columns of a top-level dict entry (its leaves are packed side by side)."""
        mine = [i for i, p in enumerate(self._paths()) if p[0].key == key]
        start = sum(self.sizes[:mine[0]])
        return slice(start, start + sum(self.sizes[i] for i in mine))

    def column(self, field: str) -> int:
        """The column of a one-value leaf of a dataclass tree (a PlantInputs field)."""
        i = next(i for i, p in enumerate(self._paths()) if p[0].name == field)
        assert self.sizes[i] == 1, (field, self.shapes[i])
        return sum(self.sizes[:i])

    def pack(self, tree, xp=np, dtype=None):
        """(B, N) in `dtype` (default: the widest float of the leaves). xp: numpy or jax.numpy."""
        leaves = self.treedef.flatten_up_to(tree)
        dtype = dtype or max((np.dtype(d) for d in self.dtypes if np.dtype(d).kind == "f"),
                             key=lambda d: d.itemsize, default=np.dtype("float32"))
        b = leaves[0].shape[0]
        if xp is np:        # one copy, not one per leaf and another for the whole
            return np.concatenate([np.asarray(x).reshape(b, -1) for x in leaves], axis=1, dtype=dtype,
                                  casting="unsafe")
        return xp.concatenate([xp.reshape(xp.asarray(x), (b, -1)).astype(dtype) for x in leaves], axis=1)

    def unpack(self, arr, xp=np):
        """The pytree back from (B, N), each leaf in its own dtype. With NumPy the leaves
        in the array's own dtype are views of it (no copy: host mode unpacks every period)."""
        b, out, i = arr.shape[0], [], 0
        for shape, size, dt in zip(self.shapes, self.sizes, self.dtypes):
            x = xp.reshape(arr[:, i:i + size], (b, *shape))
            out.append(x if x.dtype == dt else x.astype(dt))
            i += size
        return jax.tree.unflatten(self.treedef, out)


@dataclass(frozen=True)
class Bundle:
    """A pytree as a few arrays, for what stays on the devices between host-mode dispatches
    (the plant's carry, its parameters, the scenarios' constants): the leaves of each dtype
    packed into one (B, N) array (a `Packer`), those larger than `apart` values per row kept
    as they are (a concatenation would copy them: the feedback ring is most of the state).
    On CPU a dispatch costs microseconds per array it takes or returns, most for those it
    donates and returns. `batched` False: leaves without a batch axis (the engine's
    parameters), packed to one row and given back without it."""
    treedef: object
    where: tuple           # per leaf: (group, index in the group); group -1: kept apart
    packers: tuple         # per dtype group
    batched: bool = True

    @classmethod
    def of(cls, tree, apart: int = 64, batched: bool = True) -> "Bundle":
        leaves, treedef = jax.tree.flatten(tree)
        where, groups = [], {}
        for x in leaves:
            size = math.prod(x.shape[1:] if batched else x.shape)
            if batched and size > apart:
                where.append((-1, 0))
                continue
            name = dtype_name(x.dtype)
            g = groups.setdefault(name, [])
            where.append((list(groups).index(name), len(g)))
            g.append(x if batched else jax.ShapeDtypeStruct((1, *x.shape), x.dtype))
        return cls(treedef, tuple(where), tuple(Packer.of(g) for g in groups.values()), batched)

    def pack(self, tree, xp=np) -> tuple:
        """(the groups' (B, N) arrays..., the leaves kept apart...)."""
        leaves = self.treedef.flatten_up_to(tree)
        if not self.batched:
            leaves = [xp.reshape(xp.asarray(x), (1, *np.shape(x))) for x in leaves]
        groups = [[] for _ in self.packers]
        for (g, _), x in zip(self.where, leaves):
            if g >= 0:
                groups[g].append(x)
        return (tuple(p.pack(g, xp, dtype=p.dtypes[0]) for p, g in zip(self.packers, groups))
                + tuple(x for (g, _), x in zip(self.where, leaves) if g < 0))

    def unpack(self, arrays, xp=np):
        """The pytree back from `pack`'s arrays."""
        groups = [p.unpack(a, xp) for p, a in zip(self.packers, arrays)]
        apart = iter(arrays[len(self.packers):])
        leaves = [groups[g][i] if g >= 0 else next(apart) for g, i in self.where]
        if not self.batched:
            leaves = [x[0] for x in leaves]
        return jax.tree.unflatten(self.treedef, leaves)
