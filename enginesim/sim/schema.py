"""The names a results directory and a run are built from, in one place: the tables and
their fixed columns, the rails, the execution modes and the scenario fuel modes
(`docs/results-format.md` describes every table and column with its unit).

Only fixed names live here; the timeseries and per-cycle columns follow from the engine
(its cylinders and pumps) and come from `records.signal_order` and `records.CYCLE_VALUES`."""
from __future__ import annotations

# the tables of a results directory besides the timeseries dataset
TABLES = ("scenarios", "cycles", "events", "crank")

# the scenarios table: one row per scenario, how it was set up and how it ended
SCENARIO_COLUMNS = ("scenario", "duration_s", "crank_deg", "speed_rpm", "seed", "n_faults", "tags", "status",
                    "failed_t_s", "failed_stage", "failed_detail")
# what a campaign adds to each scenario's row
CAMPAIGN_SCENARIO_COLUMNS = ("engine", "engine_hash", "scenario_hash", "faults", "batch", "batch_size", "wall_s")
# the columns every row of the other tables starts with
CYCLE_KEYS = ("scenario", "cycle", "t_s")
EVENT_COLUMNS = ("scenario", "t_s", "source", "code", "state", "detail")
CRANK_KEYS = ("scenario", "window", "step", "t_s")
TIMESERIES_KEYS = ("scenario", "t_s")

# the columns of a campaign's table that has no rows (an empty shard, no crank window)
EMPTY_COLUMNS = {"scenarios": (*SCENARIO_COLUMNS, *CAMPAIGN_SCENARIO_COLUMNS), "cycles": CYCLE_KEYS,
                 "events": EVENT_COLUMNS, "crank": CRANK_KEYS}

# the types of the fixed columns (what an empty table is written with: a table with no rows
# keeps its columns and their types); string columns are strings, the signals the run's dtype
COLUMN_TYPES = {"scenario": "str", "duration_s": "float64", "crank_deg": "float64", "speed_rpm": "float64",
                "seed": "int64", "n_faults": "int64", "tags": "str", "status": "str", "failed_t_s": "float64",
                "failed_stage": "str", "failed_detail": "str", "engine": "str", "engine_hash": "str",
                "scenario_hash": "str", "faults": "str", "batch": "str", "batch_size": "int64", "wall_s": "float64",
                "cycle": "int64", "t_s": "float64", "source": "str", "code": "str", "state": "str", "detail": "str",
                "window": "int64", "step": "int64"}

# the controller's status entries recorded as integer codes (timeseries columns), each with
# the controller attribute that names its codes ({code: name}): a `<code>_name` column beside
# it carries the names (an Arrow dictionary) and the Parquet schema metadata the legend
NAMED_CODES = {"ecs_mode": "mode_names", "fuel_mode": "fuel_mode_names"}
NAME_SUFFIX = "_name"

# the fuel rails, in the order of the relief-valve flags (`relief_valve_<rail>_rail` events)
RAILS = ("main", "pilot")
# how `simulate` runs the controller (docs/design.md, "The ECS under test, and the two modes")
MODES = ("fused", "host")
# the fuel a scenario's command asks for (`Command(fuel_mode=...)`), by code 0, 1
FUEL_MODES = ("diesel", "gas")
