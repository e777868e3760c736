"""Without a GPU, the next best evidence that the code runs unchanged on one: every program
a run compiles, in both modes, lowers for CUDA (`jax.export` with platforms=("cuda",)
traces with CUDA's lowering rules on this machine). A host callback, a CPU-only custom
call or an op without a GPU lowering makes the export raise. The programs are captured
from a real `simulate` call and exported as a GPU run would build them: all rows in one
tile (`simulate` tiles rows only on CPU), on one device or a mesh of two."""
import re

import jax
import numpy as np
import pytest

import enginesim as es
from enginesim import driver
from enginesim.ecs import reference


class _Captured(Exception):
    pass


def _scenarios():
    return [es.Scenario(name=f"s{i}", duration_s=0.1, initial=es.Initial(speed_rpm=80.0),
                        commands=[es.Command(t_s=0.0, speed_setpoint_rpm=80.0)]) for i in range(2)]


def _capture(monkeypatch, mode, n_dev):
    """{name: (jitted function, args, static kwargs)} of the programs a run calls, taken
    at their first call. Nothing is compiled: the last one raises, and `_host_period`
    hands back zeros of its result's shapes (`eval_shape`) so the host loop reaches the
    controller's program."""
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
        recorder(driver, "_fused_chunk", stop=True)
    else:
        recorder(driver, "_host_period", stop=False)
        recorder(reference, "_host_step", stop=True)
    with pytest.raises(_Captured):
        es.simulate("x62df", _scenarios(), mode=mode, devices=n_dev)
    return seen


@pytest.mark.parametrize("mode,n_dev", [("fused", 1), ("fused", 2), ("host", 1), ("host", 2)])
def test_every_program_of_a_run_lowers_for_cuda(monkeypatch, mode, n_dev):
    if len(jax.devices("cpu")) < n_dev:
        pytest.skip(f"{n_dev} CPU devices needed")
    seen = _capture(monkeypatch, mode, n_dev)
    assert set(seen) == ({"_fused_chunk"} if mode == "fused" else {"_host_period", "_host_step"})
    for name, (fn, args, kwargs) in seen.items():
        if "tile" in kwargs:
            kwargs = {**kwargs, "tile": None}
        exp = jax.export.export(fn, platforms=("cuda",))(*args, **kwargs)
        assert exp.platforms == ("cuda",), name
        # no custom call at all: the programs are plain StableHLO, which XLA:GPU compiles
        # (a callback or a solver would show here, or fail to lower)
        assert re.findall(r"custom_call @([\w.]+)", exp.mlir_module()) == [], name
        if name != "_host_step":     # the controller's own program is one device's
            assert exp.nr_devices == n_dev, name
