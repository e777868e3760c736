"""enginesim: a vectorised batch simulator of large two-stroke marine engines for testing
engine control software. See README.md and docs/."""
from .sim import faults
from .catalog import list_engines, load_engine
from .sim import Execution, Recording, Timing, simulate
from .execution.devices import configure
from .sim.records import Window
from .sim.results import Results, StoredResults, open_results
from .sim.scenario import (BatchShape, Command, Initial, Load, Scenario, ScenarioBatch, ScenarioError,
                           make_batch)
from .spec import EngineFileError, EngineSpec, parse_engine

__version__ = "0.1.0"
__all__ = ["load_engine", "list_engines", "parse_engine", "EngineSpec", "EngineFileError",
           "Scenario", "Initial", "Command", "Load", "ScenarioError", "ScenarioBatch", "BatchShape", "make_batch",
           "faults", "simulate", "Timing", "Recording", "Execution", "configure", "Results", "StoredResults", "open_results", "Window", "__version__"]
