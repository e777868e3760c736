"""The plant: one pure JAX step for all cylinders, both rails and the crank, and time
loops over it. Stages (docs/design.md "The plant step"): actuation, fuel systems, cylinders,
mechanics, feedback, sensors, evaluation."""
from . import fault_table, gate, kinematics
from .fault_table import FaultSlots, fault_slots
from .inputs import PlantInputs, nominal_inputs
from .openloop import FixedFuel, fixed_fuel, fixed_fuel_control
from .params import PlantParams, make_params
from .rollout import Rollout, rollout, run_chunk, run_chunk_batch, stack
from ..spec import FEEDBACK_GROUPS
from .scenario_arrays import ScenarioParams, scenario_params
from .signals import cylinder_pressure, signals
from .state import CycleEval, PlantState, init_state, init_states
from .gate import EVERY, Gate
from .step import prime, step

__all__ = ["PlantParams", "PlantState", "PlantInputs", "CycleEval", "ScenarioParams", "FaultSlots",
           "FixedFuel", "Rollout", "make_params", "init_state", "init_states", "nominal_inputs", "scenario_params",
           "fault_slots", "fixed_fuel", "fixed_fuel_control", "step", "run_chunk", "run_chunk_batch",
           "rollout", "stack", "prime", "Gate", "EVERY", "signals", "cylinder_pressure", "fault_table", "gate",
           "kinematics", "FEEDBACK_GROUPS"]
