"""Units from signal names: the unit is the last part of the name, before any 1-based
cylinder or pump index (docs/design.md: `rail_p_bar`, `p_cyl_bar_3`, `t_s`)."""
from __future__ import annotations

UNITS = ("rpm", "bar", "pct", "deg", "knm", "ms", "kw", "l", "s")
# columns whose name carries no unit suffix
DIMENSIONLESS = {"gas_share": "1", "ecs_mode": "code", "fuel_mode": "code", "cycle": "count"}


def unit_of(name: str) -> str:
    """`p_cyl_bar_3` -> "bar", `t_s` -> "s", `gas_share` -> "1"; "" if the name has none.
    Wildcards and indices at the end are skipped (`pmax_bar_*` -> "bar")."""
    if name in DIMENSIONLESS:
        return DIMENSIONLESS[name]
    parts = name.split("_")
    while parts and (parts[-1].isdigit() or any(c in parts[-1] for c in "*?[]")):
        parts.pop()
    return parts[-1] if len(parts) > 1 and parts[-1] in UNITS else ""
