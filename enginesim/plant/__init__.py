"""The plant: one pure JAX step for all cylinders and the crank, and time loops over it.

Stages (DESIGN.md "The plant step"): actuation, cylinders, mechanics, evaluation; the fuel
systems, feedback and sensor stages come with the fuel-system work.
"""
from .inputs import PlantInputs, nominal_inputs
from .params import PlantParams, make_params
from .rollout import rollout, run_chunk, run_chunk_batch, stack
from .signals import cylinder_pressure, signals
from .state import CycleEval, PlantState, init_state
from .step import step

__all__ = ["PlantParams", "PlantState", "PlantInputs", "CycleEval", "make_params", "init_state",
           "nominal_inputs", "step", "run_chunk", "run_chunk_batch", "rollout", "stack",
           "signals", "cylinder_pressure"]
