"""One array per direction between the host and the devices (host mode): a pytree with a
leading batch axis packs into one (B, N) array and back. The layout is static (treedef,
shapes, dtypes), so a `Packer` is hashable and can be a static argument of a jitted
function."""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import numpy as np


@dataclass(frozen=True)
class Packer:
    treedef: object
    shapes: tuple            # per leaf, without the batch axis
    dtypes: tuple

    @classmethod
    def of(cls, tree) -> "Packer":
        """From an example (arrays or ShapeDtypeStructs) with a leading batch axis."""
        leaves, treedef = jax.tree.flatten(tree)
        return cls(treedef, tuple(tuple(x.shape[1:]) for x in leaves), tuple(np.dtype(x.dtype).name for x in leaves))

    @property
    def sizes(self):
        return [math.prod(s) for s in self.shapes]

    @property
    def width(self) -> int:
        return sum(self.sizes)

    def pack(self, tree, xp=np, dtype=None):
        """(B, N) in `dtype` (default: the widest float of the leaves). xp: numpy or jax.numpy."""
        leaves = self.treedef.flatten_up_to(tree)
        dtype = dtype or max((np.dtype(d) for d in self.dtypes if np.dtype(d).kind == "f"),
                             key=lambda d: d.itemsize, default=np.dtype("float32"))
        b = leaves[0].shape[0]
        return xp.concatenate([xp.reshape(xp.asarray(x), (b, -1)).astype(dtype) for x in leaves], axis=1)

    def unpack(self, arr, xp=np):
        """The pytree back from (B, N), each leaf in its own dtype."""
        b, out, i = arr.shape[0], [], 0
        for shape, size, dt in zip(self.shapes, self.sizes, self.dtypes):
            out.append(xp.reshape(arr[:, i:i + size], (b, *shape)).astype(dt))
            i += size
        return jax.tree.unflatten(self.treedef, out)
