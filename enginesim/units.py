"""Units from signal names: the unit is the last part of the name, before any 1-based
cylinder or pump index (docs/design.md: `rail_p_bar`, `p_cyl_bar_3`, `t_s`)."""
from __future__ import annotations

UNITS = ("rpm", "bar", "pct", "deg", "knm", "ms", "kw", "kj", "l", "s", "g")
# suffixes written otherwise as units: `t_cyl_k` in K, `exh_out_t_c` in degC
SUFFIX_UNITS = {"k": "K", "c": "degC"}
# columns whose name carries no unit suffix
DIMENSIONLESS = {"gas_share": "1", "lambda": "1", "ecs_mode": "code", "fuel_mode": "code", "cycle": "count"}


def unit_of(name: str) -> str:
    """`p_cyl_bar_3` -> "bar", `t_s` -> "s", `gas_share` and `lambda_2` -> "1", `t_cyl_k_1` ->
    "K", `exh_out_t_c_1` -> "degC"; "" if the name has none.
    Wildcards and indices at the end are skipped (`pmax_bar_*` -> "bar")."""
    parts = name.split("_")
    while parts and (parts[-1].isdigit() or any(c in parts[-1] for c in "*?[]")):
        parts.pop()
    if name in DIMENSIONLESS or "_".join(parts) in DIMENSIONLESS:
        return DIMENSIONLESS.get(name) or DIMENSIONLESS["_".join(parts)]
    if len(parts) < 2:
        return ""
    return parts[-1] if parts[-1] in UNITS else SUFFIX_UNITS.get(parts[-1], "")
