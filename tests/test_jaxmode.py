"""Importing enginesim changes nothing in the process: a fresh interpreter keeps JAX's
32-bit defaults after `import enginesim` and after a float64 run, and that run (64-bit
mode scoped to the package's call) gives the same bits as the same run in this test
process, where 64-bit mode is on for the whole process (conftest)."""
import os
import subprocess
import sys

import numpy as np

import enginesim as es

CHILD = """
import sys
import jax, jax.numpy as jnp
import numpy as np
user = lambda: jnp.linspace(0.0, 1.0, 7) * 3.0 + jnp.arange(7)       # the user's own JAX code
before = np.asarray(user())
import enginesim as es
from scenario_for_mode import scenarios
assert not jax.config.jax_enable_x64, "64-bit mode on after import"
res = es.simulate("x62df", scenarios(), dtype="float64", devices=1)     # JAX's first use
print("cpu devices", len(jax.devices("cpu")))
np.save(sys.argv[1], res.timeseries().speed_rpm.to_numpy())
assert not jax.config.jax_enable_x64, "64-bit mode left on after simulate"
assert jnp.ones(2).dtype == jnp.float32 and jnp.arange(2).dtype == jnp.int32
assert (jnp.ones(2, jnp.float32) * 2.0).dtype == jnp.float32
after = np.asarray(user())
assert after.dtype == before.dtype == np.float32 and after.tobytes() == before.tobytes()
"""

# the user's device count is kept: set through JAX before the first call, or es.configure
CHILD_DEVICES = """
import jax
import enginesim as es
if sys_argv_mode == "jax":
    jax.config.update("jax_num_cpu_devices", 1)
elif sys_argv_mode == "configure":
    es.configure(cpu_devices=3)
spec = es.load_engine("x62df")
from enginesim import plant
plant.make_params(spec)          # the package's first call that starts JAX
print("cpu devices", len(jax.devices("cpu")))
try:
    es.configure(cpu_devices=len(jax.devices("cpu")) + 1)
except ValueError as e:
    print("late:", e)
"""


def scenarios():
    return [es.Scenario(name="warm", duration_s=0.1, initial=es.Initial(speed_rpm=90.0),
                        commands=[es.Command(t_s=0.0, speed_setpoint_rpm=90.0)], seed=3)]


def test_import_and_runs_leave_jax_defaults_alone(tmp_path):
    (tmp_path / "scenario_for_mode.py").write_text(
        "import enginesim as es\n\n" + "\n".join(__import__("inspect").getsource(scenarios).splitlines()) + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "ENGINESIM_CPU_DEVICES")}
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    out = tmp_path / "speed.npy"
    p = subprocess.run([sys.executable, "-c", CHILD, str(out)], env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    # the user's code started JAX before the package's first call: its one device is kept
    assert "cpu devices 1" in p.stdout, p.stdout
    want = es.simulate("x62df", scenarios(), dtype="float64", devices=1).timeseries().speed_rpm.to_numpy()
    got = np.load(out)
    assert got.dtype == want.dtype and len(got) == len(want) == 10
    np.testing.assert_array_equal(got, want)


def test_the_users_device_count_is_kept():
    """Without a choice of the user's, the package's first call sets one CPU device per core
    (JAX had not started); a count the user set (jax_num_cpu_devices before that call, or
    es.configure) is the one the run uses; es.configure after JAX started says so."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "ENGINESIM_CPU_DEVICES")}
    for mode, count in (("default", os.cpu_count()), ("jax", 1), ("configure", 3)):
        code = f"sys_argv_mode = {mode!r}\n" + CHILD_DEVICES
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        assert f"cpu devices {count}" in p.stdout, p.stdout
        assert "late: cpu_devices: JAX's backends have already started" in p.stdout, p.stdout
