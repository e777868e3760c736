"""The `enginesim` command line. Exit codes (docs/design.md): 0 all requirements pass, 1 some
fail, 2 bad input or usage (one line, no traceback), 3 a simulation error."""
from __future__ import annotations

import argparse
import math
import os
import sys

from .catalog import list_engines, load_engine
from .testbench.campaign import MODES, CampaignError
from .sim.schema import FUEL_MODES
from .spec import EngineFileError
from .jaxmode import entry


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
    from .sim.demo import steady_state
    from .limits import DT_S
    spec = load_engine(args.engine)
    if not 0 < args.seconds <= 3600:
        raise EngineFileError(f"demo: --seconds: expected 0 to 3600 s, got {args.seconds:g}")
    if not DT_S[0] * 1e3 <= args.dt_ms <= DT_S[1] * 1e3:
        raise EngineFileError(f"demo: --dt-ms: expected {DT_S[0] * 1e3:g} to {DT_S[1] * 1e3:g} ms, got {args.dt_ms:g}")
    if args.batch < 1:
        raise EngineFileError("demo: --batch: at least 1")
    rated_g = spec.rated_fuel_kg_per_cycle * 1e3
    if args.fuel_g is not None and not 0 <= args.fuel_g <= 3 * rated_g:
        raise EngineFileError(f"demo: --fuel-g: expected 0 to {3 * rated_g:.0f} g (3x rated), got {args.fuel_g:g}")
    if args.mode == "gas" and not spec.dual_fuel:
        raise EngineFileError(f"demo: --mode gas needs a dual-fuel engine; {spec.name} is {spec.engine.fuel}")
    fuel = None if args.fuel_g is None else args.fuel_g / 1e3
    ss = steady_state(spec, seconds=args.seconds, dt_s=args.dt_ms / 1e3, fuel_kg=fuel, mode=args.mode,
                      batch=args.batch)
    print(ss.report())
    return 0


def _devices(text):
    return None if text == "all" else _positive(text)


def _finite(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _positive(text):
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {n}")
    return n


def _finish(outcome) -> int:
    from .testbench.summary import requirement_table
    s = outcome.scenarios.status.value_counts().to_dict()
    print(requirement_table(outcome.verdicts))
    if not len(outcome.scenarios):
        print("no scenario in this selection (a shard with more jobs than scenarios): nothing to judge")
    judged_here = set(outcome.verdicts.requirement) if len(outcome.verdicts) else set()
    for name in outcome.vacuous:
        if outcome.partial and name not in judged_here:
            continue                     # selects nothing in this shard or replay
        print(f"requirement {name}: every verdict skipped, it checked nothing"
              + (" (a shard or an --only replay: not a failure)" if outcome.partial else ": the night is not green"))
    print(f"scenarios {len(outcome.scenarios)}: ok {s.get('ok', 0)}, failed {s.get('failed', 0)}, "
          f"error {s.get('error', 0)}; results in {outcome.path}; exit {outcome.code}")
    return outcome.code


def _cmd_run(args) -> int:
    from .testbench.runner import RunError, parse_shard, run_campaign
    shard = parse_shard(args.shard) if args.shard else None
    client = None
    if args.scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise RunError("--scheduler: needs Dask distributed (pip install -e '.[cluster]')") from None
        try:
            client = Client(args.scheduler, timeout=10)
        except (OSError, TimeoutError, ValueError) as e:
            raise RunError(f"--scheduler: cannot reach {args.scheduler}: {e}") from None
    try:
        outcome = run_campaign(args.campaign, args.out, shard=shard, resume=args.resume, mode=args.mode,
                               devices=args.devices, only=tuple(args.only or ()), batch=args.batch,
                               progress=not args.quiet, client=client, controller=args.controller,
                               controller_settings=_settings(args), force=args.force)
    finally:
        if client is not None:
            client.close()
    return _finish(outcome)


def _settings(args) -> tuple:
    from .ecs.controllers import parse_setting
    try:
        return tuple(parse_setting(t) for t in args.controller_setting or ())
    except ValueError as e:
        raise CampaignError(str(e)) from None


def _cmd_interface(args) -> int:
    from .ecs.interface import interface
    print(interface(args.engine).render(args.format), end="")
    return 0


def _cmd_judge(args) -> int:
    from .testbench.campaign import load_campaign
    from .testbench.runner import judge_dir
    return _finish(judge_dir(args.dir, load_campaign(args.campaign) if args.campaign else None))


def _cmd_merge(args) -> int:
    from .testbench.runner import merge
    return _finish(merge(args.out, args.shards))


def _cmd_show(args) -> int:
    from .testbench.summary import show
    print(show(args.dir, n_worst=args.worst))
    return 0


def _cmd_diff(args) -> int:
    from .testbench.summary import diff
    from .testbench.runner import RunError
    for name, v in (("--tol", args.tol), ("--abs-tol", args.abs_tol)):
        if not v >= 0:
            raise RunError(f"{name}: expected a number >= 0, got {v:g}")
    d = diff(args.old, args.new, tol=args.tol, abs_tol=args.abs_tol)
    print(d.report())
    return 1 if d.regressed else 0


def _cmd_fuzz(args) -> int:
    from pathlib import Path

    from .testbench.campaign import load_campaign
    from .testbench.fuzz import fuzz, write_report
    from .testing.space import FAULT_KINDS
    campaign = load_campaign(args.campaign)
    kinds = tuple(k.strip() for k in args.kinds.split(",")) if args.kinds else None
    bad = [k for k in kinds or () if k not in FAULT_KINDS]
    if bad:
        raise CampaignError(f"--kinds: unknown fault kind {bad[0]!r} (known: {', '.join(FAULT_KINDS)})")
    bar = None
    if not args.quiet:
        bar = lambda done, budget, best: print(f"fuzz: {done}/{budget} simulations, lowest relative margin "
                                               f"{best:.4g}", file=sys.stderr, flush=True)
    report = fuzz(campaign, args.budget, batch=args.batch, seed=args.seed, max_faults=args.max_faults,
                  kinds=kinds, progress=bar, controller=args.controller, controller_settings=_settings(args))
    out = Path(args.out or Path("results") / f"fuzz-{campaign.name}")
    print(report.summary())
    for path in write_report(report, out):
        print(f"wrote {path}")
    if report.falsified:
        print(f"replay: enginesim run {out / 'replay.toml'} --out {out / 'replay'}")
    return 1 if report.falsified else 0


def _cmd_plot(args) -> int:
    import matplotlib
    matplotlib.use("Agg")   # no display in CI: never pick a GUI backend
    from .analysis.plotfiles import write_plots
    nothing = not (args.signal or args.pmax or args.timeline or args.margins or args.heatmap)
    for path in write_plots(args.dir, args.out, scenarios=args.scenario, signals=args.signal or
                            (["speed_rpm"] if nothing else []), color_by=args.color_by, pmax=args.pmax,
                            timeline=args.timeline, margins=args.margins, heatmaps=args.heatmap or ()):
        print(path)
    return 0


def _cmd_report(args) -> int:
    import matplotlib
    matplotlib.use("Agg")
    from pathlib import Path

    from .analysis.report import write
    from .sim.resultfiles import existing_parent
    from .testbench.runner import RunError
    if args.out:
        out = Path(args.out)
        if out.is_dir():
            raise RunError(f"{out}: is a directory; --out names the HTML file to write")
        up = existing_parent(out.parent)
        if not up.is_dir() or not os.access(up, os.W_OK):
            raise RunError(f"{out}: cannot be written ({up} is {'a file' if not up.is_dir() else 'not writable'})")
    print(write(args.dir, args.out))
    return 0


def _cmd_export(args) -> int:
    from .analysis.export import export
    for path in export(args.dir, args.format, args.out, scenarios=args.scenario):
        print(path)
    return 0


def _controller_options(p):
    p.add_argument("--controller", metavar="ENTRY",
                   help="the ECS under test: package.module:factory, or a path to an FMI co-simulation .fmu "
                        "(overrides the campaign's [controller])")
    p.add_argument("--controller-setting", action="append", metavar="KEY=VALUE",
                   help="a setting of the controller (a TOML value; repeatable; overrides the campaign's)")


def _warning(message, category, filename, lineno, file=None, line=None):
    print(f"enginesim: warning: {message}", file=file or sys.stderr)


def commands_text(parser: argparse.ArgumentParser) -> str:
    """What `enginesim` with no command prints: the usage line, then each command of
    `parser` (as `parser()` builds it) on one line with its help."""
    width = max(map(len, parser.commands))
    return "\n".join([f"usage: {parser.prog} [--version] COMMAND [ARGS]   ({parser.prog} COMMAND --help: its options)",
                      "", "commands:", *(f"  {n:{width}}  {h}" for n, h in parser.commands.items())]) + "\n"


def parser() -> argparse.ArgumentParser:
    """The command line's parser: every command and option (`main` runs it)."""
    from . import __version__
    p = _Parser(prog="enginesim", description="Batch simulator of two-stroke marine engines.")
    p.add_argument("--version", action="version", version=f"enginesim {__version__}")
    sub = p.add_subparsers(dest="cmd", metavar="COMMAND", parser_class=_Parser)
    p.commands = {}

    def add(name, help):
        p.commands[name] = help
        return sub.add_parser(name, help=help)
    add("engines", help="list the bundled engines").set_defaults(fn=_cmd_engines)
    it = add("interface", help="the signals a controller reads and the commands it writes")
    it.add_argument("engine", help="bundled engine name or engine TOML path")
    it.add_argument("--format", choices=["md", "csv", "json"], default="md", help="output format (default md)")
    it.set_defaults(fn=_cmd_interface)
    d = add("demo", help="run an engine at fixed fuel and print its steady state")
    d.add_argument("--engine", default="x62df", help="bundled name or engine TOML path (default x62df)")
    d.add_argument("--seconds", type=_finite, default=40.0, help="simulated time (default 40)")
    d.add_argument("--dt-ms", type=_finite, default=1.0, help="plant step in ms (default 1)")
    d.add_argument("--fuel-g", type=_finite, default=None,
                   help="fuel per cylinder and cycle in g (default: rated, from the file's BSFC)")
    d.add_argument("--mode", choices=FUEL_MODES, default="diesel",
                   help="diesel, or gas with pilot fuel (dual-fuel engines)")
    d.add_argument("--batch", type=_positive, default=1, help="run this many copies at once (throughput)")
    d.set_defaults(fn=_cmd_demo)

    r = add("run", help="run a campaign file into a results directory")
    r.add_argument("campaign", help="campaign TOML file")
    r.add_argument("--out", required=True, help="results directory (new, or the interrupted one with --resume)")
    r.add_argument("--shard", help="run the K-th of N deterministic slices, e.g. 2/4")
    r.add_argument("--resume", action="store_true", help="finish an interrupted run: only the missing scenarios")
    r.add_argument("--mode", choices=MODES,
                   help="override the campaign's mode (auto: fused for a fusable controller, else host)")
    _controller_options(r)
    r.add_argument("--devices", type=_devices, default=None, help="number of local devices, or all (default)")
    r.add_argument("--only", action="append", metavar="PATTERN",
                   help="run only scenarios whose name matches (fnmatch; repeatable): replays one scenario")
    r.add_argument("--batch", type=_positive, default=128, help="most scenarios simulated at once (default 128)")
    r.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the batches on a Dask distributed cluster (tcp://host:8786); OUT must be "
                        "a path every worker can reach")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--force", action="store_true",
                   help="run a campaign beyond the limits of scenarios, steps or results size (docs/campaign-format.md)")
    r.set_defaults(fn=_cmd_run)
    j = add("judge", help="re-judge a results directory (edited requirements, no re-simulation)")
    j.add_argument("dir", help="a complete results directory")
    j.add_argument("--campaign", help="campaign file whose requirements to use (default: DIR/campaign.toml)")
    j.set_defaults(fn=_cmd_judge)
    m = add("merge", help="join shard directories of one campaign into one")
    m.add_argument("out", help="new results directory")
    m.add_argument("shards", nargs="+", help="shard results directories")
    m.set_defaults(fn=_cmd_merge)
    sh = add("show", help="summary, pass/fail counts per requirement, worst margins")
    sh.add_argument("dir", help="a judged results directory")
    sh.add_argument("--worst", type=_positive, default=10, help="how many worst margins (default 10)")
    sh.set_defaults(fn=_cmd_show)
    df = add("diff", help="compare two runs: verdict flips, eroded margins, new errors, wall time")
    df.add_argument("old", help="the earlier night's judged results directory")
    df.add_argument("new", help="the later night's judged results directory")
    df.add_argument("--tol", type=_finite, default=0.25,
                    help="flag a passing margin that shrank by more than this fraction (default 0.25)")
    df.add_argument("--abs-tol", type=_finite, default=0.0, help="... and by more than this, in its unit")
    df.set_defaults(fn=_cmd_diff)
    fz = add("fuzz", help="search fault scenarios that violate the campaign's requirements")
    fz.add_argument("campaign", help="campaign TOML file: its scenarios are the operating points to fault")
    fz.add_argument("--budget", type=_positive, required=True, help="most simulations to spend")
    fz.add_argument("--batch", type=_positive, help="scenarios simulated at once (default: [fuzz] batch, 32)")
    fz.add_argument("--seed", type=int, help="random seed of the search (default: [fuzz] seed, 0)")
    fz.add_argument("--max-faults", type=_positive, help="most faults per scenario (default: [fuzz] max_faults, 3)")
    fz.add_argument("--kinds", help="fault kinds to draw, comma-separated (default: [fuzz] kinds, else all "
                                    "the engine has)")
    fz.add_argument("--out", help="directory for replay.toml, history.parquet, fuzz.json (default results/fuzz-NAME)")
    fz.add_argument("--quiet", action="store_true", help="no progress lines")
    _controller_options(fz)
    fz.set_defaults(fn=_cmd_fuzz)
    pl = add("plot", help="write PNG plots of a results directory")
    pl.add_argument("dir", help="a judged results directory")
    pl.add_argument("--scenario", action="append", metavar="PATTERN",
                    help="scenarios to plot (fnmatch; repeatable; default all)")
    pl.add_argument("--signal", action="append", metavar="NAME",
                    help="one PNG of this signal's traces per --signal (repeatable; default speed_rpm)")
    pl.add_argument("--color-by", metavar="PARAM",
                    help="colour the traces by 'verdict' or a sweep parameter (initial.crank_deg, faults[0].ccm, ...)")
    pl.add_argument("--pmax", action="store_true", help="per-cylinder firing pressure per revolution, per scenario")
    pl.add_argument("--timeline", action="store_true", help="events and alarms per scenario")
    pl.add_argument("--margins", action="store_true", help="margin distribution per requirement")
    pl.add_argument("--heatmap", action="append", nargs=3, metavar=("REQUIREMENT", "X", "Y"),
                    help="a requirement's margin over two sweep parameters (repeatable)")
    pl.add_argument("--out", help="output directory (default DIR/plots)")
    pl.set_defaults(fn=_cmd_plot)
    rp = add("report", help="write a self-contained HTML report of a results directory")
    rp.add_argument("dir", help="a judged results directory")
    rp.add_argument("--out", help="HTML file (default DIR/report.html)")
    rp.set_defaults(fn=_cmd_report)
    from .analysis.export import FORMATS as EXPORT_FORMATS
    ex = add("export", help="write each scenario as an MDF4 file (MDF viewers) or as CSV files")
    ex.add_argument("dir", help="results directory")
    ex.add_argument("--format", choices=EXPORT_FORMATS, default="mdf4",
                    help="mdf4: one .mf4 per scenario (needs asammdf); csv: one CSV per table and scenario "
                         "(default mdf4)")
    ex.add_argument("--scenario", action="append", metavar="PATTERN",
                    help="scenarios to export (fnmatch; repeatable; default all)")
    ex.add_argument("--out", help="output directory (default DIR/export)")
    ex.set_defaults(fn=_cmd_export)
    return p


@entry
def main(argv=None) -> int:
    """Run the command line (`argv`: its arguments, default sys.argv[1:]); returns the exit
    code. No command: the command list on stdout, exit 0."""
    p = parser()
    args = p.parse_args(argv)
    if args.cmd is None:
        print(commands_text(p), end="")
        return 0
    from .execution.devices import enable_compilation_cache
    enable_compilation_cache()
    from .testbench.runner import RunError
    from .sim.scenario import ScenarioError
    from .analysis import AnalysisError
    import warnings
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _warning
            return args.fn(args)
    except (EngineFileError, CampaignError, RunError, ScenarioError, AnalysisError) as e:
        print(f"enginesim: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
