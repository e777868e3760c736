"""Running scenarios against a controller (`es.simulate`): the run's options, one ECS period
of plant steps shared by both modes (`period`), fused mode (`fused`), host mode (`host`),
the cycle collection (`cycles`), the controller's calls (`calls`) and what a run will
record, found without running it (`probe`). docs/design.md "Data flow"."""
from .period import N_CYC
from .probe import Probe, event_codes, example_sensors, probe_controller, signal_names
from .plan import DTYPES, MODES, Execution, Recording, RunPlan, Timing
from .run import simulate

__all__ = ["simulate", "Timing", "Recording", "Execution", "RunPlan", "MODES", "DTYPES", "N_CYC", "Probe", "event_codes",
           "example_sensors", "probe_controller", "signal_names"]
