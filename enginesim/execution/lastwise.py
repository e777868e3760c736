"""The step evaluated on a batch held batch-last: every array (..., B) with the scenarios
on its minor axis, instead of `jax.vmap`'s (B, ...).

Why: the step's arrays are per cylinder (C,), per injector (C, 2) or per sensor (43,);
batch-first, XLA's CPU backend runs each fusion over rows with a minor axis of 2 to 43
and broadcasts every per-cylinder parameter into them. Batch-last, every elementwise
fusion is a straight vector loop over the scenarios. `vmap(in_axes=-1)` does not give
that: its batching rules move the batch axis to the front of most operations (300 layout
copies in the step). So the step is traced for one scenario and its jaxpr evaluated here
with batch-last rules for the operations the step uses; any other operation (the feedback
ring's gather and scatter, the fault row's lookup by a per-scenario segment) runs through
`jax.vmap` on batch-first operands, which is why a leaf may stay batch-first (`Layout`):
the ring is read and written where it lies, never transposed.

The operations are the same as `jax.vmap`'s on the same values, laid out differently;
XLA fuses them differently, and so contracts some multiply-adds differently: the state
agrees with the vmapped step's to rounding (tests/test_lastwise.py). What the driver
promises holds as before: a scenario's results do not depend on its batch, bit for bit."""
from __future__ import annotations

import contextlib
import dataclasses

import jax
import jax.extend.core as jcore
import jax.numpy as jnp
from jax import lax

try:        # the step's source lines on what this binds (benchmarks/stages.py maps time to them)
    from jax._src import source_info_util as _source_info
except ImportError:     # pragma: no cover - a JAX without it: the lines are this module's
    _source_info = None

# elementwise operations: operands broadcast to the output's shape, then (..., B) each
_ELEMENTWISE = frozenset("""
abs add and atan2 cbrt ceil clamp convert_element_type copy cos div eq erf erf_inv exp exp2 expm1
floor ge gt integer_pow is_finite le log log1p logistic lt max min mul ne neg nextafter not or
population_count pow reduce_precision rem round rsqrt select_n shift_left shift_right_arithmetic
shift_right_logical sign sin sqrt square sub tan tanh xor""".split())
_REDUCE = frozenset({"reduce_sum", "reduce_max", "reduce_min", "reduce_or", "reduce_and", "reduce_prod",
                     "argmax", "argmin"})
_COLLECTIVE = {"pmax": jnp.max, "pmin": jnp.min, "psum": jnp.sum}

# a value during evaluation: (array, tag); tag None: the same for every scenario (no batch
# axis), "L": batch last (..., B), "F": batch first (B, ...)


def _last(x, tag):
    return jnp.moveaxis(x, 0, -1) if tag == "F" else x


def _first(x, tag):
    return jnp.moveaxis(x, -1, 0) if tag == "L" else x


def _full_last(x, tag, shape, n):
    """x as a batch-last array of per-scenario shape `shape` (a scalar broadcast to it)."""
    if tag is None:
        return lax.broadcast_in_dim(x, tuple(shape) + (n,), tuple(range(jnp.ndim(x))) if jnp.ndim(x) else ())
    x = _last(x, tag)
    if x.ndim == 1 and shape:
        x = lax.broadcast_in_dim(x, tuple(shape) + (n,), (len(shape),))
    return x


def _where(eqn):
    if _source_info is None:
        return contextlib.nullcontext()
    return _source_info.user_context(eqn.source_info.traceback,
                                     name_stack=_source_info.current_name_stack() + eqn.source_info.name_stack)


@dataclasses.dataclass(frozen=True)
class _Eval:
    n: int                  # scenarios in the batch
    axis: str | None        # the batch's axis name in the step's collectives

    def jaxpr(self, jaxpr, consts, args):
        """Evaluate jaxpr on args [(array, tag)]; returns [(array, tag)] for its outputs."""
        env = {}

        def read(v):
            if isinstance(v, jcore.Literal):
                return jnp.asarray(v.val, v.aval.dtype), None
            return env[v]

        env.update((v, (c, None)) for v, c in zip(jaxpr.constvars, consts))
        env.update(zip(jaxpr.invars, args))
        for eqn in jaxpr.eqns:
            with _where(eqn):
                outs = self.eqn(eqn, [read(v) for v in eqn.invars])
            outs = outs if eqn.primitive.multiple_results else [outs]
            env.update((v, o) for v, o in zip(eqn.outvars, outs) if not isinstance(v, jcore.DropVar))
        return [read(v) for v in jaxpr.outvars]

    def eqn(self, eqn, ins):
        name, p, n = eqn.primitive.name, eqn.params, self.n
        tags = [t for _, t in ins]
        if name in _COLLECTIVE:
            if tuple(p["axes"]) != (self.axis,):
                raise NotImplementedError(f"lastwise: {name} over {p['axes']}")
            out = []
            for v, t in ins:
                if t is None:
                    out.append((v * n if name == "psum" else v, None))
                else:
                    out.append((_COLLECTIVE[name](_last(v, t), axis=-1), None))
            return out if eqn.primitive.multiple_results else out[0]
        if all(t is None for t in tags):
            out = eqn.primitive.bind(*[v for v, _ in ins], **eqn.primitive.get_bind_params(p))
            return [(o, None) for o in out] if eqn.primitive.multiple_results else (out, None)
        if name in _ELEMENTWISE:
            shape = tuple(eqn.outvars[0].aval.shape)
            bp = dict(p)
            if "sharding" in bp:
                bp["sharding"] = None
            return eqn.primitive.bind(*[_full_last(v, t, shape, n) for v, t in ins], **bp), "L"
        if name == "jit":
            return self.jaxpr(p["jaxpr"].jaxpr, p["jaxpr"].consts, ins)
        if name == "cond" and tags[0] is None:
            return self._cond(eqn, ins)
        (v, t), rest = ins[0], ins[1:]
        if name == "broadcast_in_dim" and not rest:
            return lax.broadcast_in_dim(_last(v, t), tuple(p["shape"]) + (n,),
                                        tuple(p["broadcast_dimensions"]) + (len(p["shape"]),)), "L"
        if name == "reshape" and not rest and p.get("dimensions") is None:
            return jnp.reshape(_last(v, t), tuple(p["new_sizes"]) + (n,)), "L"
        if name == "squeeze":
            d = tuple(p["dimensions"])
            return lax.squeeze(v, tuple(i + 1 for i in d) if t == "F" else d), t
        if name == "slice":
            st, lim = tuple(p["start_indices"]), tuple(p["limit_indices"])
            strides = tuple(p["strides"] or (1,) * len(st))
            if t == "F":
                return lax.slice(v, (0,) + st, (n,) + lim, (1,) + strides), "F"
            return lax.slice(v, st + (0,), lim + (n,), strides + (1,)), "L"
        if name in _REDUCE:
            bp = dict(p, axes=tuple(a + 1 for a in p["axes"]) if t == "F" else tuple(p["axes"]))
            if "out_sharding" in bp:
                bp["out_sharding"] = None
            return eqn.primitive.bind(v, **bp), t
        if name in ("concatenate", "stack"):
            vals = [_full_last(x, u, a.aval.shape, n) for (x, u), a in zip(ins, eqn.invars)]
            if name == "concatenate":
                return lax.concatenate(vals, p["dimension"]), "L"
            return jnp.stack(vals, axis=p["axis"]), "L"
        if name == "transpose":
            perm = tuple(p["permutation"])
            return lax.transpose(_last(v, t), perm + (len(perm),)), "L"
        if name == "dynamic_slice" and all(u is None for _, u in rest):
            idx = [i for i, _ in rest]
            zero = jnp.zeros((), idx[0].dtype if idx else jnp.int32)
            sizes = tuple(p["slice_sizes"])
            if t == "F":
                return lax.dynamic_slice(v, [zero] + idx, (n,) + sizes), "F"
            return lax.dynamic_slice(v, idx + [zero], sizes + (n,)), "L"
        return self._vmapped(eqn, ins)

    def _cond(self, eqn, ins):
        """A branch on a predicate common to the batch stays a branch; its outputs batch-last."""
        avals = [v.aval for v in eqn.outvars]
        tags = [t for _, t in ins[1:]]

        def branch(closed):
            def run(*vals):
                out = self.jaxpr(closed.jaxpr, closed.consts, list(zip(vals, tags)))
                return [_full_last(v, t, a.shape, self.n) for (v, t), a in zip(out, avals)]
            return run
        out = lax.switch(ins[0][0], [branch(b) for b in eqn.params["branches"]], *[v for v, _ in ins[1:]])
        return [(o, "L") for o in out]

    def _vmapped(self, eqn, ins):
        """Any other operation through jax.vmap on batch-first operands."""
        bind = lambda *xs: eqn.primitive.bind(*xs, **eqn.primitive.get_bind_params(eqn.params))
        kw = {} if self.axis is None else {"axis_name": self.axis}
        out = jax.vmap(bind, in_axes=[None if t is None else 0 for _, t in ins], axis_size=self.n, **kw)(
            *[_first(v, t) for v, t in ins])
        return [(o, "F") for o in out] if eqn.primitive.multiple_results else (out, "F")


@dataclasses.dataclass(frozen=True)
class Layout:
    """How a pytree of batch-first arrays (B, ...) is held: its leaves batch-last ("L"),
    except those whose key path holds one of `first` (kept batch-first, "F")."""
    treedef: object
    tags: tuple             # per leaf: "L" or "F"
    shapes: tuple           # per leaf: one scenario's jax.ShapeDtypeStruct

    @staticmethod
    def of(tree, first=()) -> "Layout":
        leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
        return Layout(treedef, tuple("F" if any(f in jax.tree_util.keystr(k) for f in first) else "L"
                                     for k, _ in leaves),
                      tuple(jax.ShapeDtypeStruct(x.shape[1:], x.dtype) for _, x in leaves))

    def held(self, tree) -> list:
        """The tree's leaves as held."""
        return [_last(x, "F") if t == "L" else x for x, t in zip(jax.tree.leaves(tree), self.tags)]

    def tree(self, leaves):
        """Leaves as held back to the batch-first tree."""
        return jax.tree.unflatten(self.treedef, [_first(x, t) for x, t in zip(leaves, self.tags)])

    def example(self):
        return jax.tree.unflatten(self.treedef, list(self.shapes))


def lastwise(fun, in_layouts: tuple, out_layout: Layout, n: int, axis_name: str | None = None):
    """fun(*trees) for one scenario, as a function of the batch's held leaves: g(*leaf_lists)
    -> the output's leaves held as out_layout. `axis_name`: the name the step's collectives
    (`lax.pmax` and the like) use for the batch."""
    env = [] if axis_name is None else [(axis_name, n)]
    closed = jax.make_jaxpr(fun, axis_env=env)(*[lay.example() for lay in in_layouts])
    ev = _Eval(n, axis_name)

    def g(*leaf_lists):
        args = [(x, t) for lay, leaves in zip(in_layouts, leaf_lists) for x, t in zip(leaves, lay.tags)]
        out = ev.jaxpr(closed.jaxpr, closed.consts, args)
        held = []
        for (x, t), want, s in zip(out, out_layout.tags, out_layout.shapes):
            if t != want:           # batch-last (an unbatched value broadcast), then as wanted
                x = _full_last(x, t, s.shape, n)
                x = _first(x, "L") if want == "F" else x
            held.append(x)
        return held
    return g
