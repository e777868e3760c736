"""enginesim: a vectorised batch simulator of large two-stroke marine engines for testing
engine control software. See README.md and docs/."""
import jax as _jax

# float64 runs (the accuracy reference) need JAX's 64-bit mode; every array the package
# makes carries an explicit dtype, so float32 runs stay float32 with it switched on.
_jax.config.update("jax_enable_x64", True)

from .devices import configure_cpu_devices  # noqa: E402

configure_cpu_devices()

from . import faults  # noqa: E402
from .catalog import list_engines, load_engine  # noqa: E402
from .driver import simulate  # noqa: E402
from .records import Window  # noqa: E402
from .results import Results, StoredResults, open_results  # noqa: E402
from .scenario import (BatchShape, Command, Initial, Load, Scenario, ScenarioBatch, ScenarioError,  # noqa: E402
                       make_batch)
from .spec import EngineFileError, EngineSpec, parse_engine  # noqa: E402

__version__ = "0.1.0"
__all__ = ["load_engine", "list_engines", "parse_engine", "EngineSpec", "EngineFileError",
           "Scenario", "Initial", "Command", "Load", "ScenarioError", "ScenarioBatch", "BatchShape", "make_batch",
           "faults", "simulate", "Results", "StoredResults", "open_results", "Window", "__version__"]
