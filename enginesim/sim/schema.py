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

# the fuel rails, in the order of the relief-valve flags (`relief_valve_<rail>_rail` events)
RAILS = ("main", "pilot")
# how `simulate` runs the controller (docs/design.md, "The ECS under test, and the two modes")
MODES = ("fused", "host")
# the fuel a scenario's command asks for (`Command(fuel_mode=...)`), by code 0, 1
FUEL_MODES = ("diesel", "gas")
