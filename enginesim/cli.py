"""The `enginesim` command line. Exit codes (DESIGN.md): 0 ok, 2 bad input or usage."""
from __future__ import annotations

import argparse
import sys

from .catalog import list_engines, load_engine
from .spec import EngineFileError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit 2, as for every other bad input
        self.exit(2, f"enginesim: {message}\n")


def _cmd_engines(args) -> int:
    print(f"{'name':8} {'fuel':9} {'cyl':>3} {'bore mm':>8} {'stroke mm':>9} {'rated kW':>9} {'rpm':>6}  description")
    for name in list_engines():
        e = load_engine(name)
        g = e.geometry
        print(f"{name:8} {e.engine.fuel:9} {g.cylinders:3d} {g.bore_mm:8.0f} {g.stroke_mm:9.0f} "
              f"{e.engine.rated_power_kw:9.0f} {e.engine.rated_speed_rpm:6.1f}  {e.engine.description}")
    return 0


def _cmd_demo(args) -> int:
    from .demo import steady_state
    spec = load_engine(args.engine)
    if args.seconds <= 0 or args.dt_ms <= 0 or args.batch < 1:
        raise EngineFileError("demo: --seconds and --dt-ms must be positive, --batch at least 1")
    if args.mode == "gas" and not spec.dual_fuel:
        raise EngineFileError(f"demo: --mode gas needs a dual-fuel engine; {spec.name} is {spec.engine.fuel}")
    fuel = None if args.fuel_g is None else args.fuel_g / 1e3
    ss = steady_state(spec, seconds=args.seconds, dt_s=args.dt_ms / 1e3, fuel_kg=fuel, mode=args.mode,
                      batch=args.batch)
    print(ss.report())
    return 0


def main(argv=None) -> int:
    p = _Parser(prog="enginesim", description="Batch simulator of two-stroke marine engines.")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    sub.add_parser("engines", help="list the bundled engines").set_defaults(fn=_cmd_engines)
    d = sub.add_parser("demo", help="run an engine at fixed fuel and print its steady state")
    d.add_argument("--engine", default="x62df", help="bundled name or engine TOML path (default x62df)")
    d.add_argument("--seconds", type=float, default=40.0, help="simulated time (default 40)")
    d.add_argument("--dt-ms", type=float, default=1.0, help="plant step in ms (default 1)")
    d.add_argument("--fuel-g", type=float, default=None,
                   help="fuel per cylinder and cycle in g (default: rated, from the file's BSFC)")
    d.add_argument("--mode", choices=["diesel", "gas"], default="diesel",
                   help="diesel, or gas with pilot fuel (dual-fuel engines)")
    d.add_argument("--batch", type=int, default=1, help="run this many copies at once (throughput)")
    d.set_defaults(fn=_cmd_demo)
    args = p.parse_args(argv)
    from .devices import enable_compilation_cache
    enable_compilation_cache()
    try:
        return args.fn(args)
    except EngineFileError as e:
        print(f"enginesim: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
