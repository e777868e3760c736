"""Without a GPU, the next best evidence that the code runs unchanged on one: every program
a run compiles, in both modes, lowers for CUDA (`jax.export` with platforms=("cuda",)
traces with CUDA's lowering rules on this machine). A host callback, a CPU-only custom
call or an op without a GPU lowering makes the export raise. The programs are captured
from a real `simulate` call and exported as a GPU run would build them: all rows in one
tile (`simulate` tiles rows only on CPU), on one device or a mesh of two. Their jaxprs
also hold nothing that a GPU would run differently from the CPU: no float scatter-add
(atomics, in no fixed order) and no matrix product at default precision (TF32)."""
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import enginesim as es
from enginesim.sim import host as sim_host
from enginesim.sim import fused as sim_fused
from enginesim.sim import host_adapter


class _Captured(Exception):
    pass


def _scenarios():
    return [es.Scenario(name=f"s{i}", duration_s=0.1, initial=es.Initial(speed_rpm=80.0),
                        commands=[es.Command(t_s=0.0, speed_setpoint_rpm=80.0)]) for i in range(2)]


def _capture(monkeypatch, mode, n_dev):
    """{name: (jitted function, args, static kwargs)} of the programs a run calls, taken
    at their first call. Nothing is compiled: the last one raises, and `_host_period`
    hands back zeros of its result's shapes (`eval_shape`) so the host loop reaches the
    controller's program (host mode's adapter of a fusable controller)."""
    seen = {}

    def recorder(mod, name, stop):
        orig = getattr(mod, name)

        def call(*a, **k):
            seen[name] = (orig, a, k)
            if stop:
                raise _Captured
            return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), orig.eval_shape(*a, **k))
        monkeypatch.setattr(mod, name, call)

    if mode == "fused":
        recorder(sim_fused, "fused_chunk", stop=True)
    else:
        recorder(sim_host, "_host_period", stop=False)
        recorder(host_adapter, "_fusable_step", stop=True)
    with pytest.raises(_Captured):
        es.simulate("x62df", _scenarios(), mode=mode, devices=n_dev)
    return seen


@pytest.mark.parametrize("mode,n_dev", [("fused", 1), ("fused", 2), ("host", 1), ("host", 2)])
def test_every_program_of_a_run_lowers_for_cuda(monkeypatch, mode, n_dev):
    if len(jax.devices("cpu")) < n_dev:
        pytest.skip(f"{n_dev} CPU devices needed")
    seen = _capture(monkeypatch, mode, n_dev)
    assert set(seen) == ({"fused_chunk"} if mode == "fused" else {"_host_period", "_fusable_step"})
    for name, (fn, args, kwargs) in seen.items():
        if "tile" in kwargs:
            kwargs = {**kwargs, "tile": None}
        exp = jax.export.export(fn, platforms=("cuda",))(*args, **kwargs)
        assert exp.platforms == ("cuda",), name
        # no custom call at all: the programs are plain StableHLO, which XLA:GPU compiles
        # (a callback or a solver would show here, or fail to lower)
        assert re.findall(r"custom_call @([\w.]+)", exp.mlir_module()) == [], name
        if name != "_fusable_step":     # the controller's own program is one device's
            assert exp.nr_devices == n_dev, name


def _equations(jaxpr):
    """Every equation of a jaxpr and of the jaxprs in its equations' parameters."""
    for e in getattr(jaxpr, "jaxpr", jaxpr).eqns:
        yield e
        for v in e.params.values():
            for sub in v if isinstance(v, (tuple, list)) else (v,):
                if hasattr(getattr(sub, "jaxpr", sub), "eqns"):
                    yield from _equations(sub)


@pytest.mark.parametrize("mode", ["fused", "host"])
def test_no_program_holds_order_dependent_scatters_or_default_precision_products(monkeypatch, mode):
    """On a GPU a float scatter-add runs as atomics whose order changes from run to run (the
    sums with it), and float32 matrix products run in TF32 by default: either would break
    determinism or the agreement with the CPU. The plant writes with plain scatters (each
    slot once, or twice with equal values) and has no products; a new one must ask for
    HIGHEST precision."""
    seen = _capture(monkeypatch, mode, 1)
    for name, (fn, args, kwargs) in seen.items():
        eqns = list(_equations(fn.trace(*args, **{**kwargs, "tile": None} if "tile" in kwargs else kwargs).jaxpr))
        prims = {e.primitive.name for e in eqns}
        if name != "_fusable_step":       # the walk reaches the loops' bodies (the ECS has none)
            assert {"scatter", "scan", "cond"} <= prims, name
        for e in eqns:
            if e.primitive.name in ("scatter-add", "scatter_add", "scatter-mul", "scatter_mul"):
                assert not jnp.issubdtype(e.invars[0].aval.dtype, jnp.floating), (name, str(e)[:200])
            if e.primitive.name == "dot_general":
                assert e.params["precision"] is not None and all(
                    p == jax.lax.Precision.HIGHEST for p in e.params["precision"]), (name, str(e)[:200])
