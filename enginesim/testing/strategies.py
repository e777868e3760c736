"""Hypothesis strategies for enginesim scenarios.

    from hypothesis import given, settings
    from enginesim.testing import strategies as est

    spec = es.load_engine("x62df")
    space = est.FaultSpace(spec, duration_s=20.0, max_faults=2)

    @settings(deadline=None)          # the first example compiles
    @given(est.scenarios(space))
    def test_no_overspeed(sc):
        res = es.simulate(spec, [sc], shape=space.shape())
        ...

Every strategy draws from a `FaultSpace`, so each example is a valid scenario and every
value shrinks toward the simplest (fewer faults; earlier onsets; the first module, sensor,
mode; permanent faults; small offsets; seed 0).

**Keep the compiled program shared.** A new batch shape or horizon compiles a new program
(10-20 s). Examples of one space share one when they are simulated with the same
`shape=space.shape()`, the same engine, dt, ECS period and record rate, and the same
`duration_s` (the space fixes it: do not draw durations). Fault lists are padded to the
space's `max_faults` slots, command lists to 8 rows.
"""
from __future__ import annotations

from hypothesis import strategies as st

from ..catalog import list_engines, load_engine
from .space import Choice, FaultSpace, Grid, Signed

__all__ = ["FaultSpace", "engines", "domain", "faults", "sensor_faults", "fault_lists", "initial_conditions", "command_profiles",
           "scenarios", "fault_spaces"]


def domain(d: Choice | Grid | Signed) -> st.SearchStrategy:
    """A value of a space's domain, shrinking toward its simplest (index 0)."""
    return st.integers(0, d.size - 1).map(d.value)


def _pick(draw):
    return lambda d: draw(domain(d))


def engines() -> st.SearchStrategy:
    """A bundled engine (EngineSpec); shrinks toward the first of `es.list_engines()`."""
    return st.sampled_from(list_engines()).map(load_engine)


def fault_spaces(duration_s: float = 30.0, max_faults: int = 3, kinds=None) -> st.SearchStrategy:
    """A FaultSpace on a bundled engine."""
    return engines().map(lambda spec: FaultSpace(spec, duration_s=duration_s, max_faults=max_faults, kinds=kinds))


@st.composite
def faults(draw, space: FaultSpace, kind: str | None = None):
    """One fault of the space (of `kind` if given)."""
    return space.fault(_pick(draw), kind)


@st.composite
def sensor_faults(draw, space: FaultSpace, sensors=None, modes=None):
    """A sensor fault on one of `sensors` (default: any) in one of `modes` (default: any)."""
    pick = _pick(draw)
    sensor = pick(Choice(tuple(sensors or space.spec.sensor_names)))
    return space.sensor_fault(pick, sensor, space.window(pick), **({"modes": tuple(modes)} if modes else {}))


def fault_lists(space: FaultSpace, min_size: int = 0, max_size: int | None = None) -> st.SearchStrategy:
    """Up to `space.max_faults` faults; shrinks by dropping faults."""
    return st.lists(faults(space), min_size=min_size, max_size=space.max_faults if max_size is None else max_size)


@st.composite
def initial_conditions(draw, space: FaultSpace, warm: bool | None = None):
    """Standstill at any crank angle, or running at a service speed (`warm` fixes which)."""
    return space.initial(_pick(draw), warm)


@st.composite
def command_profiles(draw, space: FaultSpace, initial):
    """A setpoint (and a start order from standstill) at 0 s and up to two changes."""
    return space.commands(_pick(draw), initial)


@st.composite
def scenarios(draw, space: FaultSpace, *, warm: bool | None = None, faults=None, name: str = "example"):
    """A whole scenario of the space: initial condition, commands, faults (drawn from
    `fault_lists(space)` unless `faults` gives another strategy), seed."""
    return space.scenario(_pick(draw), name, warm=warm,
                          faults=lambda: tuple(draw(fault_lists(space) if faults is None else faults)))
